import jax
import jax.numpy as jnp
import numpy as np
from conftest import parabola

from jaxnae import augment, data, states


def test_quadratic_is_recovered_exactly():
    t, p = parabola(n=60)
    t = t - t[0]
    mask = np.ones(60, np.float32)
    for fn in (states.causal_states, states.centred_states):
        x = np.asarray(fn(t.astype(np.float32), p.astype(np.float32), mask))
        v = np.array([0.3, 4.0, 5.0]) + np.array([0, -9.81, 0]) * t[:, None]
        np.testing.assert_allclose(x[5:-8, :3], p[5:-8], atol=2e-5)
        np.testing.assert_allclose(x[5:-8, 3:6], v[5:-8], atol=2e-3)
        np.testing.assert_allclose(x[5:-8, 6:9], np.tile([0, -9.81, 0], (len(x) - 13, 1)), atol=0.1)


def test_causal_states_ignore_the_future_and_centred_do_not():
    rng = np.random.default_rng(1)
    t, p = parabola(n=50)
    t = (t - t[0]).astype(np.float32)
    p = (p + rng.normal(scale=1e-3, size=p.shape)).astype(np.float32)
    mask = np.ones(50, np.float32)
    later = p.copy()
    later[31:] += rng.normal(scale=0.05, size=later[31:].shape)
    a = np.asarray(states.causal_states(t, p, mask))
    b = np.asarray(states.causal_states(t, later, mask))
    np.testing.assert_array_equal(a[:31], b[:31])
    assert not np.allclose(a[31:], b[31:])
    c = np.asarray(states.centred_states(t, p, mask))
    d = np.asarray(states.centred_states(t, later, mask))
    assert not np.allclose(c[25:31], d[25:31])


def test_numpy_savgol_reference_on_uneven_time():
    """Each state is the least-squares quadratic of its window (a float64 numpy reference)."""
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.006, 0.011, size=40))
    p = rng.normal(size=(40, 3))
    x = np.asarray(states.causal_states(t.astype(np.float32), p.astype(np.float32), np.ones(40, np.float32), 8))
    for k in (8, 20, 39):
        tau = t[k - 7:k + 1] - t[k]
        basis = np.stack([np.ones_like(tau), tau, 0.5 * tau**2], 1)
        coef = np.linalg.lstsq(basis, p[k - 7:k + 1], rcond=None)[0]
        np.testing.assert_allclose(x[k], coef.reshape(9), rtol=2e-3, atol=2e-3)


def test_augmentation_keeps_speeds_and_gravity_direction():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(30, 9)).astype(np.float32)
    x[:, 6:9] = [0.0, -9.81, 0.0]
    for seed in range(5):
        rot, shift = augment.sample(jax.random.PRNGKey(seed), augment.AugmentConfig())
        y = np.asarray(augment.transform_states(x, rot, np.array([0.5, 0, 0.2]), shift))
        np.testing.assert_allclose(np.linalg.norm(y[:, 3:6], axis=1), np.linalg.norm(x[:, 3:6], axis=1), rtol=1e-5)
        np.testing.assert_allclose(y[:, 6:9], x[:, 6:9], atol=1e-5)  # gravity stays along -y
        np.testing.assert_allclose(y[:, 4], x[:, 4], atol=1e-6)  # vertical velocity unchanged
        # distances between positions are kept (a rigid motion)
        np.testing.assert_allclose(np.linalg.norm(y[1:, :3] - y[:-1, :3], axis=1),
                                   np.linalg.norm(x[1:, :3] - x[:-1, :3], axis=1), rtol=1e-4)
    assert not np.allclose(y[:, 3:6], x[:, 3:6])


def _propagated(t, p0, v0, acc):
    """Positions of frames 0..W-1 stepped the way ``nae.propagate`` steps (acceleration of the next frame),
    float64 numpy: the model the known-acceleration fit assumes."""
    p, v, out = np.asarray(p0, float), np.asarray(v0, float), [np.asarray(p0, float)]
    for j in range(1, len(t)):
        d = t[j] - t[j - 1]
        p, v = p + v * d + 0.5 * acc[j] * d**2, v + acc[j] * d
        out.append(p)
    return np.stack(out), v


