"""NAE's rollouts against the constant-acceleration equations written out in float64 numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnae import nae


def _params(key, width=16):
    norm = nae.Normalizer(jnp.zeros(9), jnp.ones(9))
    return nae.init(key, norm, width, 1)


def _numpy_step(start, accel, dt):
    p, v = start[:3], start[3:6]
    return np.concatenate([p + v * dt + 0.5 * accel * dt**2, v + accel * dt, accel])


def test_teacher_forced_physics_starts_from_the_fitted_or_the_measured_position(x64):
    rng = np.random.default_rng()
    params = _params(jax.random.PRNGKey(int(rng.integers(1 << 30))))
    t_len = 12
    states = rng.normal(size=(t_len, 9))
    positions = states[:, :3] + rng.normal(scale=0.01, size=(t_len, 3))
    dts = rng.uniform(1 / 130, 1 / 110, size=t_len)
    for measured in (False, True):
        out = nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts),
                                 jnp.asarray(positions) if measured else None)
        accel = np.asarray(out.state)[:, 6:9]  # the decoder's estimate, which both settings share
        start = states.copy()
        if measured:
            start[:, :3] = positions
        expected = np.stack([_numpy_step(start[i], accel[i], dts[i]) for i in range(t_len)])
        np.testing.assert_allclose(np.asarray(out.state), expected, rtol=1e-12, atol=1e-12)
        wrong = states if measured else np.concatenate([positions, states[:, 3:]], 1)
        wrong_expected = np.stack([_numpy_step(wrong[i], accel[i], dts[i]) for i in range(t_len)])
        assert np.abs(np.asarray(out.state)[:, :3] - wrong_expected[:, :3]).max() > 1e-3


def test_free_run_continues_from_the_teacher_forced_state(x64):
    rng = np.random.default_rng()
    params = _params(jax.random.PRNGKey(int(rng.integers(1 << 30))))
    states = jnp.asarray(rng.normal(size=(10, 9)))
    dts = jnp.full(10, 1 / 120)
    forced = nae.teacher_forced(params, states, dts)
    run = nae.rollout_from(params, forced, 4, dts, 5)
    np.testing.assert_allclose(run.state[0], forced.state[4])
    for j in range(1, 5):  # each later row is one physics step from the previous with its own acceleration
        np.testing.assert_allclose(run.state[j], _numpy_step(np.asarray(run.state[j - 1]), np.asarray(run.state[j, 6:9]),
                                                             1 / 120), rtol=1e-12, atol=1e-12)


def _numpy_known_acceleration_start(t, positions, acc):
    """(p, v) of the window's last frame: least squares over (p, v) of its first frame, forward-stepped with
    ``acc`` (a parametrisation other than the library's), float64."""
    n = len(t)
    rows_p, rows_v, vel = [np.zeros(3)], [np.zeros(3)], np.zeros(3)
    for j in range(1, n):  # the acceleration's own part, from rest at the first frame
        d = t[j] - t[j - 1]
        rows_p.append(rows_p[-1] + vel * d + 0.5 * acc[j] * d**2)
        vel = vel + acc[j] * d
        rows_v.append(vel)
    tau = t - t[0]
    coef = np.linalg.lstsq(np.stack([np.ones(n), tau], 1), positions - np.stack(rows_p), rcond=None)[0]
    return coef[0] + coef[1] * tau[-1] + rows_p[-1], coef[1] + rows_v[-1]


def test_teacher_forced_known_acceleration_start(x64):
    """start_window W: the physics step from frame i starts from the (p, v) fitted to frames i-W+1..i with NAE's
    one-step accelerations (frame j's made at frame j - 1); before three frames, from the causal state."""
    rng = np.random.default_rng()
    params = _params(jax.random.PRNGKey(int(rng.integers(1 << 30))))
    t_len, w = 14, 5
    states = rng.normal(size=(t_len, 9))
    positions = states[:, :3] + rng.normal(scale=0.01, size=(t_len, 3))
    dts = rng.uniform(1 / 130, 1 / 110, size=t_len)
    out = nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts), jnp.asarray(positions), w)
    accel = np.asarray(out.state)[:, 6:9]
    given = np.concatenate([states[:1, 6:9], accel[:-1]])
    t = np.concatenate([[0.0], np.cumsum(dts[:-1])])
    for i in range(t_len):
        lo = max(0, i - w + 1)
        if i + 1 - lo >= 3:
            p, v = _numpy_known_acceleration_start(t[lo:i + 1], positions[lo:i + 1], given[lo:i + 1])
            start = np.concatenate([p, v, np.zeros(3)])
        else:
            start = states[i]
        # atol: the (p, v) come from a least-squares fit over 3-5 frames 8 ms apart of random states (|v| up to
        # ~40 m/s), which turns float64 rounding into up to ~2e-9 m (measured); a wrong start is off by > 1e-2
        np.testing.assert_allclose(np.asarray(out.state[i]), _numpy_step(start, accel[i], dts[i]), atol=1e-7)
    causal = nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts))
    np.testing.assert_allclose(causal.state[:, 6:9], accel)  # the network is the same; only the start moved
    assert np.abs(np.asarray(causal.state[3:, :6]) - np.asarray(out.state[3:, :6])).max() > 1e-2
    with pytest.raises(ValueError, match="positions"):
        nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts), None, w)


