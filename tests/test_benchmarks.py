"""benchmarks: the device counts the scaling benchmark runs, and the JSON contracts that other tools read
(``benchmarks.scaling``, ``benchmarks.sim_throughput``) from quick runs. Rates are not judged here (timing is
a benchmark, not a test); only that every row the contract names is there, finite and positive."""
import json
import math
import os
import subprocess
import sys

import pytest

from benchmarks import scaling

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("available, limit, ends_only, expected", [
    (1, None, False, [1]), (4, None, False, [1, 2, 4]), (6, None, False, [1, 2, 4, 6]),
    (8, 5, False, [1, 2, 4, 5]), (6, None, True, [1, 6]), (1, None, True, [1])])
def test_device_counts(available, limit, ends_only, expected):
    assert scaling.device_counts(available, limit, ends_only) == expected


def run_module(args, tmp_path):
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("XLA_FLAGS", None)
    done = subprocess.run([sys.executable, "-m", *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def positive(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_scaling_quick_run_writes_its_contract(tmp_path):
    out = tmp_path / "scaling.json"
    # two forced devices, the run capped at one (each count compiles two programs; tests/test_sharding.py
    # covers several devices)
    run_module(["benchmarks.scaling", "--quick", "--cpu-devices", "2", "--max-devices", "1", "--json", str(out)],
               tmp_path)
    result = json.loads(out.read_text())
    assert [r["devices"] for r in result["rows"]] == [1]
    for row in result["rows"]:
        assert row["platform"] == "cpu" and positive(row["throws_per_s"]) and positive(row["train_samples_per_s"])
    assert result["machine"]["devices"] == 2 and result["date"]
    assert "| devices | platform |" in (tmp_path / "scaling.md").read_text()


def test_sim_throughput_rows_for_the_n_asked(tmp_path):
    out = tmp_path / "sim.json"
    run_module(["benchmarks.sim_throughput", "--quick", "--ns", "3", "--json", str(out)], tmp_path)
    result = json.loads(out.read_text())
    assert [r["n"] for r in result["rows"]] == [3]
    for row in result["rows"]:
        assert positive(row["mjx_cpu_throws_per_s"]) and positive(row["mujoco_c_throws_per_s"])
        assert row["mjx_cpu_nan"] == 0 and row["mujoco_c_nan"] == 0
    assert not list(tmp_path.glob(".tmp-*"))  # the atomic writes left no temporary file
