"""L1 and L3 of ``jaxnae.losses`` against the paper's equations (1) and (3) written out in float64 numpy on the
model's own outputs, on a random throw; a wrong frame selection must fail."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