def _numpy_encoder_lstm_accelerations(params, states, features):
    """Decoder accelerations of the teacher-forced run with the encoder written out in float64 numpy,
    tanh(W [x̂; f] + b) on the normalised state x̂ and the features f; the LSTM cell is ``jaxnae.lstm``'s (tested
    against numpy in test_lstm)."""
    from jaxnae import lstm as lstm_lib

    enc_w, enc_b = (np.asarray(x) for x in params.encoder)
    x = np.concatenate([(states - np.asarray(params.norm.mean)) / np.asarray(params.norm.std), features], 1)
    emb = np.tanh(x @ enc_w + enc_b)
    carry = lstm_lib.zero_carry(params.lstm)
    out = []
    for e in emb:
        carry, h = lstm_lib.step(params.lstm, carry, jnp.asarray(e))
        out.append(np.asarray(nae.decode(params, h))[6:9])
    return np.stack(out)


def test_orientation_features_enter_through_the_encoder_only(x64):
    rng = np.random.default_rng()
    norm = nae.Normalizer(jnp.zeros(9), jnp.ones(9))
    key = jax.random.PRNGKey(int(rng.integers(1 << 30)))
    params = nae.init(key, norm, 16, 1, n_features=9)
    assert params.encoder.weight.shape == (18, 16) and nae.n_features(params) == 9
    states, dts = rng.normal(size=(10, 9)), np.full(10, 1 / 120)
    features = rng.normal(size=(10, 9))
    out = nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts), features=jnp.asarray(features))
    np.testing.assert_allclose(np.asarray(out.state)[:, 6:9],
                               _numpy_encoder_lstm_accelerations(params, states, features), rtol=1e-10, atol=1e-12)
    other = nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts), features=jnp.asarray(-features))
    assert np.abs(np.asarray(other.state) - np.asarray(out.state)).max() > 1e-4  # the features are read
    # with their encoder rows zeroed, the model is the plain one made of the same other weights
    plain = params._replace(encoder=nae.Dense(params.encoder.weight[:9], params.encoder.bias))
    muted = params._replace(encoder=nae.Dense(params.encoder.weight.at[9:].set(0.0), params.encoder.bias))
    np.testing.assert_allclose(
        np.asarray(nae.teacher_forced(muted, jnp.asarray(states), jnp.asarray(dts), features=jnp.asarray(features)).state),
        np.asarray(nae.teacher_forced(plain, jnp.asarray(states), jnp.asarray(dts)).state), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="reads 9 features"):
        nae.teacher_forced(params, jnp.asarray(states), jnp.asarray(dts))
    with pytest.raises(ValueError, match="reads 0 features"):
        nae.teacher_forced(plain, jnp.asarray(states), jnp.asarray(dts), features=jnp.asarray(features))
