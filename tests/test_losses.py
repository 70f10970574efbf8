"""L1, L2 and L3 of ``jaxnae.losses`` against the paper's equations (1)-(3) written out in float64 numpy on the
model's own outputs, on a random throw; a wrong frame selection must fail."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import jaxpr_eqns

from jaxnae import losses, nae, predictors

T, LENGTH = 24, 19


def _throw(rng):
    mask = (np.arange(T) < LENGTH).astype(np.float32)
    inputs = rng.normal(size=(T, 9)) * [0.5, 0.5, 0.5, 2, 2, 2, 3, 3, 3] + [0, 1.5, 0, 1, 2, 0, 0, -9.8, 0]
    inputs[:4, 6:] *= 30.0  # a release: accelerations far outside the flight's
    targets = inputs + 0.1 * rng.normal(size=(T, 9))
    dts = np.full(T, 1 / 120.0)
    return losses.Throw(jnp.asarray(inputs, jnp.float32), jnp.asarray(targets, jnp.float32),
                        jnp.asarray(inputs[:, :3], jnp.float32), jnp.asarray(dts, jnp.float32), jnp.asarray(mask),
                        jnp.asarray(LENGTH))


@pytest.mark.parametrize("recon_first_frame", [0, 6])
def test_teacher_forcing_and_reconstruction_are_the_papers_equations(recon_first_frame):
    rng = np.random.default_rng(recon_first_frame + 11)
    norm = nae.Normalizer(jnp.asarray(rng.normal(size=9), jnp.float32),
                          jnp.asarray(rng.uniform(0.5, 3, 9), jnp.float32))
    params = nae.init(jax.random.PRNGKey(int(rng.integers(1 << 30))), norm, width=16, num_layers=1)
    throw = _throw(rng)
    config = losses.LossConfig(scale=(0.02, 0.2, 2.0), recon_first_frame=recon_first_frame)
    model = predictors.ModelConfig(model="nae", width=16, layers=1, start_window=0)
    terms, forced, _ = losses.nae_terms(params, config, throw, jax.random.PRNGKey(0), model)

    # eq. (1): frame i's one-step prediction against frame i + 1's target, for real frames i + 1, i >= 2
    state = np.asarray(forced.state, np.float64)
    targets = np.asarray(throw.targets, np.float64)
    scale = np.repeat([0.02, 0.2, 2.0], 3)
    rows = np.arange(losses.FIRST_FIT, LENGTH - 1)
    l1 = np.mean(np.sum(((state[rows] - targets[rows + 1]) / scale) ** 2, -1))
    np.testing.assert_allclose(terms["L1"], l1, rtol=1e-5)

    # eq. (3): D(E(x)) = x in the normaliser's units, real frames from recon_first_frame on
    recon = np.asarray(nae.reconstruct(params, throw.inputs), np.float64)
    per_frame = np.sum(((recon - np.asarray(throw.inputs, np.float64)) / np.asarray(norm.std, np.float64)) ** 2, -1)
    l3 = per_frame[recon_first_frame:LENGTH].mean()
    np.testing.assert_allclose(terms["L3"], l3, rtol=1e-5)
    if recon_first_frame:  # the release counted would be another number
        assert not np.isclose(float(terms["L3"]), per_frame[:LENGTH].mean(), rtol=1e-2)
    else:  # and padded frames too
        assert not np.isclose(float(terms["L3"]), per_frame.mean(), rtol=1e-2)


def _free_running_reference(params, forced, throw, ks, lead, horizon_s):
    """Eq. (2) in float64 numpy; ``lead(k, frames)`` gives the time ahead of each predicted frame, s."""
    targets = np.asarray(throw.targets, np.float64)
    per_start = []
    for k in ks:
        run = np.asarray(nae.rollout_from(params, forced, int(k), throw.dts).state, np.float64)
        frames = np.arange(k + 1, LENGTH)
        grow = np.ones((len(frames), 9))
        if horizon_s:
            tau = lead(k, frames)
            grow[:, :3] = (1 + (tau / horizon_s) ** 2)[:, None]
            grow[:, 3:6] = (1 + tau / horizon_s)[:, None]
        err = (run[: len(frames)] - targets[frames]) / (np.repeat([0.02, 0.2, 2.0], 3) * grow)
        per_start.append(np.mean(np.sum(err**2, -1)))
    return np.mean(per_start)


@pytest.mark.parametrize("horizon_s", [0.0, 0.3])
def test_free_running_is_the_papers_equation_with_the_lead_widened_scale(horizon_s):
    """L2 (eq. 2): after observing frames 0..k, row j predicts frame k + 1 + j; the squared error in units of
    the scale, position's widened by 1 + (tau / horizon)^2 and velocity's by 1 + tau / horizon with tau the time
    ahead from the stamps, over real frames, averaged per start and then over the starts. Uneven time steps,
    so that a lead counted in frames at the mean step fails."""
    rng = np.random.default_rng(int(horizon_s * 10) + 3)
    norm = nae.Normalizer(jnp.zeros(9), jnp.asarray(rng.uniform(0.5, 3, 9), jnp.float32))
    params = nae.init(jax.random.PRNGKey(int(rng.integers(1 << 30))), norm, width=16, num_layers=1)
    dts = np.asarray(rng.uniform(0.5, 3.0, T) / 120.0, np.float32)
    throw = _throw(rng)._replace(dts=jnp.asarray(dts))
    t = np.concatenate([[0.0], np.cumsum(dts.astype(np.float64))])  # frame i at t[i]
    config = losses.LossConfig(scale=(0.02, 0.2, 2.0), horizon_s=horizon_s, splits=3)
    model = predictors.ModelConfig(model="nae", width=16, layers=1, start_window=0)
    terms, forced, ks = losses.nae_terms(params, config, throw, jax.random.PRNGKey(4), model)
    ks = np.asarray(ks)
    assert len(set(ks.tolist())) > 1  # the average over starts is exercised

    expected = _free_running_reference(params, forced, throw, ks, lambda k, f: t[f] - t[k], horizon_s)
    np.testing.assert_allclose(terms["L2"], expected, rtol=1e-4)
    if horizon_s:
        in_frames = _free_running_reference(params, forced, throw, ks, lambda k, f: (f - k) * dts.mean(), horizon_s)
        assert not np.isclose(float(terms["L2"]), in_frames, rtol=1e-3)


def test_unrolled_scans_give_the_same_losses_float64():
    """``LossConfig.unroll`` (a training speed setting) reaches every scan over the throw (NAE teacher forced
    and free running, the filter over observed and predicted frames) and changes no loss: unroll 3 over the
    24- and 23-step scans (the latter with a remainder) against 1, NAE-DF with L1-L4. (Gradients are not
    compared: they are the transposes of the same scans.)"""
    with jax.enable_x64(True):
        rng = np.random.default_rng(5)
        norm = nae.Normalizer(jnp.asarray(rng.normal(size=9)), jnp.asarray(rng.uniform(0.5, 3, 9)))
        model = predictors.ModelConfig(model="nae_df", width=8, layers=2, start_window=4)
        params = jax.tree.map(jnp.asarray, predictors.init_params(model, jax.random.PRNGKey(3), norm))
        throw = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if x.dtype == jnp.float32 else x, _throw(rng))
        out = {}
        for unroll in (1, 3):
            config = losses.LossConfig(w_filter=1.0, horizon_s=0.3, unroll=unroll)

            def loss(p, config=config):
                terms = losses.nae_df_terms(p, config, model.filter, throw, jax.random.PRNGKey(1), model)
                return losses.total(config, terms), terms

            jaxpr = jax.make_jaxpr(loss)(params).jaxpr
            unrolls = [e.params["unroll"] for e in jaxpr_eqns(jaxpr) if e.primitive.name == "scan"]
            assert len(unrolls) >= 4 and set(unrolls) == {unroll}
            out[unroll] = jax.jit(loss)(params)[1]
        assert set(out[1]) == {"L1", "L2", "L3", "L4"}
        for k in out[1]:
            np.testing.assert_allclose(out[3][k], out[1][k], rtol=1e-12)
