"""Throws per second: MJX (every JAX backend present: CPU, GPU) beside MuJoCo C (``mujoco.rollout``).

One throw = one free-flying object for ``--seconds`` (default 1 s) at ``sims.throws.PHYSICS_DT`` (RK4),
with the ellipsoid fluid model: ``sims.aero`` through ``xfrc_applied`` per RK4 stage in MJX, MuJoCo C's
built-in ``fluidshape="ellipsoid"`` in ``mujoco.rollout`` (same MJCF, same integrator and step; C in
float64 on ``nthread = os.cpu_count()`` threads, MJX in float32). Release states are the simulator's own
(``sims.throws.sample_release``); per-throw randomisation is off so both sides run the same model. Timings
exclude compilation (one untimed warm-up call per N), take the best of ``--reps``.

    python -m benchmarks.sim_throughput --json OUT.json [--md OUT.md] [--max-n 16384 | --ns 4096,16384] [--quick]

OUT.json and OUT.md are rewritten after every N, so a run stopped by a time box keeps the rows it finished.

The NaN column counts worlds whose state went non-finite or exploded (``sims.throws.world_ok``).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from jaxnae import atomic
from sims import objects, throws


def release_states(name: str, n: int, seed: int = 0):
    """(qpos (n, 7), qvel (n, 6)) float32 numpy, MuJoCo frame."""
    keys = throws.world_keys(seed, 0, n)
    rel = jax.jit(jax.vmap(throws.sample_release, in_axes=(0, None)))(
        keys, throws.Profile(*(jnp.asarray(x, jnp.float32) for x in throws.PROFILES[name])))
    return np.asarray(rel.qpos), np.asarray(rel.qvel)


def time_mjx(sim: throws.Sim, qpos, qvel, frames: int, device, reps: int) -> tuple:
    """(seconds per batch, NaN count) for MJX on ``device``."""
    n = len(qpos)
    with jax.default_device(device):
        params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + np.shape(x)), sim.aero)
        model = jax.device_put(sim.model, device)
        q0, v0 = jax.device_put(qpos, device), jax.device_put(qvel, device)
        out = throws.rollout_many(model, params, q0, v0, frames)
        jax.block_until_ready(out)
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            out = throws.rollout_many(model, params, q0, v0, frames)
            jax.block_until_ready(out)
            best = min(best, time.perf_counter() - t0)
        bad = int(np.sum(~np.asarray(throws.world_ok(*out))))
    return best, bad


def time_c(name: str, qpos, qvel, nstep: int, nthread: int, reps: int, chunk: int = 2048) -> tuple:
    """(seconds, NaN count) for MuJoCo C ``rollout`` of the same throws (float64)."""
    m = objects.model(name, density=1.2, viscosity=throws.AIR_VISCOSITY, timestep=throws.PHYSICS_DT,
                      integrator="RK4")
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = datas[0]
    states = np.zeros((len(qpos), mujoco.mj_stateSize(m, spec)))
    for i in range(len(qpos)):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_getState(m, d, states[i], spec)
    best, bad = np.inf, 0
    for _ in range(reps):
        t0 = time.perf_counter()
        bad = 0
        for s in range(0, len(states), chunk):
            out, _ = mj_rollout.rollout(m, datas, states[s:s + chunk], nstep=nstep, persistent_pool=True)
            bad += int(np.sum(~np.all(np.isfinite(out[:, -1]), axis=-1)))
        best = min(best, time.perf_counter() - t0)
    return best, bad


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--md", default=None, help="markdown table (default: JSON path with .md)")
    ap.add_argument("--object", default="banana", choices=objects.NAMES)
    ap.add_argument("--max-n", type=int, default=16384)
    ap.add_argument("--ns", default=None, help="comma list of N to run instead of 1, 4, ..., --max-n")
    ap.add_argument("--cpu-mjx-max-n", type=int, default=4096, help="largest N for MJX on CPU")
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated flight per throw, s")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="N <= 64, 0.25 s flights, 1 rep (< 1 min on CPU)")
    args = ap.parse_args(argv)
    if args.quick:
        args.max_n, args.seconds, args.reps = min(args.max_n, 64), 0.25, 1
    frames = int(round(args.seconds * throws.FRAME_HZ)) + 1
    nstep = (frames - 1) * throws.SUBSTEPS
    nthread = os.cpu_count() or 1
    if args.ns:
        ns = [int(x) for x in args.ns.split(",")]
    else:
        ns = [n for n in (1, 4, 16, 64, 256, 1024, 4096, 16384) if n <= args.max_n]
        if args.max_n not in ns:
            ns.append(args.max_n)
    devices = {"cpu": jax.devices("cpu")[0]}
    try:
        devices["gpu"] = jax.devices("gpu")[0]
    except RuntimeError:
        pass
    sim = throws.build(args.object)
    rows = []
    for n in ns:
        qpos, qvel = release_states(args.object, n)
        row = {"n": n}
        for label, dev in devices.items():
            if label == "cpu" and n > args.cpu_mjx_max_n:
                continue
            sec, bad = time_mjx(sim, qpos, qvel, frames, dev, args.reps)
            row[f"mjx_{label}_throws_per_s"] = n / sec
            row[f"mjx_{label}_nan"] = bad
        sec, bad = time_c(args.object, qpos, qvel, nstep, nthread, args.reps)
        row["mujoco_c_throws_per_s"] = n / sec
        row["mujoco_c_nan"] = bad
        rows.append(row)
        print(json.dumps({k: (round(v, 1) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
        write(args, rows, devices, nthread)  # after every row: a run stopped by a time box keeps its rows


def write(args, rows: list, devices: dict, nthread: int) -> None:
    """OUT.json and the markdown table of the rows so far (each replaced atomically)."""
    result = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(), "machine": platform.machine(), "processor": platform.processor(),
        "cpu_count": nthread, "jax_default_backend": jax.default_backend(),
        "devices": {k: f"{d.platform}: {d.device_kind}" for k, d in devices.items()},
        "jax": jax.__version__, "mujoco": mujoco.__version__, "object": args.object,
        "seconds_per_throw": args.seconds, "physics_dt": throws.PHYSICS_DT, "integrator": "RK4",
        "mujoco_c_nthread": nthread, "rows": rows,
    }
    atomic.write_json(args.json, result)
    cols = sorted({k for r in rows for k in r if k != "n"}, key=lambda k: (not k.startswith("mjx"), k))
    lines = [f"Sim throughput, {args.object}, {args.seconds:g} s flights, {result['date']}, host {result['host']}, "
             f"{nthread} CPU threads, devices {result['devices']}", "",
             "| N | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in rows:
        cells = [("" if k not in r else f"{r[k]:.1f}" if isinstance(r[k], float) else str(r[k])) for k in cols]
        lines.append(f"| {r['n']} | " + " | ".join(cells) + " |")
    md = args.md or os.path.splitext(args.json)[0] + ".md"
    atomic.write_text(md, "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
