"""jaxnae.atomic: a file is replaced whole; a write that fails leaves the old file as it was."""
import json

import numpy as np
import pytest

from jaxnae import atomic


def test_json_round_trip_replaces_the_old_file_and_leaves_no_temporary(tmp_path):
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    path = tmp_path / "out.json"
    path.write_text("old contents")
    value = {"rows": rng.normal(size=5).tolist(), "n": int(rng.integers(1, 100))}
    atomic.write_json(str(path), value)
    assert json.loads(path.read_text()) == value
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.json"
    atomic.write_json(str(path), {"a": 1})
    with pytest.raises(TypeError):
        atomic.write_json(str(path), {"a": object()})  # not JSON: fails before anything is written
    assert json.loads(path.read_text()) == {"a": 1}


def test_default_converts_what_json_cannot_write(tmp_path):
    path = tmp_path / "out.json"
    with pytest.raises(TypeError):
        atomic.write_json(str(path), {"x": np.float32(0.25)})
    atomic.write_json(str(path), {"x": np.float32(0.25)}, default=float)
    assert json.loads(path.read_text()) == {"x": 0.25}


def test_npz_round_trip_and_a_write_that_fails_midway_leaves_no_trace(tmp_path):
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    path = tmp_path / "throw.npz"
    arrays = {"position": rng.normal(size=(7, 3)).astype(np.float32), "time_step": np.arange(7) / 120.0}
    atomic.write_npz(str(path), arrays, compressed=True)
    with np.load(path) as f:
        assert set(f.files) == set(arrays) and all(np.array_equal(f[k], v) for k, v in arrays.items())
    assert path.stat().st_mode & 0o777 == 0o644

    def half_then_fail(f):
        f.write(b"PK\x03\x04 half an archive")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic.write_with(str(path), half_then_fail, durable=True)
    with np.load(path) as f:  # the old file, whole
        assert np.array_equal(f["position"], arrays["position"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["throw.npz"]
