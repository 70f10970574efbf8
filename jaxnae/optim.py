"""Hand-written first-order optimisers as pure ``(init, update)`` pairs.

Every transformation works on arbitrary pytrees (dicts, tuples, NamedTuples of
arrays).  ``update(grads, state, params) -> (updates, new_state)`` returns
updates that are *added* to the parameters (see :func:`apply_updates`), so a
descent step carries its own minus sign.  All state lives in NamedTuples whose
step counter is an int32 array, so everything jits and runs inside
``jax.lax.scan``.

Typical use::

    opt = chain(clip_by_global_norm(1.0),
                adamw(warmup_cosine_schedule(1e-3, 100, 900)))
    state = opt.init(params)
    updates, state = opt.update(grads, state, params)
    params = apply_updates(params, updates)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Union

import jax
import jax.numpy as jnp

Params = Any
Grads = Any
Updates = Any
State = Any
Schedule = Callable[[jax.Array], jax.Array]
ScalarOrSchedule = Union[float, Schedule]

_INT32_MAX = jnp.iinfo(jnp.int32).max


class GradientTransformation(NamedTuple):
    """A pure optimiser: ``init(params) -> state`` and
    ``update(grads, state, params) -> (updates, state)``."""

    init: Callable[[Params], State]
    update: Callable[[Grads, State, Params], tuple[Updates, State]]


class AdamState(NamedTuple):
    """State of :func:`adam` / :func:`adamw`.

    count: int32 scalar, number of updates taken so far.
    mu: pytree like params, first-moment EMA of the gradients.
    nu: pytree like params, second-moment EMA of the squared gradients.
    """

    count: jax.Array
    mu: Any
    nu: Any


class EmptyState(NamedTuple):
    """State of a stateless transformation."""


def global_norm(tree: Any) -> jax.Array:
    """Euclidean norm of all leaves of ``tree`` taken together, a scalar."""
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        return jnp.zeros(())
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves))


def apply_updates(params: Params, updates: Updates) -> Params:
    """``params + updates`` leafwise; updates are cast to each param's dtype."""
    return jax.tree_util.tree_map(
        lambda p, u: (p + u).astype(jnp.result_type(p)), params, updates
    )


def _safe_increment(count: jax.Array) -> jax.Array:
    # Saturate instead of wrapping to a negative count on very long runs.
    return jnp.where(count < _INT32_MAX, count + 1, count)


def _learning_rate_at(learning_rate: ScalarOrSchedule, count: jax.Array):
    return learning_rate(count) if callable(learning_rate) else learning_rate


def _scale_by_adam(grads, state: AdamState, b1: float, b2: float, eps: float):
    """Shared Adam core: returns (mhat / (sqrt(vhat) + eps), new_state)."""
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1.0 - b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(
        lambda v, g: b2 * v + (1.0 - b2) * jnp.square(g), state.nu, grads
    )
    count = _safe_increment(state.count)

    def direction(m, v):
        t = count.astype(m.dtype)
        mhat = m / (1.0 - jnp.asarray(b1, m.dtype) ** t)
        vhat = v / (1.0 - jnp.asarray(b2, v.dtype) ** t)
        return mhat / (jnp.sqrt(vhat) + eps)

    return jax.tree_util.tree_map(direction, mu, nu), AdamState(count, mu, nu)


def _adam_init(params: Params) -> AdamState:
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(jnp.zeros((), jnp.int32), zeros, zeros)


def adam(
    learning_rate: ScalarOrSchedule,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
) -> GradientTransformation:
    """Adam (Kingma & Ba 2015, Algorithm 1) with bias correction.

    With ``t`` the 1-based step number and ``g`` the gradient::

        m_t = b1 m_{t-1} + (1 - b1) g          v_t = b2 v_{t-1} + (1 - b2) g**2
        mhat = m_t / (1 - b1**t)               vhat = v_t / (1 - b2**t)
        update = -lr * mhat / (sqrt(vhat) + eps)

    A schedule is evaluated at the 0-based count of updates taken before this
    one, so the first update uses ``schedule(0)``.  ``params`` is unused.
    """

    def update(grads, state, params=None):
        del params
        lr = _learning_rate_at(learning_rate, state.count)
        direction, new_state = _scale_by_adam(grads, state, b1, b2, eps)
        updates = jax.tree_util.tree_map(lambda d: (-lr * d).astype(d.dtype), direction)
        return updates, new_state

    return GradientTransformation(_adam_init, update)


def adamw(
    learning_rate: ScalarOrSchedule,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    weight_decay: float = 1e-4,
) -> GradientTransformation:
    """Adam with decoupled weight decay (Loshchilov & Hutter 2019).

    ``update = -lr * (mhat / (sqrt(vhat) + eps) + weight_decay * param)``, with
    ``mhat``/``vhat`` as in :func:`adam` and ``lr`` the (scheduled) learning
    rate, so the decay is scaled by the schedule too.  The decay is applied to
    every leaf and never enters the moment estimates.  ``params`` is required.
    """

    def update(grads, state, params=None):
        if params is None:
            raise ValueError("adamw needs params for its weight decay")
        lr = _learning_rate_at(learning_rate, state.count)
        direction, new_state = _scale_by_adam(grads, state, b1, b2, eps)
        updates = jax.tree_util.tree_map(
            lambda d, p: (-lr * (d + weight_decay * p)).astype(d.dtype), direction, params
        )
        return updates, new_state

    return GradientTransformation(_adam_init, update)


