import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import parabola
from jax.test_util import check_grads

from jaxnae import kalman, nae, nae_df, predictors, states


def _model(key, width=8):
    norm = nae.Normalizer(jnp.zeros(9), jnp.ones(9))
    p = nae_df.init(jax.random.PRNGKey(key + 1), nae.init(jax.random.PRNGKey(key), norm, width, 1))
    rng = np.random.default_rng(key)
    head = nae.Dense(jnp.asarray(rng.normal(scale=0.3, size=p.noise_head.weight.shape)), p.noise_head.bias)
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), p._replace(noise_head=head))


def _throw(n=40, seed=0):
    rng = np.random.default_rng(seed)
    t, p = parabola(n=n, drag=0.3)
    t = t - t[0]
    p = p + rng.normal(scale=1e-3, size=p.shape)
    return jnp.asarray(t), jnp.asarray(p), jnp.ones(n)


def _numpy_update(x, P, C, z, R):
    S = C @ P @ C.T + R
    K = P @ C.T @ np.linalg.inv(S)
    return x + K @ (z - C @ x), P - K @ C @ P


def _numpy_kf(x0, P0, dts, zs, Rs, positions, observed, Q, pos_std):
    """Textbook float64 Kalman filter (standard covariance form), sequential position then acceleration."""
    x, P = np.array(x0, float), np.array(P0, float)
    out = []
    for dt, z, R, pos, obs in zip(dts, zs, Rs, positions, observed):
        A = np.eye(9)
        for i in range(3):
            A[i, 3 + i] = dt
            A[i, 6 + i] = 0.5 * dt**2
            A[3 + i, 6 + i] = dt
        x, P = A @ x, A @ P @ A.T + Q
        for C, zz, RR, use in ((np.eye(9)[6:], z, R, True), (np.eye(9)[:3], pos, pos_std**2 * np.eye(3), obs)):
            if use:
                x, P = _numpy_update(x, P, C, zz, RR)
        out.append((x.copy(), P.copy()))
    return out


