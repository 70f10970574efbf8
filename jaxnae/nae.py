"""NAE, the Neural Acceleration Estimator (the paper's Sec. III-A, Fig. 3).

    state x_t (9-d) ──Encoder (FC + tanh)──▶ E_t ──LSTM──▶ E'_{t+1} ──Decoder (FC)──▶ x'_{t+1}

Observed frames feed the embedding of the given (causal) state; frames without a given state feed the
LSTM's own previous output embedding E'_t (free running, as the paper says). Every function here is
written for one throw and is vmapped over a batch by its callers.

The next state is made with the constant-acceleration model of the paper's filter: from the current state's
position and velocity and the acceleration the decoder estimates,

    p_{t+1} = p_t + v_t Δt + ½ â_{t+1} Δt²,   v_{t+1} = v_t + â_{t+1} Δt,   a_{t+1} = â_{t+1},

which is the paper's "estimate the trajectories … with a linear model" once NAE has measured the
acceleration. The decoder's position and velocity rows are trained by the reconstruction loss L3.

States are in SI units (m, m/s, m/s²) with y up; ``Normalizer`` maps them to the network's scale and is
stored with the parameters (it is data, not trained).

Optionally (``n_features`` > 0; ``ModelConfig.orientation_input``) the encoder also reads features of each
observed frame beside its state, already of order one (the measured orientation's nine rotation entries).
They enter only through the encoder: free running feeds the LSTM its own output embedding, so nothing has to
predict future features.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxnae import lstm
from jaxnae import states as states_lib

STATE_DIM = 9


class Dense(NamedTuple):
    weight: jax.Array  # [in, out]
    bias: jax.Array  # [out]


class Normalizer(NamedTuple):
    mean: jax.Array  # [9], SI units
    std: jax.Array  # [9], SI units


class NAEParams(NamedTuple):
    norm: Normalizer
    encoder: Dense  # [9 + F] -> [width] (F features beside the state, 0 by default)
    lstm: lstm.LSTMParams  # width -> width, num_layers
    decoder: Dense  # [width] -> [9], normalised units


class Rollout(NamedTuple):
    """Outputs of a run over a sequence, one row per step (step i predicts frame i + 1)."""

    state: jax.Array  # [S, 9] predicted next states, SI
    hidden: jax.Array  # [S, width] LSTM top-layer outputs E'_{i+1} (what the DF's noise head reads)
    carry: lstm.LSTMCarry | None = None  # [S, layers, width] each: LSTM state after the step (teacher forced only)
    start: jax.Array | None = None  # [S, 9] the state each physics step started from (teacher forced only)


def dense(params: Dense, x):
    return x @ params.weight + params.bias


def init_dense(key, n_in: int, n_out: int) -> Dense:
    bound = 1.0 / jnp.sqrt(n_in)
    k1, k2 = jax.random.split(key)
    return Dense(jax.random.uniform(k1, (n_in, n_out), minval=-bound, maxval=bound),
                 jax.random.uniform(k2, (n_out,), minval=-bound, maxval=bound))


def init(key, norm: Normalizer, width: int = 128, num_layers: int = 2, n_features: int = 0) -> NAEParams:
    k_enc, k_lstm, k_dec = jax.random.split(key, 3)
    return NAEParams(norm=norm, encoder=init_dense(k_enc, STATE_DIM + n_features, width),
                     lstm=lstm.init(k_lstm, width, width, num_layers), decoder=init_dense(k_dec, width, STATE_DIM))


def n_features(params: NAEParams) -> int:
    """How many features the encoder reads beside the 9-d state."""
    return params.encoder.weight.shape[0] - STATE_DIM


def encode(params: NAEParams, state, feature=None):
    """E(x): [9] SI (and [F] features where the encoder reads them) -> [width]."""
    norm = jax.lax.stop_gradient(params.norm)
    x = (state - norm.mean) / norm.std
    if (feature is None) != (n_features(params) == 0):
        raise ValueError(f"this encoder reads {n_features(params)} features beside the state; "
                         f"got {'none' if feature is None else feature.shape[-1]}")
    if feature is not None:
        x = jnp.concatenate([x, feature], axis=-1)
    return jnp.tanh(dense(params.encoder, x))


def decode(params: NAEParams, embedding):
    """D(E): [width] -> [9] SI."""
    norm = jax.lax.stop_gradient(params.norm)
    return dense(params.decoder, embedding) * norm.std + norm.mean


def propagate(state, acceleration, dt):
    """Constant-acceleration step from ``state``'s (p, v) with ``acceleration``: [9], [3], scalar -> [9]."""
    p, v = state[:3], state[3:6]
    return jnp.concatenate([p + v * dt + 0.5 * acceleration * dt**2, v + acceleration * dt, acceleration])


