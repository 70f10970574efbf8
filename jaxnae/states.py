"""Positions to the 9-d state (position, velocity, acceleration) by local quadratic fits.

At frame k the state is read off the least-squares quadratic p(τ) = c0 + c1 τ + c2 τ²/2 fitted to the
recorded positions at frames k - before … k + after (τ = t_j - t_k, actual time stamps, so a dropped frame
is handled exactly): position c0, velocity c1, acceleration c2. This is a Savitzky–Golay filter that allows
uneven sampling.

- **Causal** (``after = 0``): uses frames up to k only. This is what every model *input* is made of, since an
  online predictor has nothing else. Near the start the window holds fewer frames: with one frame the state
  is (p, 0, 0), with two the acceleration is nearly 0 (a tiny ridge keeps the fit defined).
- **Centred** (``before = after``): used only for training *targets*, where the whole throw is known; it
  becomes one-sided at the ends of the throw.

The acceleration is the real measured one (gravity plus everything else); it is never filled in.

**Known-acceleration fit** (:func:`known_acceleration_fit`): where the acceleration of every frame of a window is
given (NAE's own one-step estimates), only p and v of the newest frame are fitted, a straight line through
the positions minus the acceleration's double integral. On tumbling objects the acceleration changes within
the 15-frame window of the quadratic fit, and the quadratic's end-point velocity carries that as a bias (real
banana validation throws: 0.225 m/s rms against the centred fit; the known-acceleration fit over 8 frames
with NAE's accelerations: 0.081 m/s; ``python -m benchmarks.start_state``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxnae import linalg

CAUSAL_WINDOW = 15  # frames (0.125 s at 120 Hz)
CENTRED_HALF_WINDOW = 7  # frames each side
MIN_FIT_FRAMES = 3  # fewer frames in a known-acceleration fit's window: the causal state is used instead
_RIDGE = 1e-10  # on the velocity and acceleration coefficients, only matters with < 3 frames


def local_quadratic_state(t, position, mask, k, before: int, after: int):
    """The fitted state of frame ``k`` alone: [9] (p, v, a); zeros if frame ``k`` is masked out.

    Args as :func:`local_quadratic_states`; ``k`` may be traced. An online predictor calls this on a
    window of the last frames (``k`` = the newest, ``after = 0``) and gets the same state as the whole throw.
    """
    t, position, mask = jnp.asarray(t), jnp.asarray(position), jnp.asarray(mask)
    n = t.shape[0]
    offsets = jnp.arange(-before, after + 1)
    idx = k + offsets
    inside = (idx >= 0) & (idx < n)
    idx = jnp.clip(idx, 0, n - 1)
    w = jnp.where(inside, mask[idx], 0.0).astype(t.dtype)
    tau = t[idx] - t[k]
    basis = jnp.stack([jnp.ones_like(tau), tau, 0.5 * tau**2], axis=-1)  # [W, 3]
    normal = (basis * w[:, None]).T @ basis + jnp.diag(jnp.array([0.0, _RIDGE, _RIDGE], t.dtype))
    # relative to frame k, so float32 keeps sub-millimetre resolution
    rhs = (basis * w[:, None]).T @ (position[idx] - position[k])  # [3, 3]: coefficient × axis
    coef = linalg.spd_solve(normal + 1e-12 * jnp.eye(3, dtype=t.dtype), rhs)
    coef = coef.at[0].add(position[k])
    # a padded frame gets zeros: its window may hold a single far-away frame, an ill-posed fit
    return jnp.where(mask[k] > 0, coef.reshape(9), 0.0)  # (c0 xyz, c1 xyz, c2 xyz)


def known_acceleration_fit(t, position, weight, acceleration):
    """(p [3], v [3]) of a window's newest frame, given the acceleration of each frame.

    t: [W] s, position: [W, 3] m, weight: [W] (0 for empty slots), acceleration: [W, 3] m/s², oldest first.
    The positions are modelled as the constant-acceleration steps that :func:`jaxnae.nae.propagate` takes,
    p_{j+1} = p_j + v_j d_j + ½ a_{j+1} d_j², v_{j+1} = v_j + a_{j+1} d_j (d_j = t_{j+1} - t_j), so
    p_j = p_k + v_k τ_j + D_j with τ_j = t_j - t_k and D_j fixed by the accelerations; (p_k, v_k) is the weighted
    least-squares line through p_j - D_j. Needs two weighted frames at distinct times.
    """
    t, position, weight, acceleration = (jnp.asarray(x) for x in (t, position, weight, acceleration))
    d = jnp.diff(t)[:, None]
    a_next = acceleration[1:]
    # forward from the oldest frame with zero start: velocity V_j and position F_j
    vel = jnp.concatenate([jnp.zeros((1, 3), t.dtype), jnp.cumsum(a_next * d, axis=0)])
    pos = jnp.concatenate([jnp.zeros((1, 3), t.dtype), jnp.cumsum(vel[:-1] * d + 0.5 * a_next * d**2, axis=0)])
    tau = t - t[-1]
    offset = pos - pos[-1] - vel[-1] * tau[:, None]  # D_j
    basis = jnp.stack([jnp.ones_like(tau), tau], axis=-1)  # [W, 2]
    normal = (basis * weight[:, None]).T @ basis + 1e-12 * jnp.eye(2, dtype=t.dtype)
    # relative to the newest frame, so float32 keeps sub-millimetre resolution
    rhs = (basis * weight[:, None]).T @ (position - position[-1] - offset)  # [2, 3]
    coef = linalg.spd_solve(normal, rhs)
    return position[-1] + coef[0], coef[1]


def known_acceleration_states(t, position, mask, acceleration, window: int, fallback, min_frames: int = MIN_FIT_FRAMES):
    """[T, 9] states whose p, v are :func:`known_acceleration_fit` over the last ``window`` frames.

    t [T] s, position [T, 3] m, mask [T]; acceleration [T, 3] m/s², the given acceleration of each frame (it
    is also the state's a). ``fallback`` [T, 9]: the rows used where fewer than ``min_frames`` frames are in
    the window (the start of a throw) and on padded frames.
    """
    t, position, mask, acceleration = (jnp.asarray(x) for x in (t, position, mask, acceleration))
    n = t.shape[0]

    def one(k):
        idx = k + jnp.arange(-window + 1, 1)
        inside = idx >= 0
        idx = jnp.clip(idx, 0, n - 1)
        w = jnp.where(inside, mask[idx], 0.0).astype(t.dtype)
        p, v = known_acceleration_fit(t[idx], position[idx], w, acceleration[idx])
        return jnp.concatenate([p, v, acceleration[k]]), jnp.sum(w)

    fitted, frames = jax.vmap(one)(jnp.arange(n))
    use = (frames >= min_frames) & (mask > 0)
    return jnp.where(use[:, None], fitted, fallback)


def push_window(t_win, p_win, w_win, t, position):
    """A causal window after the frame (t, position) arrives: (t [W], position [W, 3], weight [W], state [9]).

    The window holds the last W frames oldest first, weight 1 for frames and 0 for empty slots (which hold the
    newest frame, so no stale value enters the fit); ``state`` is the newest frame's causal fit
    (:func:`local_quadratic_state`), equal to :func:`causal_states` with ``window = W`` on the whole stream.
    """
    w_new = jnp.concatenate([w_win[1:], jnp.ones(1, w_win.dtype)])
    t_new = jnp.where(w_new > 0, jnp.concatenate([t_win[1:], t[None]]), t)
    p_new = jnp.where(w_new[:, None] > 0, jnp.concatenate([p_win[1:], position[None]]), position)
    n = t_new.shape[0]
    return t_new, p_new, w_new, local_quadratic_state(t_new, p_new, w_new, n - 1, before=n - 1, after=0)


@functools.partial(jax.jit, static_argnames=("before", "after"))  # one compile, not one per op, when called eagerly
def local_quadratic_states(t, position, mask, before: int, after: int):
    """Fit states of one throw.

    Args:
      t: [T] seconds. position: [T, 3] metres. mask: [T], 1 for recorded frames.
      before, after: frames of the window before and after each frame.
    Returns:
      [T, 9] states (p, v, a) in metres, m/s, m/s²; rows of padded frames are zero.
    """
    t, position, mask = jnp.asarray(t), jnp.asarray(position), jnp.asarray(mask)
    return jax.vmap(lambda k: local_quadratic_state(t, position, mask, k, before, after))(jnp.arange(t.shape[0]))


def causal_states(t, position, mask, window: int = CAUSAL_WINDOW):
    """[T, 9] states from frames up to each frame only (model inputs)."""
    return local_quadratic_states(t, position, mask, before=window - 1, after=0)


def centred_states(t, position, mask, half_window: int = CENTRED_HALF_WINDOW):
    """[T, 9] smoothed states from a symmetric window (training targets only)."""
    return local_quadratic_states(t, position, mask, before=half_window, after=half_window)


def batch_states(trajectories, window: int = CAUSAL_WINDOW, half_window: int = CENTRED_HALF_WINDOW):
    """(causal inputs, centred targets), each [B, T, 9], for a :class:`jaxnae.data.Trajectories`."""
    t = jnp.asarray(trajectories.t, jnp.float32)
    p = jnp.asarray(trajectories.position, jnp.float32)
    m = jnp.asarray(trajectories.mask, jnp.float32)
    inputs = jax.vmap(lambda a, b, c: causal_states(a, b, c, window))(t, p, m)
    targets = jax.vmap(lambda a, b, c: centred_states(a, b, c, half_window))(t, p, m)
    return inputs, targets