@pytest.mark.parametrize("aligned", [True, False])
def test_filter_and_prediction_match_a_numpy_kalman_filter(x64, aligned):
    """Frame i fuses NAE's output of step i (aligned: its estimate for the step i -> i+1) or of step i - 1;
    predictions start from the filtered belief, with (aligned, here) NAE's start (p, v) as its mean's."""
    params = _model(0)
    config = nae_df.FilterConfig(aligned_acceleration=aligned, nae_start=aligned)
    lead = int(aligned)
    t, pos, mask = _throw()
    inputs = states.causal_states(t, pos, mask)
    dts = predictors.time_steps(t)
    forced = nae.teacher_forced(params.nae, inputs, dts)
    filtered = nae_df.filter_observed(params, config, inputs, pos, dts, forced)
    Q = np.diag(np.exp(np.asarray(params.log_q)))
    acc = np.asarray(forced.state[:, 6:9])
    Rs = np.stack([np.asarray(nae_df.measurement_noise(params, config, h)) for h in forced.hidden])
    x0, P0 = np.asarray(inputs[0]), np.diag(np.repeat(np.array(config.init_std) ** 2, 3))
    if aligned:  # frame 0 fuses its own step's acceleration too
        x0, P0 = _numpy_update(x0, P0, np.eye(9)[6:], acc[0], Rs[0])
    np.testing.assert_allclose(filtered.mean[0], x0, rtol=1e-7, atol=1e-9)
    ref = _numpy_kf(x0, P0, np.asarray(dts[:-1]), acc[lead:39 + lead], Rs[lead:39 + lead], np.asarray(pos[1:]),
                    [True] * 39, Q, config.position_std)
    for i, (x, P) in enumerate(ref, start=1):
        np.testing.assert_allclose(filtered.mean[i], x, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(filtered.cov[i], P, rtol=1e-6, atol=1e-12)

    k = 20
    predicted = nae_df.predict_from(params, config, filtered, forced, k, dts)
    run = nae.rollout_from(params.nae, forced, k, dts)
    hidden = np.asarray(run.hidden)
    Rp = np.stack([np.asarray(nae_df.measurement_noise(params, config, h)) for h in hidden])
    steps = 39 - k - lead
    zs = np.asarray(run.state[lead:steps + lead, 6:9])
    x_k = np.asarray(filtered.mean[k]).copy()
    if aligned:
        x_k[:6] = np.asarray(inputs[k, :6])  # teacher_forced without positions starts from the causal state
    ref = _numpy_kf(x_k, np.asarray(filtered.cov[k]), np.asarray(dts[k:k + steps]),
                    zs, Rp[lead:steps + lead], np.zeros((steps, 3)), [False] * steps, Q, config.position_std)
    for j, (x, P) in enumerate(ref):
        np.testing.assert_allclose(predicted.mean[j], x, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(predicted.cov[j], P, rtol=1e-6, atol=1e-12)
    # the reference is sensitive: dropping Q, or pairing the other way, changes the answer
    wrong = _numpy_kf(x_k, np.asarray(filtered.cov[k]), np.asarray(dts[k:k + steps]),
                      zs, Rp[lead:steps + lead], np.zeros((steps, 3)), [False] * steps, 0 * Q, config.position_std)
    assert not np.allclose(predicted.cov[steps - 1], wrong[-1][1], rtol=1e-3)
    other = 1 - lead
    wrong = _numpy_kf(x_k, np.asarray(filtered.cov[k]), np.asarray(dts[k:k + steps]),
                      np.asarray(run.state[other:steps + other, 6:9]), Rp[other:steps + other], np.zeros((steps, 3)),
                      [False] * steps, Q, config.position_std)
    assert not np.allclose(predicted.mean[steps - 1], wrong[-1][0], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("aligned,nae_start,start_window", [(True, True, 8), (True, True, 0), (False, True, 8),
                                                             (True, False, 8)])
def test_filter_that_trusts_nae_predicts_what_nae_predicts(x64, aligned, nae_start, start_window):
    """With R_t -> 0, the aligned NAE-DF started from NAE's (p, v) predicts NAE's goal, every k, both starts;
    pairing each frame with the previous step's estimate (every acceleration one step late), or starting from
    the filter's own (p, v), does not."""
    params = _model(3)
    head = nae.Dense(0 * params.noise_head.weight, jnp.zeros(6).at[jnp.array([0, 2, 5])].set(jnp.log(jnp.expm1(1e-5))))
    params = params._replace(noise_head=head)
    filt = nae_df.FilterConfig(min_accel_std=1e-6, aligned_acceleration=aligned, nae_start=nae_start)
    config = predictors.ModelConfig(width=8, layers=1, start_window=start_window, filter=filt)
    t, pos, mask = _throw(seed=7)
    length = jnp.asarray(len(t))
    df = predictors.nae_df_goal_predictions(params, config, t, pos, mask, length)
    ref = predictors.nae_goal_predictions(params.nae, config._replace(model="nae"), t, pos, mask, length)
    valid = np.isfinite(np.asarray(ref[:, 0]))
    assert valid.sum() > 20 and np.array_equal(valid, np.isfinite(np.asarray(df[:, 0])))
    err = np.abs(np.asarray(df) - np.asarray(ref))[valid].max()
    if aligned and nae_start:
        assert err < 1e-6
    else:
        assert err > 1e-4


def test_noise_is_positive_definite_and_covariances_symmetric(x64):
    params = _model(1)
    config = nae_df.FilterConfig()
    rng = np.random.default_rng(5)
    for _ in range(20):
        R = np.asarray(nae_df.measurement_noise(params, config, jnp.asarray(rng.normal(scale=3, size=8))))
        np.testing.assert_allclose(R, R.T, atol=1e-12)
        assert np.linalg.eigvalsh(R).min() >= config.min_accel_std**2 * 0.99
    t, pos, mask = _throw(seed=3)
    beliefs = predictors.nae_df_trajectory(params, predictors.ModelConfig(width=8, layers=1), t, pos, mask, 60)
    cov = np.asarray(beliefs.cov)
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-15)
    assert np.linalg.eigvalsh(cov).min() > 0
    assert np.all(np.diff(np.asarray(cov)[:, 0, 0]) > 0)  # uncertainty grows while predicting


def test_gradients_through_the_filter(x64):
    params = _model(2)
    config = nae_df.FilterConfig()
    t, pos, mask = _throw(n=16, seed=4)
    inputs = states.causal_states(t, pos, mask)
    dts = predictors.time_steps(t)
    target = states.centred_states(t, pos, mask)

    def loss(log_q, head_w, pos):
        p = params._replace(log_q=log_q, noise_head=params.noise_head._replace(weight=head_w))
        forced = nae.teacher_forced(p.nae, inputs, dts)
        filtered = nae_df.filter_observed(p, config, inputs, pos, dts, forced)
        pred = nae_df.predict_from(p, config, filtered, forced, 10, dts, steps=5)
        nll = jax.vmap(kalman.gaussian_nll)(target[11:16], pred)
        return jnp.sum(nll) + jnp.sum(jax.vmap(kalman.gaussian_nll)(target[:11], jax.tree.map(lambda x: x[:11], filtered)))

    check_grads(jax.jit(loss), (params.log_q, params.noise_head.weight, pos), order=1, modes=["rev"], atol=1e-4,
                rtol=1e-4)


def test_initial_noise_is_what_the_training_config_asks(x64):
    """train.Config's init_q_std_* / init_r_std reach NAE-DF's Q and R at the start (R up to the small head
    weights), through predictors.init_params."""
    from jaxnae import train

    config = train.Config(model="nae_df", width=16, layers=1, init_q_std_velocity=0.02, init_r_std=0.7)
    norm = nae.Normalizer(jnp.zeros(9), jnp.ones(9))
    params = predictors.init_params(train.model_config(config), jax.random.PRNGKey(0), norm,
                                    **train.filter_init(config))
    np.testing.assert_allclose(np.sqrt(np.exp(np.asarray(params.log_q))),
                               np.repeat([1e-4, 0.02, 1.0], 3), rtol=1e-5)
    r = nae_df.measurement_noise(params, nae_df.FilterConfig(), jnp.zeros(16))
    np.testing.assert_allclose(np.asarray(r), (0.7**2 + 0.05**2) * np.eye(3), rtol=1e-5, atol=1e-12)
    default = predictors.init_params(train.model_config(train.Config(model="nae_df", width=16, layers=1)),
                                     jax.random.PRNGKey(0), norm)
    assert not np.allclose(np.asarray(nae_df.measurement_noise(default, nae_df.FilterConfig(), jnp.zeros(16))),
                           np.asarray(r))
