"""benchmarks.loop_kernels: kernels counted in a compiled program, nested by trip count."""

import json

import jax
import jax.numpy as jnp
import pytest

from benchmarks import latency, loop_kernels

# a GPU-like module: the entry copies, then loops 5 times over a fusion, an async fusion and a cuBLAS GEMM
HLO = """HloModule m

%fused_a (p: f32[4]) -> f32[4] {
  %p = f32[4]{0} parameter(0)
  ROOT %t = f32[4]{0} tanh(%p)
}

%body (arg: (s32[], f32[4])) -> (s32[], f32[4]) {
  %arg = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%arg), index=0
  %x = f32[4]{0} get-tuple-element(%arg), index=1
  %g = f32[4]{0} custom-call(%x, %x), custom_call_target="__cublas$gemm", backend_config={"alpha_real":1}
  %f1 = f32[4]{0} fusion(%g), kind=kLoop, calls=%fused_a
  %s = ((s32[]), s32[]) fusion-start(%i), kind=kInput, calls=%fused_a
  %f2 = s32[] fusion-done(%s)
  %b = f32[4]{0} bitcast(%f1)
  ROOT %r = (s32[], f32[4]{0}) tuple(%f2, %b)
}

%cond (arg: (s32[], f32[4])) -> pred[] {
  %arg = (s32[], f32[4]{0}) parameter(0)
  ROOT %c = pred[] constant(true)
}

ENTRY %main (x: f32[4]) -> f32[4] {
  %x = f32[4]{0} parameter(0)
  %c0 = s32[] constant(0)
  %y = f32[4]{0} copy(%x)
  %tup = (s32[], f32[4]{0}) tuple(%c0, %y)
  %w = (s32[], f32[4]{0}) while(%tup), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"5"}}
  ROOT %out = f32[4]{0} get-tuple-element(%w), index=1
}
"""


def test_hand_written_module_counts_each_kernel_once_per_trip():
    comps = loop_kernels.computations(HLO)
    total, loops = loop_kernels.count(comps, "ENTRY")
    assert loops == [loop_kernels.Loop(5, 3, {"custom-call:__cublas$gemm": 1, "fusion-start": 1,
                                              "fusion:kLoop": 1})]
    # the entry's copy once, the body's three kernels five times; bitcasts, tuples, constants and the done of an
    # async pair launch nothing
    assert dict(total) == {"copy": 1, "custom-call:__cublas$gemm": 5, "fusion:kLoop": 5, "fusion-start": 5}


def _nested(inner: int):
    def f(x, w):
        def outer(c, _):
            def step(h, _):
                return jnp.tanh(h @ w) * 0.5 + jnp.sin(h), None
            h, _ = jax.lax.scan(step, c, None, length=inner)
            return jnp.cos(h @ w.T), None
        return jax.lax.scan(outer, x, None, length=3)[0]
    x, w = jnp.ones((4, 8)), jnp.full((8, 8), 0.1)
    return loop_kernels.analyse(jax.jit(f).lower(x, w).compile())


def test_compiled_nested_scans_have_their_trip_counts_and_nest_their_kernels():
    total7, loops7 = _nested(7)
    total14, loops14 = _nested(14)
    assert [lp.trip_count for lp in loops7] == [3] and [lp.trip_count for lp in loops14] == [3]
    # the outer iteration holds the inner loop: doubling the inner trips adds 7 more inner iterations per outer
    # iteration, three outer iterations in all
    inner = loops7[0].kernels_per_iteration
    assert loops14[0].kernels_per_iteration - inner > 0
    per_inner = (loops14[0].kernels_per_iteration - inner) / 7
    assert per_inner == int(per_inner) and per_inner >= 1
    assert total14 - total7 == 3 * 7 * per_inner


def test_quick_cpu_run_writes_its_contract_and_the_look_ahead_loop_covers_the_horizon(tmp_path):
    out = tmp_path / "lk.json"
    loop_kernels.main(["--json", str(out), "--device", "cpu", "--models", "nae", "--batches", "2",
                       "--unroll", "1,8", "--calls", "5", "--warmup", "1", "--budget", "0.5"])
    result = json.loads(out.read_text())
    assert result["complete"] is True and (tmp_path / "lk.md").exists()
    assert [(r["part"], r["unroll"]) for r in result["rows"]] == [("rollout", 1), ("step", 1), ("rollout", 8),
                                                                  ("step", 8)]
    for r in result["rows"]:
        assert set(r) == {"model", "device", "batch", "part", "unroll", "parallel_filter", "loops", "kernels",
                          "p50_ms", "us_per_kernel"}
        assert r["parallel_filter"] is False  # NAE has no filter
        assert r["p50_ms"] > 0 and r["kernels"] > 0
        # the look-ahead's steps (120, or 119 after the carried first), unroll at a time; the remainder of a
        # division by the unroll runs outside the loop
        (look_ahead,) = [lp for lp in r["loops"] if lp["trip_count"] and lp["trip_count"] * r["unroll"]
                         >= latency.HORIZON - r["unroll"]]
        assert look_ahead["trip_count"] * r["unroll"] <= latency.HORIZON
        assert r["kernels"] >= look_ahead["trip_count"] * look_ahead["kernels_per_iteration"]
    rolled, unrolled = result["rows"][0], result["rows"][2]
    # unrolling by 8 puts about 8 steps' kernels in one iteration
    assert unrolled["loops"][0]["kernels_per_iteration"] > 4 * rolled["loops"][0]["kernels_per_iteration"]


@pytest.mark.parametrize("bad", ["", "HloModule m\n"])
def test_a_module_without_an_entry_is_refused(bad):
    with pytest.raises(KeyError):
        loop_kernels.count(loop_kernels.computations(bad), "ENTRY")