def test_known_acceleration_fit_recovers_the_newest_state_and_is_least_squares(x64):
    rng = np.random.default_rng()
    w = 10
    t = np.cumsum(rng.uniform(1 / 140, 1 / 100, size=w))
    acc = np.array([0, -9.81, 0]) + rng.normal(scale=4.0, size=(w, 3))  # fast-changing, as on a tumbling object
    pos, v_end = _propagated(t, rng.normal(size=3), rng.normal(scale=3.0, size=3), acc)
    weight = np.ones(w)
    p, v = states.known_acceleration_fit(t, pos, weight, acc)
    np.testing.assert_allclose(p, pos[-1], atol=1e-10)
    np.testing.assert_allclose(v, v_end, atol=1e-8)
    # a quadratic fit to the same positions misses the velocity: what the known acceleration buys
    quad = np.asarray(states.local_quadratic_state(t, pos, weight, w - 1, before=w - 1, after=0))
    assert np.abs(quad[3:6] - v_end).max() > 1e-3
    # with noise and empty slots: the weighted least-squares line through p_j - D_j (numpy reference)
    noisy = pos + rng.normal(scale=1e-3, size=pos.shape)
    weight[:3] = 0.0
    p, v = states.known_acceleration_fit(t, noisy, weight, acc)
    d_offset = pos - pos[-1] - v_end * (t - t[-1])[:, None]  # D_j, the acceleration's part of the positions
    basis = np.stack([np.ones(w), t - t[-1]], 1)[3:]
    coef = np.linalg.lstsq(basis, (noisy - d_offset)[3:], rcond=None)[0]
    np.testing.assert_allclose(p, coef[0], atol=1e-9)
    np.testing.assert_allclose(v, coef[1], atol=1e-7)


def test_known_acceleration_states_fall_back_at_the_start_and_on_padding(x64):
    rng = np.random.default_rng()
    n, w = 20, 6
    t = np.cumsum(np.full(n, 1 / 120))
    acc = rng.normal(size=(n, 3))
    pos, _ = _propagated(t, np.zeros(3), np.array([1.0, 4.0, 5.0]), acc)
    mask = np.ones(n)
    mask[17:] = 0.0
    fallback = rng.normal(size=(n, 9))
    out = np.asarray(states.known_acceleration_states(t, pos, mask, acc, w, fallback))
    np.testing.assert_array_equal(out[:2], fallback[:2])  # one or two frames: too few to fit
    np.testing.assert_array_equal(out[17:], fallback[17:])  # padded frames
    for k in (2, 9, 16):  # from three frames on: the fit of the last (up to) w frames, a = the given one
        lo = max(0, k - w + 1)
        p, v = states.known_acceleration_fit(t[lo:k + 1], pos[lo:k + 1], np.ones(k + 1 - lo), acc[lo:k + 1])
        np.testing.assert_allclose(out[k], np.concatenate([p, v, acc[k]]), atol=1e-9)
    np.testing.assert_allclose(out[2:17, :3], pos[2:17], atol=1e-9)  # noise-free: exact


def test_augmentation_turns_the_orientation_with_the_world():
    """A body-fixed point p + R r, moved by the augmentation, is the moved p plus the moved R times the same r."""
    rng = np.random.default_rng()
    rot_body = data.rotation_matrices(rng.normal(size=(20, 4)))
    p, r = rng.normal(size=(20, 3)), rng.normal(scale=0.05, size=3)
    pivot = np.array([0.5, 0.0, 0.2])
    for seed in range(3):
        rot, shift = augment.sample(jax.random.PRNGKey(int(rng.integers(1 << 30)) + seed), augment.AugmentConfig())
        moved = np.asarray(augment.transform_orientations(jnp.asarray(rot_body), rot))
        np.testing.assert_allclose(np.asarray(augment.transform_positions(p + rot_body @ r, rot, pivot, shift)),
                                   np.asarray(augment.transform_positions(p, rot, pivot, shift)) + moved @ r, atol=1e-5)
        np.testing.assert_allclose(moved @ np.swapaxes(moved, -1, -2), np.broadcast_to(np.eye(3), moved.shape), atol=1e-5)
        wrong = rot_body @ np.asarray(rot)  # turning the body frame instead of the world
        turn = np.arccos(np.clip((np.trace(np.asarray(rot)) - 1.0) / 2.0, -1.0, 1.0))  # rad; random, may be small
        assert np.abs(wrong - moved).max() > 0.2 * turn  # over 20 random bodies the gap is at least 0.59 * turn
