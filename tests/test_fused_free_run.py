"""jaxnae.fused_free_run: NAE's free run as one Pallas kernel, run here in Pallas's interpreter (the CPU), against
the ``lax.scan`` of :func:`jaxnae.nae.free_run` (itself tested against a float64 numpy LSTM)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import jaxpr_eqns
from jaxnae import fused_free_run, lstm, nae
from test_online import _small_model


def _random_start(key, batch: int, width: int, layers: int):
    k = jax.random.split(key, 5)
    carry = lstm.LSTMCarry(jax.random.normal(k[0], (batch, layers, width)) * 0.5,
                           jax.random.normal(k[1], (batch, layers, width)))
    hidden = jnp.tanh(jax.random.normal(k[2], (batch, width)))
    state = jnp.concatenate([jax.random.normal(k[3], (batch, 6)), jnp.tile(jnp.array([0.0, -9.8, 0.0]), (batch, 1))], 1)
    dts = 1 / 120 * (1 + 0.5 * jax.random.uniform(k[4], (batch,)))[:, None] * jnp.ones((1, 13))  # uneven per throw
    return carry, hidden, state, dts


@pytest.mark.parametrize("width, layers, batch, block", [(16, 2, 5, 64), (32, 1, 37, 16)])
def test_batch_kernel_equals_the_scan(width, layers, batch, block):
    """Random weights and starts (several program blocks and a partial last one where batch > block): every
    predicted state and top-layer output as the scan's, to float32 rounding."""
    key = jax.random.PRNGKey(np.random.SeedSequence().entropy % 2**31)
    norm = nae.Normalizer(jnp.array([0, 1.2, -1, 0, 0, 3, 0, -9, 0.0]), jnp.array([0.5, 0.3, 1, 1, 2, 2, 3, 3, 3.0]))
    params = nae.init(jax.random.fold_in(key, 1), norm, width=width, num_layers=layers)
    carry, hidden, state, dts = _random_start(key, batch, width, layers)
    ref = jax.vmap(lambda c, h, s, d: nae.free_run(params, c, h, s, d))(carry, hidden, state, dts)
    states, hiddens = fused_free_run.free_run_batch(params, carry, hidden, state, dts, with_hidden=True,
                                                    block_rows=block)
    assert states.shape == (batch, 13, 9) and hiddens.shape == (batch, 13, width)
    np.testing.assert_allclose(states, ref.state, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(hiddens, ref.hidden, rtol=1e-5, atol=1e-6)
    assert np.abs(np.asarray(ref.state[:, -1] - state)).max() > 1e-2  # the states moved: a comparison, not zeros
    alone, none = fused_free_run.free_run_batch(params, carry, hidden, state, dts, block_rows=block)
    assert none is None
    np.testing.assert_array_equal(alone, states)
    # one wrong weight (a gate's bias) is seen
    wrong = params._replace(lstm=lstm.LSTMParams((params.lstm.layers[0]._replace(
        bias=params.lstm.layers[0].bias.at[2 * width].add(1.0)),) + params.lstm.layers[1:]))
    off, _ = fused_free_run.free_run_batch(wrong, carry, hidden, state, dts, block_rows=block)
    assert np.abs(np.asarray(off - ref.state)).max() > 1e-4


def test_vmapped_single_throw_calls_one_kernel_and_refuses_bad_widths():
    """``fused_free_run.single`` vmapped over throws is one pallas_call for the batch, with the scan's result and
    no loop outside the kernel; alone it is the scan's for one throw; a width Triton cannot block is refused by
    name."""
    params, _ = _small_model("nae", dtype=jnp.float32)
    carry, hidden, state, dts = _random_start(jax.random.PRNGKey(3), 6, 16, 2)
    one_throw = fused_free_run.single(True)
    run = jax.vmap(lambda c, h, s: one_throw(params, c, h, s, dts[0]))
    ref = jax.vmap(lambda c, h, s: nae.free_run(params, c, h, s, dts[0]))(carry, hidden, state)
    states, hiddens = jax.jit(run)(carry, hidden, state)
    np.testing.assert_allclose(states, ref.state, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(hiddens, ref.hidden, rtol=1e-5, atol=1e-6)
    jaxpr = jax.make_jaxpr(run)(carry, hidden, state).jaxpr
    calls = [e for e in jaxpr_eqns(jaxpr) if e.primitive.name == "pallas_call"]
    assert len(calls) == 1 and calls[0].outvars[0].aval.shape[1] == 16  # the 6 throws in one 16-row block
    assert not [e for e in jaxpr.eqns if e.primitive.name in ("scan", "while")]  # the steps' loop is in the kernel
    alone, no_hidden = fused_free_run.single(False)(params, jax.tree.map(lambda x: x[2], carry), hidden[2],
                                                    state[2], dts[0])
    assert no_hidden is None
    np.testing.assert_allclose(alone, ref.state[2], rtol=1e-5, atol=1e-5)
    without = jax.vmap(lambda c, h, s: fused_free_run.single(False)(params, c, h, s, dts[0]))(carry, hidden, state)
    assert without[1] is None
    np.testing.assert_array_equal(without[0], states)
    odd = nae.init(jax.random.PRNGKey(0), params.norm, width=24, num_layers=1)
    with pytest.raises(ValueError, match="width 24 must be a power of two"):
        fused_free_run.free_run_batch(odd, jax.tree.map(lambda x: x[:, :1, :24], carry), hidden[:, :24], state, dts)


def test_benchmark_quick_cpu_run_writes_its_contract(tmp_path):
    """``python -m benchmarks.free_run_kernel`` on the shipped Banana NAE (interpreted here): every key of its rows,
    a scan row per batch, and the kernel's look-ahead within float32 rounding of the scan's."""
    import json

    from benchmarks import free_run_kernel

    out = tmp_path / "frk.json"
    free_run_kernel.main(["--json", str(out), "--device", "cpu", "--batches", "3,1", "--steps", "6", "--blocks",
                          "16,32", "--warps", "4", "--calls", "3", "--warmup", "1", "--budget", "0.5"])
    result = json.loads(out.read_text())
    assert result["complete"] is True and (tmp_path / "frk.md").exists()
    assert [(r["impl"], r["batch"]) for r in result["rows"]] == [("scan", 3), ("fused", 3), ("scan", 1), ("fused", 1)]
    for r in result["rows"]:
        assert set(r) == {"impl", "batch", "steps", "block_rows", "num_warps", "num_stages", "hidden", "p50_ms",
                          "p90_ms", "max_position_diff_m", "error"}
        assert r["error"] is None and r["p50_ms"] > 0 and r["steps"] == 6
        assert r["max_position_diff_m"] < 1e-5
    assert result["rows"][1]["block_rows"] == 16  # 3 throws: the smallest block, 32 folded into it
