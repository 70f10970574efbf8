from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.svm import SVR

from drag_flights import G, drag_flight, random_throw, write_drag_dataset
from jaxnae import data, flight, metrics, predictors, states, svr

DRAG = 0.08


def _exact_samples(rng, n_throws, drag=DRAG):
    v = np.concatenate([drag_flight(*random_throw(rng), drag, np.arange(0, 1.0, 0.02))[1] for _ in range(n_throws)])
    return v, G - drag * np.linalg.norm(v, axis=1, keepdims=True) * v


def _numpy_heading(v):
    """(features [N, 2], unit along [N, 3], unit side [N, 3]) written out by hand."""
    s = np.hypot(v[:, 0], v[:, 2])
    along = np.stack([v[:, 0] / s, np.zeros_like(s), v[:, 2] / s], axis=1)
    side = np.stack([v[:, 2] / s, np.zeros_like(s), -v[:, 0] / s], axis=1)
    return np.stack([s, v[:, 1]], axis=1), along, side


def test_jax_model_matches_sklearn_predict():
    """The exported support vectors evaluated in JAX = scikit-learn's own SVR on the same samples."""
    rng = np.random.default_rng(20)
    v, a = _exact_samples(rng, 8)
    params, report = svr.fit_samples(v, a, max_samples=len(v))
    features, along, side = _numpy_heading(v)
    scale = features.std(axis=0)
    np.testing.assert_allclose(params.feature_scale, scale, rtol=1e-4)
    aero = a - G
    targets = np.stack([np.sum(aero * along, 1), aero[:, 1], np.sum(aero * side, 1)], axis=1)
    v_new, _ = _exact_samples(rng, 2)
    f_new, along_new, side_new = _numpy_heading(v_new)
    pred = [SVR(kernel="rbf", gamma=svr.GAMMA, C=svr.C, epsilon=report["epsilon"][o], tol=1e-6)
            .fit(features / scale, targets[:, o]).predict(f_new / scale) for o in range(3)]
    want = pred[0][:, None] * along_new + pred[1][:, None] * np.array([0, 1.0, 0]) + pred[2][:, None] * side_new
    got = np.asarray(jax.vmap(partial(svr.aero_acceleration, params))(jnp.asarray(v_new, jnp.float32)))
    np.testing.assert_allclose(got, want, atol=5e-3)
    assert np.abs(want - G).max() > 0.5  # the drag is large against the tolerance: a wrong model fails


def test_fit_recovers_quadratic_drag_and_predicts_the_goal(tmp_path):
    """On noise-free drag flights the SVR learns a - g = -c|v|v and predicts as well as the true model."""
    write_drag_dataset(str(tmp_path), "Banana", 15, DRAG, seed=21, frames=(70, 90))
    dataset, _ = data.load_dataset(str(tmp_path), ["Banana"])
    tr = dataset.trajectories
    train = data.Trajectories(*(np.asarray(x)[:12] for x in tr))
    fresh = data.Trajectories(*(np.asarray(x)[12:] for x in tr))
    params, report = svr.fit(train)
    # the learned aerodynamic acceleration at the velocities of unseen throws
    v, _ = flight.centred_samples(fresh)
    truth = -DRAG * np.linalg.norm(v, axis=1, keepdims=True) * v
    got = np.asarray(jax.vmap(partial(svr.aero_acceleration, params))(jnp.asarray(v, jnp.float32)))
    assert np.sqrt(np.mean((got - truth) ** 2)) < 0.05, np.sqrt(np.mean((got - truth) ** 2))  # of ~2 m/s²
    goal = predictors.batch_goal_predictions(svr.predictor(params), fresh, chunk=3)

    def with_accel(accel, t, position, mask, length):
        causal = states.causal_states(t, position, mask)
        return flight.goal_predictions(accel, jnp.concatenate([position, causal[:, 3:6]], -1), t, length)

    true_model = partial(with_accel, lambda u: jnp.asarray(G, u.dtype) - DRAG * jnp.linalg.norm(u) * u)
    gravity = partial(with_accel, lambda u: jnp.asarray(G, u.dtype))
    oracle = np.asarray(jax.jit(jax.vmap(true_model))(*fresh[:4]))
    newton = np.asarray(jax.jit(jax.vmap(gravity))(*fresh[:4]))
    for i in range(len(fresh.length)):
        n = int(fresh.length[i])
        ks = metrics.split_range(n)
        near = ks[fresh.t[i, n - 1] - fresh.t[i, ks] <= 0.4]  # the last 0.4 s, where Leading Times live
        assert np.abs(goal[i, ks] - oracle[i, ks]).max() < 5e-3
        assert np.abs(goal[i, near] - oracle[i, near]).max() < 2e-3
        lt = [metrics.leading_times(g[i], fresh.t[i], fresh.position[i], n)[0] for g in (goal, oracle, newton)]
        assert lt[0] >= lt[1] - 2 / 120 and lt[0] > 0.3
        # can fail: without drag the same pipeline is centimetres off 0.4 s out
        assert np.linalg.norm(newton[i, near[0]] - fresh.position[i, n - 1]) > 0.02 and lt[2] < lt[0] - 0.1


def test_saved_fit_is_used_without_scikit_learn(tmp_path):
    """import jaxnae.evaluate and a saved SVR need no scikit-learn (it is only imported to fit)."""
    import subprocess
    import sys

    from jaxnae import fitted

    v, a = _exact_samples(np.random.default_rng(22), 3)
    params, report = svr.fit_samples(v, a, max_samples=100)
    path = tmp_path / "Banana.npz"
    fitted.save(str(path), params, {"kind": "svr", "n_support": report["n_support"], "train_names": []})
    probe = np.array([0.3, 1.2, -5.0], np.float32)
    code = ("import sys; sys.modules['sklearn'] = None\n"
            "import numpy as np, jaxnae.evaluate\nfrom jaxnae import fitted, svr\n"
            f"p, _ = fitted.load('svr', {str(path)!r})\n"
            f"print(*np.asarray(svr.aero_acceleration(p, np.array({probe.tolist()}, np.float32))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    want = np.asarray(svr.aero_acceleration(params, jnp.asarray(probe)))
    np.testing.assert_allclose([float(x) for x in out.stdout.split()], want, rtol=1e-5)
    assert np.abs(want).max() > 0.5
    with pytest.raises(ValueError, match="holds a 'svr' fit, not 'ekf'"):
        fitted.load("ekf", str(path))
