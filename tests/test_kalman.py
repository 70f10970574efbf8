"""jaxnae.kalman against independent float64 numpy / scipy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from jax.test_util import check_grads

from jaxnae import kalman
from jaxnae.kalman import Gaussian

pytestmark = pytest.mark.usefixtures("x64")  # float64 throughout this file

N = 9


def random_spd(rng, n, scale=1.0):
    M = rng.normal(size=(n, n))
    return scale * (M @ M.T / n + 0.1 * np.eye(n))


def C_random(rng, k=4):
    return rng.normal(size=(k, N))


def C_accel():
    return np.hstack([np.zeros((3, 6)), np.eye(3)])


def C_position():
    return np.hstack([np.eye(3), np.zeros((3, 6))])


C_KINDS = {
    "random2": lambda rng: C_random(rng, 2),
    "random5": lambda rng: C_random(rng, 5),
    "accel": lambda rng: C_accel(),
    "position": lambda rng: C_position(),
}


def paper_A(dt):
    """The paper's A written out literally, row by row."""
    h = 0.5 * dt**2
    return np.array([
        [1, 0, 0, dt, 0, 0, h, 0, 0],
        [0, 1, 0, 0, dt, 0, 0, h, 0],
        [0, 0, 1, 0, 0, dt, 0, 0, h],
        [0, 0, 0, 1, 0, 0, dt, 0, 0],
        [0, 0, 0, 0, 1, 0, 0, dt, 0],
        [0, 0, 0, 0, 0, 1, 0, 0, dt],
        [0, 0, 0, 0, 0, 0, 1, 0, 0],
        [0, 0, 0, 0, 0, 0, 0, 1, 0],
        [0, 0, 0, 0, 0, 0, 0, 0, 1],
    ], dtype=np.float64)


def np_predict(m, P, A, Q):
    return A @ m, A @ P @ A.T + Q


def np_update(m, P, z, C, R):
    """Textbook Kalman update, standard covariance form P - K C P."""
    S = C @ P @ C.T + R
    K = P @ C.T @ np.linalg.inv(S)
    return m + K @ (z - C @ m), P - K @ C @ P, z - C @ m, S


def np_condition(m, P, z, C, R):
    """Condition the joint Gaussian of (x, z) on z, via the joint precision.

    [x; z] = T [x; r] with T = [[I, 0], [C, I]], r ~ N(0, R) independent of x.
    """
    k = C.shape[0]
    T = np.block([[np.eye(N), np.zeros((N, k))], [C, np.eye(k)]])
    cov = T @ np.block([[P, np.zeros((N, k))], [np.zeros((k, N)), R]]) @ T.T
    mean = T @ np.concatenate([m, np.zeros(k)])
    L = np.linalg.inv(cov)
    Lxx, Lxz = L[:N, :N], L[:N, N:]
    cov_post = np.linalg.inv(Lxx)
    return mean[:N] - cov_post @ Lxz @ (z - mean[N:]), cov_post


def random_problem(rng, c_kind):
    C = C_KINDS[c_kind](rng)
    k = C.shape[0]
    return dict(
        m=rng.normal(size=N) * np.repeat([2.0, 5.0, 10.0], 3),
        P=random_spd(rng, N),
        Q=random_spd(rng, N, 0.01),
        dt=rng.uniform(1e-3, 0.1),
        z=rng.normal(size=k) * 3,
        C=C,
        R=random_spd(rng, k, 0.5),
    )


def as_jax(pr):
    return {key: jnp.asarray(v) for key, v in pr.items()}


# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_transition_matches_paper_and_composes(seed):
    rng = np.random.default_rng(seed)
    dt1, dt2 = rng.uniform(-0.2, 0.5, size=2)
    A = jax.jit(kalman.constant_acceleration_transition)
    np.testing.assert_allclose(A(dt1), paper_A(dt1), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(A(dt1) @ A(dt2), A(dt1 + dt2), rtol=1e-13, atol=1e-14)
    # Physics: a state with constant acceleration moves by v dt + a dt²/2.
    x = rng.normal(size=N)
    p, v, a = x[:3], x[3:6], x[6:]
    want = np.concatenate([p + v * dt1 + 0.5 * a * dt1**2, v + a * dt1, a])
    np.testing.assert_allclose(A(dt1) @ x, want, rtol=1e-13, atol=1e-14)
    # Wrong answer: the transpose is not the paper's matrix.
    assert not np.allclose(np.asarray(A(dt1)), paper_A(dt1).T)
    assert kalman.constant_acceleration_transition(1).dtype == jnp.float64


def test_acceleration_observation_matrix():
    np.testing.assert_array_equal(kalman.acceleration_observation_matrix(), C_accel())


@pytest.mark.parametrize("c_kind", list(C_KINDS))
@pytest.mark.parametrize("seed", range(2))
def test_predict_update_match_textbook_kf(c_kind, seed):
    rng = np.random.default_rng(100 + seed)
    pr = random_problem(rng, c_kind)
    j = as_jax(pr)

    @jax.jit
    def step(m, P, dt, Q, z, C, R):
        A = kalman.constant_acceleration_transition(dt)
        prior = kalman.predict(Gaussian(m, P), A, Q)
        post, innov = kalman.update(prior, z, C, R)
        return prior, post, innov

    prior, post, innov = step(j["m"], j["P"], j["dt"], j["Q"], j["z"], j["C"], j["R"])
    A = paper_A(pr["dt"])
    m_bar, P_bar = np_predict(pr["m"], pr["P"], A, pr["Q"])
    np.testing.assert_allclose(prior.mean, m_bar, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(prior.cov, P_bar, rtol=1e-12, atol=1e-12)

    m_post, P_post, resid, S = np_update(m_bar, P_bar, pr["z"], pr["C"], pr["R"])
    np.testing.assert_allclose(post.mean, m_post, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(post.cov, P_post, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(innov.mean, resid, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(innov.cov, S, rtol=1e-12, atol=1e-12)

    m_c, P_c = np_condition(m_bar, P_bar, pr["z"], pr["C"], pr["R"])
    np.testing.assert_allclose(post.mean, m_c, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(post.cov, P_c, rtol=1e-8, atol=1e-10)

    for cov in (prior.cov, post.cov, innov.cov):
        cov = np.asarray(cov)
        assert np.array_equal(cov, cov.T)  # exactly symmetric
        assert np.linalg.eigvalsh(cov).min() > 0
        np.linalg.cholesky(cov)

    # Wrong answers must not match: transposed A, missing Q.
    m_t, P_t = np_predict(pr["m"], pr["P"], A.T, pr["Q"])
    assert not (np.allclose(prior.mean, m_t) and np.allclose(prior.cov, P_t))
    _, P_noq = np_predict(pr["m"], pr["P"], A, 0 * pr["Q"])
    assert not np.allclose(prior.cov, P_noq)
    # ... and an update that forgets R in S.
    m_nor, P_nor, _, _ = np_update(m_bar, P_bar, pr["z"], pr["C"], 1e-9 * pr["R"])
    assert not (np.allclose(post.mean, m_nor) and np.allclose(post.cov, P_nor))


def test_scanned_filter_with_precise_sensor_matches_textbook():
    """30 scanned steps with a near-perfect position sensor: the covariance
    stays exactly symmetric and positive definite, and agrees with the
    textbook filter run step by step."""
    rng = np.random.default_rng(7)
    C, R = C_position(), 1e-8 * np.eye(3)
    A, Q = paper_A(0.01), random_spd(rng, N, 1e-4)
    b = Gaussian(jnp.zeros(N), jnp.asarray(random_spd(rng, N)))
    m, P = np.zeros(N), np.asarray(b.cov)
    zs = rng.normal(size=(30, 3))

    def body(b, z):
        b = kalman.predict(b, A, Q)
        b, _ = kalman.update(b, z, C, R)
        return b, None

    b, _ = jax.jit(lambda b, zs: jax.lax.scan(body, b, zs))(b, zs)
    for z in zs:
        m, P = np_predict(m, P, A, Q)
        m, P, _, _ = np_update(m, P, z, C, R)
    cov = np.asarray(b.cov)
    assert np.array_equal(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0
    np.testing.assert_allclose(b.mean, m, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(cov, 0.5 * (P + P.T), rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_gaussian_nll_mahalanobis_and_paper_l4(seed):
    rng = np.random.default_rng(200 + seed)
    n = [9, 3, 5][seed]
    m, P = rng.normal(size=n), random_spd(rng, n, 10.0 ** rng.uniform(-2, 1))
    x = m + rng.normal(size=n)
    b = Gaussian(jnp.asarray(m), jnp.asarray(P))
    want_nll = -scipy.stats.multivariate_normal(m, P).logpdf(x)
    np.testing.assert_allclose(jax.jit(kalman.gaussian_nll)(x, b), want_nll, rtol=1e-12)
    d = x - m
    maha = d @ np.linalg.inv(P) @ d
    np.testing.assert_allclose(kalman.mahalanobis_sq(x, b), maha, rtol=1e-11)
    gamma = 0.37
    want_l4 = maha + gamma * np.linalg.det(P)
    np.testing.assert_allclose(kalman.paper_l4(x, b, gamma), want_l4, rtol=1e-11)
    # Wrong answers: L4 is not the NLL, and uses det not log det.
    assert not np.isclose(float(kalman.paper_l4(x, b, gamma)), want_nll)
    assert not np.isclose(
        float(kalman.paper_l4(x, b, gamma)), maha + gamma * np.log(np.linalg.det(P))
    )
    # An NLL without the 2π constant is wrong.
    assert not np.isclose(float(kalman.gaussian_nll(x, b)), 0.5 * maha + 0.5 * np.log(np.linalg.det(P)))


def test_vmap_over_batch():
    rng = np.random.default_rng(300)
    B = 4
    probs = [random_problem(rng, "accel") for _ in range(B)]
    stack = {k: jnp.asarray(np.stack([p[k] for p in probs])) for k in probs[0]}
    xs = rng.normal(size=(B, N))

    def one(m, P, dt, Q, z, C, R, x):
        prior = kalman.predict(Gaussian(m, P), kalman.constant_acceleration_transition(dt), Q)
        post, innov = kalman.update(prior, z, C, R)
        return (post, innov, kalman.gaussian_nll(x, post),
                kalman.paper_l4(x, post, 0.1), kalman.mahalanobis_sq(x, post))

    keys = ["m", "P", "dt", "Q", "z", "C", "R"]
    batched = jax.jit(jax.vmap(one))(*[stack[k] for k in keys], jnp.asarray(xs))
    one_jit = jax.jit(one)
    for i in range(B):
        single = one_jit(*[jnp.asarray(probs[i][k]) for k in keys], jnp.asarray(xs[i]))
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)


def test_gradients_through_scanned_filter():
    rng = np.random.default_rng(400)
    C = jnp.asarray(C_accel())
    A = kalman.constant_acceleration_transition(0.02)
    P0 = jnp.asarray(random_spd(rng, N))
    zs = jnp.asarray(rng.normal(size=(3, 3)))
    x_gt = jnp.asarray(rng.normal(size=(3, N)))

    def loss(m0, R, Q):
        def body(b, inp):
            z, x = inp
            b = kalman.predict(b, A, Q)
            b, innov = kalman.update(b, z, C, R)
            out = kalman.gaussian_nll(x, b) + kalman.paper_l4(x, b, 0.5) + kalman.gaussian_nll(
                jnp.zeros(3), innov)
            return b, out

        b, outs = jax.lax.scan(body, Gaussian(m0, P0), (zs, x_gt))
        return jnp.sum(outs) + jnp.sum(b.mean) + jnp.sum(b.cov)

    args = (jnp.asarray(rng.normal(size=N)), jnp.asarray(random_spd(rng, 3)),
            jnp.asarray(random_spd(rng, N, 0.1)))
    check_grads(jax.jit(loss), args, order=1, modes=["rev"])


def _dot_precisions(fn, *args) -> list:
    """The precision attribute of every dot product in ``fn``'s lowered program."""
    text = jax.jit(fn).lower(*args).as_text()
    lines = [line for line in text.splitlines() if "dot_general" in line]
    return [line.split("precision = ")[1].split("]")[0] + "]" if "precision = " in line else "none" for line in lines]


def test_filter_products_run_at_full_precision_and_the_network_at_the_default():
    """A GPU's default float32 product (TF32 on an H100) broke NAE-DF training with NaN gradients; every
    product of the covariance algebra is pinned to HIGHEST, the LSTM's stay at the fast default, and on
    this CPU the pinned functions give the same bits as without the pin."""
    from jaxnae import linalg, lstm, nae, nae_df
    rng = np.random.default_rng(11)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    P, Q, R = f32(random_spd(rng, N)), f32(random_spd(rng, N, 1e-3)), f32(random_spd(rng, 3))
    belief = Gaussian(f32(rng.normal(size=N)), P)
    A, C = f32(kalman.constant_acceleration_transition(1 / 120)), f32(C_accel())
    z, x = f32(rng.normal(size=3)), f32(rng.normal(size=N))
    head = nae_df.NAEDFParams(None, nae.Dense(f32(rng.normal(size=(8, 6))), f32(np.zeros(6))), f32(np.zeros(9)))
    pinned = [(kalman.predict, (belief, A, Q)), (kalman.update, (belief, z, C, R)),
              (kalman.gaussian_nll, (x, belief)), (kalman.mahalanobis_sq, (x, belief)),
              (linalg.cho_solve, (linalg.cholesky(P), x)),
              (kalman.parallel_filter, (belief, jnp.stack([A] * 3), Q, jnp.stack([z] * 3), C, jnp.stack([R] * 3))),
              (lambda h: nae_df.measurement_noise(head, nae_df.FilterConfig(), h), (f32(rng.normal(size=8)),))]
    for fn, args in pinned:
        found = _dot_precisions(fn, *args)
        assert found and set(found) == {"[HIGHEST, HIGHEST]"}, (fn, found)
        if hasattr(fn, "__wrapped__"):
            for a, b in zip(jax.tree.leaves(fn(*args)), jax.tree.leaves(fn.__wrapped__(*args))):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    cell = lstm.init_cell(jax.random.PRNGKey(0), 4, 8)
    found = _dot_precisions(lstm.cell, cell, f32(np.zeros(8)), f32(np.zeros(8)), f32(np.zeros(4)))
    assert found == ["[DEFAULT, DEFAULT]"]


@pytest.mark.parametrize("c_kind,steps", [("accel", 37), ("random2", 16), ("position", 1)])
def test_parallel_filter_matches_textbook_kf_step_by_step(c_kind, steps):
    """The associative-scan filter against the textbook filter run frame by frame in float64 numpy: varying
    steps, a measurement noise per step; an odd count, a power of two and a single step."""
    rng = np.random.default_rng(steps)
    C = C_KINDS[c_kind](rng)
    k = C.shape[0]
    dts = rng.uniform(1e-3, 0.05, steps)
    A = np.stack([paper_A(dt) for dt in dts])
    Q = random_spd(rng, N, 0.01)
    R = np.stack([random_spd(rng, k, 0.5) for _ in range(steps)])
    z = rng.normal(size=(steps, k)) * 3
    m, P = rng.normal(size=N) * np.repeat([2.0, 5.0, 10.0], 3), random_spd(rng, N)
    out = jax.jit(kalman.parallel_filter)(Gaussian(jnp.asarray(m), jnp.asarray(P)), jnp.asarray(A), jnp.asarray(Q),
                                          jnp.asarray(z), jnp.asarray(C), jnp.asarray(R))
    means, covs = [], []
    for t in range(steps):
        m, P = np_predict(m, P, A[t], Q)
        m, P, _, _ = np_update(m, P, z[t], C, R[t])
        means.append(m)
        covs.append(P)
    np.testing.assert_allclose(out.mean, np.stack(means), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out.cov, np.stack(covs), rtol=1e-8, atol=1e-11)
    assert np.array_equal(np.asarray(out.cov), np.swapaxes(np.asarray(out.cov), 1, 2))


def test_parallel_filter_in_float32_stays_near_the_float64_filter():
    """120 steps of NAE-DF's look-ahead shape (constant-acceleration A at 120 Hz, acceleration measured, small
    process noise) in float32: within float32 rounding of the float64 filter, covariance positive definite."""
    rng = np.random.default_rng(5)
    steps = 120
    A = np.stack([paper_A(1 / 120)] * steps)
    Q = np.diag(np.repeat([1e-8, 1e-5, 1.0], 3))
    R = np.stack([random_spd(rng, 3, 0.3) for _ in range(steps)])
    z = rng.normal(size=(steps, 3)) + np.array([0.0, -9.81, 0.0])
    m, P = rng.normal(size=N), np.diag(np.repeat([1e-6, 1e-3, 1.0], 3))
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    out = jax.jit(kalman.parallel_filter)(Gaussian(f32(m), f32(P)), f32(A), f32(Q), f32(z), f32(C_accel()), f32(R))
    means, covs = [], []
    for t in range(steps):
        m, P = np_predict(m, P, A[t], Q)
        m, P, _, _ = np_update(m, P, z[t], C_accel(), R[t])
        means.append(m)
        covs.append(P)
    ref_mean, ref_cov = np.stack(means), np.stack(covs)
    assert out.mean.dtype == jnp.float32
    np.testing.assert_allclose(out.mean, ref_mean, rtol=1e-4, atol=1e-4)
    scale = np.sqrt(np.einsum("tii->ti", ref_cov))  # correlations: entries span ten orders of magnitude
    np.testing.assert_allclose(np.asarray(out.cov) / (scale[:, :, None] * scale[:, None, :]),
                               ref_cov / (scale[:, :, None] * scale[:, None, :]), atol=1e-3)
    np.testing.assert_allclose(np.einsum("tii->ti", np.asarray(out.cov)), scale**2, rtol=1e-3)
    assert np.linalg.eigvalsh(np.asarray(out.cov, np.float64)).min() > 0
