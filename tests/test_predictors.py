"""jaxnae.predictors' batch runner (and data.extend_frames, the padding it uses): throws a chunk at a time,
frames padded to a multiple of FRAME_BUCKET so that objects and splits share compiled shapes, outputs cut back;
none of this may change a prediction."""
import jax
import numpy as np
import pytest

from jaxnae import data, nae, predictors

from conftest import parabola


def _raws(lengths, seed):
    rng = np.random.default_rng(seed)
    raws = []
    for n in lengths:
        t, p = parabola(n=n, v0=(rng.uniform(-0.5, 0.5), rng.uniform(3.5, 4.5), rng.uniform(4.5, 5.5)), drag=0.3)
        p = p + rng.normal(scale=1e-3, size=p.shape)
        raws.append(data.RawTrajectory(f"throw_{n}.npz", t, p, np.tile([1.0, 0, 0, 0], (n, 1))))
    return raws


def test_frame_padding_is_the_loaders_padding():
    raws = _raws([41, 57, 63], np.random.SeedSequence().entropy)
    short = data.pad(raws)
    for frames in (63, 64, 96):
        got = data.extend_frames(short, frames)
        want = data.pad(raws, length=frames)
        for g, w in zip(got, want, strict=True):
            assert g.dtype == w.dtype and g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="cannot extend 63 frames to 62"):
        data.extend_frames(short, 62)


def test_chunks_and_frame_buckets_change_no_prediction():
    seed = np.random.SeedSequence().entropy
    lengths = [61, 70, 79]  # padded to 79 frames, run at 96 (FRAME_BUCKET 32) in chunks of 2 (the last repeats)
    batch = data.pad(_raws(lengths, seed))
    config = predictors.ModelConfig(model="nae", width=8, layers=1)
    norm = nae.Normalizer(np.zeros(9, np.float32), np.full(9, 3.0, np.float32))
    params = predictors.init_params(config, jax.random.PRNGKey(seed % 2**31), norm)
    learned = predictors.learned("nae", params, config)
    shapes = []

    def seen(*arrays):  # records the shapes the runner calls with
        shapes.append(arrays[0].shape)
        return learned.goal_predictions(*arrays)

    got = predictors.batch_goal_predictions(predictors.Predictor("nae", seen), batch, chunk=2)
    assert shapes == [(2, 96), (2, 96)] and got.shape == (3, 79, 3)
    want = np.asarray(learned.goal_predictions(*batch[:4]))  # the whole batch at once, as loaded
    for i, n in enumerate(lengths):
        assert np.isnan(got[i, :9]).all() and np.isfinite(got[i, 9:n - 1]).all()
        np.testing.assert_allclose(got[i, :n - 1], want[i, :n - 1], rtol=0, atol=1e-5)
    newton = predictors.newton(5)
    np.testing.assert_allclose(predictors.batch_goal_predictions(newton, batch, chunk=2),
                               np.asarray(newton.goal_predictions(*batch[:4])), rtol=0, atol=1e-6)
