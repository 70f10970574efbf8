"""NAE's free run as one kernel against the scan: ``python -m benchmarks.free_run_kernel --json OUT.json``.

Times :func:`jaxnae.fused_free_run.free_run_batch` for each block size and warp count asked, and the vmapped
``lax.scan`` of :func:`jaxnae.nae.free_run`, on the shipped Banana NAE's weights, from the state the online
predictor carries after 60 frames of a throw, at each batch; reports p50 / p90 (ms) and the largest position
difference from the scan over the look-ahead (m). A configuration that does not compile is a row with its
``error``. Rows (``OUT.json["rows"]``): ``{"impl": "scan"|"fused", "batch", "steps", "block_rows",
"num_warps", "num_stages", "hidden", "p50_ms", "p90_ms", "max_position_diff_m", "error"}``. For a GPU: off one,
the kernel runs in Pallas's interpreter.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys

import jax
import numpy as np

from benchmarks import latency
from jaxnae import fused_free_run, nae, online


def start_of_look_ahead(batch: int, device: str):
    """(params, carry, hidden, state) [batch, ...] as the online NAE carries them after 60 frames of a throw."""
    params, state, _, _, frames = latency.online_setup("nae", batch, device)
    step = jax.jit(jax.vmap(online.step, in_axes=(None, 0, 0))) if batch > 1 else jax.jit(online.step)
    for frame in frames[:60]:
        state, _ = step(params, state, frame)
    forced = state.forced if batch > 1 else jax.tree.map(lambda x: x[None], state.forced)
    return params, forced.carry, forced.hidden, forced.state


def rows_for(batch: int, steps: int, device: str, blocks, warps, hidden_options, warmup: int, calls: int,
             budget_s: float, done=lambda rows: None, stages=(1,)) -> list:
    """The scan's row and each configuration's at ``batch``; ``done(rows)`` after each row (to save them)."""
    params, carry, hidden, state = start_of_look_ahead(batch, device)
    dts = np.full((batch, steps), latency.DT, np.float32)
    scan = jax.jit(jax.vmap(lambda c, h, s, d: nae.free_run(params, c, h, s, d).state))
    ref = np.asarray(scan(carry, hidden, state, dts))
    times = latency.time_calls(lambda i: jax.block_until_ready(scan(carry, hidden, state, dts)), warmup, calls,
                               budget_s)
    rows = [{"impl": "scan", "batch": batch, "steps": steps, "block_rows": None, "num_warps": None,
             "num_stages": None, "hidden": True,
             **{k: v for k, v in latency.percentiles(times).items() if k != "p99_ms"},
             "max_position_diff_m": 0.0, "error": None}]
    done(rows)
    seen = set()
    for block in blocks:
        rows_used = fused_free_run.block_rows_for(batch, block)
        if rows_used in seen:
            continue
        seen.add(rows_used)
        for nw, ns, with_hidden in itertools.product(warps, stages, hidden_options):
            row = {"impl": "fused", "batch": batch, "steps": steps, "block_rows": rows_used, "num_warps": nw,
                   "num_stages": ns, "hidden": with_hidden, "p50_ms": None, "p90_ms": None,
                   "max_position_diff_m": None, "error": None}
            try:
                fused = jax.jit(lambda c, h, s, d, b=block, w=nw, n=ns, wh=with_hidden: fused_free_run.free_run_batch(
                    params, c, h, s, d, wh, block_rows=b, num_warps=w, num_stages=n)[0])
                got = np.asarray(fused(carry, hidden, state, dts))
                times = latency.time_calls(lambda i: jax.block_until_ready(fused(carry, hidden, state, dts)),
                                           warmup, calls, budget_s)
                row.update({k: v for k, v in latency.percentiles(times).items() if k != "p99_ms"})
                row["max_position_diff_m"] = float(np.abs(got[..., :3] - ref[..., :3]).max())
            except Exception as exc:  # a configuration Triton cannot build is a result, not a crash
                row["error"] = f"{type(exc).__name__}: {str(exc)[:500]}"
            rows.append(row)
            done(rows)
            print(json.dumps(row), flush=True)
    return rows


def markdown(result: dict) -> str:
    lines = [f"# NAE's free run: one kernel against the scan ({result['meta']['date']}, {result['meta']['machine']})",
             "", f"`{result['meta']['command']}`", "",
             "| impl | batch | steps | block rows | warps | stages | hidden out | p50 (ms) | p90 (ms) "
             "| max position diff (m) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if r["error"]:
            lines.append(f"| {r['impl']} | {r['batch']} | {r['steps']} | {r['block_rows']} | {r['num_warps']} | "
                         f"{r['num_stages']} | {r['hidden']} | error: {r['error'][:120]} | | |")
            continue
        lines.append(f"| {r['impl']} | {r['batch']} | {r['steps']} | {r['block_rows'] or '–'} | "
                     f"{r['num_warps'] or '–'} | {r['num_stages'] or '–'} | {r['hidden']} | {r['p50_ms']:.3f} | "
                     f"{r['p90_ms']:.3f} | "
                     f"{r['max_position_diff_m']:.2e} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.free_run_kernel", description=__doc__.split("\n")[0])
    latency.add_timing_arguments(ap, budget_s=3.0)
    ap.add_argument("--batches", default="4096,1", help="comma list of throws per call")
    ap.add_argument("--steps", type=int, default=latency.HORIZON - 1, help="free-run steps (the look-ahead's 119)")
    ap.add_argument("--blocks", default="32,64,128", help="comma list of throws per program")
    ap.add_argument("--warps", default="4,8", help="comma list of warps per program")
    ap.add_argument("--stages", default="1", help="comma list of Triton pipeline stages")
    ap.add_argument("--hidden", default="0", help="comma list of 0/1: also write the top-layer outputs")
    args = ap.parse_args(argv)
    device, meta = latency.run_meta("benchmarks.free_run_kernel", argv, args.device)
    meta["matmul_precision"] = str(jax.config.jax_default_matmul_precision)
    ints = lambda text: [int(v) for v in text.split(",")]
    rows = []
    with jax.default_device(jax.devices(device)[0]):
        for batch in ints(args.batches):
            save = lambda new, before=list(rows): latency.write_rows(args.json, before + new, meta, markdown)
            rows += rows_for(batch, args.steps, device, ints(args.blocks), ints(args.warps),
                             [bool(v) for v in ints(args.hidden)], args.warmup, args.calls, args.budget, save,
                             ints(args.stages))
    print(markdown(latency.write_rows(args.json, rows, meta, markdown, complete=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