def _step(params: NAEParams, carry: lstm.LSTMCarry, embedding, state, dt):
    carry, hidden = lstm.step(params.lstm, carry, embedding)
    next_state = propagate(state, decode(params, hidden)[6:9], dt)
    return carry, hidden, next_state


def teacher_forced(params: NAEParams, states, dts, positions=None, start_window: int = 0, features=None,
                   unroll: int = 1) -> Rollout:
    """One-step predictions from given states.

    states: [T, 9] causal states of frames 0..T-1. dts: [T], dts[i] = t_{i+1} - t_i. features: [T, F] beside
    the states, for an encoder that reads them (else None).
    Row i of the result predicts frame i + 1 from frames 0..i. The network reads the causal states; the
    physics step from frame i starts from
    - the causal state's fitted p, v (``positions`` None);
    - the measured position [T, 3] (m) and the causal v (``positions`` given, ``start_window`` 0);
    - with ``start_window`` W > 0 (needs ``positions``): p, v of the known-acceleration fit
      (:func:`jaxnae.states.known_acceleration_states`) of the last W measured positions, the acceleration of
      each frame being NAE's own one-step estimate for it (made from the frames before it), so the start
      stays causal.

    ``unroll``: frames per iteration of the ``lax.scan`` (as for :func:`free_run`).
    """
    def body(carry, frame):
        state, feature = frame
        carry, hidden = lstm.step(params.lstm, carry, encode(params, state, feature))
        return carry, (hidden, carry)

    _, (hidden, carries) = jax.lax.scan(body, lstm.zero_carry(params.lstm), (states, features), unroll=unroll)
    acceleration = jax.vmap(lambda h: decode(params, h)[6:9])(hidden)
    if start_window > 0:
        if positions is None:
            raise ValueError("start_window > 0 needs the measured positions")
        given = estimated_accelerations(states, acceleration)
        t = jnp.concatenate([jnp.zeros(1, dts.dtype), jnp.cumsum(dts[:-1])])
        start = states_lib.known_acceleration_states(t, positions, jnp.ones_like(t), given, start_window, states)
    elif positions is not None:
        start = states.at[:, :3].set(positions)
    else:
        start = states
    next_state = jax.vmap(propagate)(start, acceleration, dts)
    return Rollout(next_state, hidden, carries, start)


def estimated_accelerations(states, acceleration):
    """[T, 3] m/s²: each frame's acceleration as NAE estimated it at the frame before (the teacher-forced
    ``acceleration`` [T, 3] shifted by one); frame 0 keeps its causal state's (``states`` [T, 9])."""
    return jnp.concatenate([states[:1, 6:9], acceleration[:-1]])


def free_run(params: NAEParams, carry: lstm.LSTMCarry, hidden, state, dts, unroll: int = 1) -> Rollout:
    """Continue without given states: each step feeds the previous output embedding.

    carry, hidden: the LSTM state and output after the last step. state: [9] the last predicted state
    (the next frame's, SI). dts: [H] time steps to take. Row j predicts the state ``j + 1`` steps after
    ``state``. ``unroll``: steps per iteration of the ``lax.scan``: the same result, fewer loop iterations
    (what that saves on a GPU: ``benchmarks.latency --unroll``, ``benchmarks.train_throughput --unroll``).
    """
    def body(c, dt):
        carry, hidden, state = c
        carry, hidden, next_state = _step(params, carry, hidden, state, dt)
        return (carry, hidden, next_state), Rollout(next_state, hidden)

    _, out = jax.lax.scan(body, (carry, hidden, state), dts, unroll=unroll)
    return out


def take(rollout: Rollout, k) -> Rollout:
    """Row ``k`` of a rollout (a traced index)."""
    return jax.tree.map(lambda x: x[k], rollout)


def rollout_from(params: NAEParams, forced: Rollout, k, dts, steps: int | None = None, unroll: int = 1) -> Rollout:
    """Predictions after observing frames 0..k: row j predicts frame k + 1 + j, for ``steps`` rows.

    forced: the teacher-forced rollout of the throw. dts: [N] as for ``teacher_forced`` (dts[i] is the step
    from frame i to i + 1), clamped to its last entry past its end; ``steps`` defaults to N - 1; ``unroll`` as
    for :func:`free_run`.
    """
    n = dts.shape[0]
    steps = n - 1 if steps is None else steps
    later = jnp.take(dts, jnp.clip(k + 1 + jnp.arange(steps - 1), 0, n - 1))
    first = take(forced, k)
    rest = free_run(params, first.carry, first.hidden, first.state, later, unroll)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first._replace(carry=None, start=None), rest)


def reconstruct(params: NAEParams, states, features=None):
    """D(E(x)) for [..., 9] states (with their [..., F] features where the encoder reads them)."""
    return decode(params, encode(params, states, features))