def clip_by_global_norm(max_norm: float) -> GradientTransformation:
    """Rescale the whole gradient pytree so its :func:`global_norm` is at most
    ``max_norm`` (> 0).  Gradients already within the bound pass unchanged
    (bit for bit); larger ones are multiplied by ``max_norm / norm``."""

    def init(params):
        del params
        return EmptyState()

    def update(grads, state, params=None):
        del params
        norm = global_norm(grads)
        # max_norm / max(norm, max_norm) is exactly 1.0 below the bound and is
        # finite even for an all-zero gradient.
        scale = max_norm / jnp.maximum(norm, max_norm)
        clipped = jax.tree_util.tree_map(lambda g: (g * scale).astype(g.dtype), grads)
        return clipped, state

    return GradientTransformation(init, update)


def scale_by_tree(factors_of: Callable[[Updates], Any]) -> GradientTransformation:
    """Multiply every leaf of the updates by the matching scalar of ``factors_of(updates)``, a pytree of the
    same structure (e.g. a larger step for a few parameters: after :func:`adamw` it scales their learning rate
    and weight decay alike). Stateless."""

    def init(params):
        del params
        return EmptyState()

    def update(grads, state, params=None):
        del params
        scaled = jax.tree_util.tree_map(lambda g, f: (g * f).astype(g.dtype), grads, factors_of(grads))
        return scaled, state

    return GradientTransformation(init, update)


class AverageState(NamedTuple):
    """State of :func:`track_average`: ``average``, a pytree like params, their exponential moving average."""

    average: Any


def track_average(decay: float) -> GradientTransformation:
    """Keep an exponential moving average of the parameters (Polyak-Ruppert averaging) without changing the
    updates: after each step ``average = decay * average + (1 - decay) * (params + updates)``, starting from the
    parameters given to ``init``. Put it last in a :func:`chain`, so that ``updates`` are the final ones; read
    the average with :func:`average_of`. ``decay`` in [0, 1); the average spans about 1 / (1 - decay) steps."""
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"track_average: decay = {decay} must be in [0, 1)")

    def init(params):
        return AverageState(jax.tree_util.tree_map(jnp.asarray, params))

    def update(updates, state, params):
        average = jax.tree_util.tree_map(
            lambda a, p, u: (decay * a + (1.0 - decay) * (p + u)).astype(a.dtype), state.average, params, updates)
        return updates, AverageState(average)

    return GradientTransformation(init, update)


def average_of(state: State):
    """The parameter average kept by the :func:`track_average` in an optimiser state (a :func:`chain`'s tuple
    or the transformation's own state); a ``ValueError`` if there is none."""
    if isinstance(state, AverageState):
        return state.average
    if isinstance(state, tuple) and not hasattr(state, "_fields"):
        for s in state:
            if isinstance(s, AverageState):
                return s.average
    raise ValueError("optimiser state keeps no parameter average (no track_average in the chain)")


def chain(*transforms: GradientTransformation) -> GradientTransformation:
    """Apply ``transforms`` left to right, each to the previous one's output.
    The state is the tuple of the component states."""

    def init(params):
        return tuple(t.init(params) for t in transforms)

    def update(grads, state, params=None):
        new_states = []
        for t, s in zip(transforms, state):
            grads, s = t.update(grads, s, params)
            new_states.append(s)
        return grads, tuple(new_states)

    return GradientTransformation(init, update)


def warmup_cosine_schedule(
    peak_value: float,
    warmup_steps: int,
    decay_steps: int,
    end_value: float = 0.0,
    init_value: float = 0.0,
) -> Schedule:
    """Linear warmup followed by a half-cosine decay, then constant.

    For an integer step ``s`` (int array, traced is fine), with
    ``W = warmup_steps`` and ``D = decay_steps``, the schedule spans
    ``W + D`` steps in total::

        0 <= s <= W             : init + (peak - init) * s / W   (peak at s = W)
        W <  s <  W + D         : end + (peak - end) * (1 + cos(pi * (s - W) / D)) / 2
        s >= W + D and s > W    : end (exactly)

    ``W = 0`` starts at ``peak``; ``D = 0`` drops to ``end`` at step ``W + 1``.
    Negative steps are treated as 0.  Returns a float scalar (default float
    dtype) per step, elementwise for an array of steps.

    The four values and ``W``, ``D`` may be arrays, traced ones too (e.g. jit
    arguments, so that runs differing only in them share one compiled
    program); Python numbers are checked here, traced ones cannot be.
    """
    if any(not isinstance(x, jax.core.Tracer) and x < 0 for x in (warmup_steps, decay_steps)):
        raise ValueError("warmup_steps and decay_steps must be >= 0")

    def schedule(step):
        s = jnp.maximum(jnp.asarray(step), 0).astype(jnp.result_type(float))
        w = jnp.asarray(warmup_steps, s.dtype)
        d = jnp.asarray(decay_steps, s.dtype)
        # max(., 1) only guards the branch that where() discards (W = 0 or D = 0): no division by zero
        warm = jnp.where(w > 0, init_value + (peak_value - init_value) * jnp.minimum(s / jnp.maximum(w, 1.0), 1.0),
                         peak_value)
        frac = jnp.where(d > 0, jnp.clip((s - w) / jnp.maximum(d, 1.0), 0.0, 1.0), 1.0)
        cosine = end_value + (peak_value - end_value) * 0.5 * (1.0 + jnp.cos(jnp.pi * frac))
        # Exactly end_value once decayed (cos(pi) is not exactly -1 in float).
        cosine = jnp.where(frac >= 1.0, end_value, cosine)
        return jnp.where(s <= w, warm, cosine)

    return schedule
