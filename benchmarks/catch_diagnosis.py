"""Why does a catch fail late? How early each predictor's target was right, world by world.

    python -m benchmarks.catch_diagnosis --object banana --predictor oracle newton nae nae_df --n 32 --seed 0 \
        --joint-accel 10 --control-latency 6 --json OUT.json

Runs the catch loop of ``sims.catch`` (the same worlds as ``python -m sims.catch`` with the same seed and loop
flags, which it takes too: ``sims.catch.add_loop_args``) and, beside each world's outcome, measures the arm's
target (the predicted interception point, MuJoCo world, z up) against where the object really comes down
through the catch height (``World.crossing_point``):

- ``settle_lead_s``: how long before the crossing the target came within ``tol`` (half the basket radius, the
  tolerance ``sims.catch.classify`` calls a miss) and stayed there up to the crossing (0: never settled);
- ``first_lead_s``: how long before the crossing it first came within ``tol`` (0: never);
- ``err_<L>_m``: the target's distance from the crossing point L s before the crossing (NaN: no target yet);
- ``wander_m``: the target's path length from its first frame to the crossing;
- ``gap_at_settle_m``: the basket's distance from the crossing point when the target settled (what the arm
  still had to travel once it was sent to the right place; NaN: never settled);
- ``basket_<L>_m``: the basket's distance from the crossing point L s before the crossing;
- ``distance_m``: the crossing point's horizontal distance from the aim centre (where the basket waits).

The JSON holds these per world and their medians per outcome group (success, late, other), so a late failure
can be told apart: a target that settled too late for the arm, or a far throw that even an early target does
not reach. Machine and date are kept with the numbers.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time

import jax
import numpy as np

from jaxnae import atomic
from sims import catch, objects

LEADS = (0.5, 0.3, 0.2, 0.1)


def target_settling(target, have, centre, crossing, crossing_point, tol: float, aim_centre, leads=LEADS,
                    frame_hz: float = catch.FRAME_HZ) -> dict:
    """Per world, how early the target was right and where the basket was then (numpy).

    target: (N, F, 3) m, the target the arm was sent to at frame k (decided at t = k / frame_hz s);
    have: (N, F) bool, a target existed; centre: (N, F, 3) m, the basket's catch point after frame k;
    crossing: (N,) s (inf: never comes down); crossing_point: (N, 3) m; tol: m; aim_centre: (3,) m.
    Returns arrays (N,) keyed as in the module docstring.
    """
    target, crossing_point = np.asarray(target, np.float64), np.asarray(crossing_point, np.float64)
    have, crossing = np.asarray(have, bool), np.asarray(crossing, np.float64)
    n, frames = have.shape
    err = np.linalg.norm(target - crossing_point[:, None], axis=-1)  # (N, F)
    gap = np.linalg.norm(np.asarray(centre, np.float64) - crossing_point[:, None], axis=-1)  # (N, F)
    within = have & (err <= tol)
    t = np.arange(frames) / frame_hz
    out = {"settle_lead_s": np.zeros(n), "first_lead_s": np.zeros(n), "wander_m": np.zeros(n),
           "distance_m": np.linalg.norm((crossing_point - np.asarray(aim_centre, np.float64))[:, :2], axis=-1)}
    out["gap_at_settle_m"] = np.full(n, np.nan)
    for lead in leads:
        out[f"err_{lead}_m"] = np.full(n, np.nan)
        out[f"basket_{lead}_m"] = np.full(n, np.nan)
    for i in range(n):
        if not np.isfinite(crossing[i]):
            out["settle_lead_s"][i] = out["first_lead_s"][i] = np.nan
            out["wander_m"][i] = np.nan
            continue
        last = int(np.clip(np.floor(crossing[i] * frame_hz), 0, frames - 1))  # last frame decided before it
        w = within[i, :last + 1]
        if w.any():
            out["first_lead_s"][i] = crossing[i] - t[np.argmax(w)]
        if w[-1]:
            outside = np.flatnonzero(~w)
            start = outside[-1] + 1 if len(outside) else 0
            out["settle_lead_s"][i] = crossing[i] - t[start]
            out["gap_at_settle_m"][i] = gap[i, start]
        seen = np.flatnonzero(have[i, :last + 1])
        if len(seen) > 1:
            out["wander_m"][i] = float(np.sum(np.linalg.norm(np.diff(target[i, seen], axis=0), axis=-1)))
        for lead in leads:
            k = int(np.floor((crossing[i] - lead) * frame_hz))
            if 0 <= k < frames:
                out[f"basket_{lead}_m"][i] = gap[i, k]
                if have[i, k]:
                    out[f"err_{lead}_m"][i] = err[i, k]
    return out


def group_medians(rows: dict, outcomes: np.ndarray) -> dict:
    """Median of every per-world array by outcome group: ``{"success" | "late" | "other": {key: median, "n"}}``."""
    late = catch.CAUSES.index("late")
    groups = {"success": outcomes == catch.SUCCESS, "late": outcomes == late,
              "other": (outcomes != catch.SUCCESS) & (outcomes != late)}
    return {g: {"n": int(m.sum()), **{k: (float(np.nanmedian(v[m])) if m.any() and np.isfinite(v[m]).any()
                                          else None) for k, v in rows.items()}}
            for g, m in groups.items()}


def diagnose(object_name: str, predictor_name: str, n: int, seed: int, chunk: int, config: catch.CatchConfig,
             checkpoint: str | None = None) -> dict:
    """Run n catches (``sims.catch.catch_rate``, the same worlds for the same seed) and measure their targets."""
    parts = []

    def measure(rec, worlds, outcomes, scene):
        parts.append(target_settling(rec.target, rec.have, rec.centre, worlds.crossing, worlds.crossing_point,
                                     0.5 * scene.arm.basket_radius, config.aim_centre))

    summary, outcomes, _, _ = catch.catch_rate(object_name, predictor_name, n, seed, chunk, config=config,
                                               progress=False, checkpoint=checkpoint, on_records=measure)
    rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return {**summary, "by_outcome": group_medians(rows, outcomes),
            "worlds": {"outcome": [catch.CAUSES[o] if o >= 0 else "success" for o in outcomes],
                       **{k: [None if not np.isfinite(x) else round(float(x), 5) for x in v]
                          for k, v in rows.items()}}}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.catch_diagnosis", description=__doc__.split("\n")[0])
    ap.add_argument("--object", default="banana", choices=objects.NAMES)
    ap.add_argument("--predictor", nargs="+", default=["oracle", "newton", "nae", "nae_df"], choices=catch.PREDICTORS)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--checkpoint", help="for nae/nae_df/svr/ekf (default checkpoints/<predictor>/Banana.npz)")
    ap.add_argument("--json", required=True)
    catch.add_loop_args(ap)
    args = ap.parse_args(argv)
    if args.n < 1 or args.chunk < 1:
        ap.error(f"--n {args.n} --chunk {args.chunk}: must be >= 1")
    config, pose = catch.loop_config(ap, args)
    result = {"object": args.object, "n": args.n, "seed": args.seed, **pose,
              "date": datetime.date.today().isoformat(),
              "machine": {"host": platform.node(), "cpus": os.cpu_count(), "device": str(jax.devices()[0]),
                          "jax": jax.__version__}, "predictors": {}}
    for name in args.predictor:
        t0 = time.time()
        result["predictors"][name] = diagnose(args.object, name, args.n, args.seed, args.chunk, config,
                                              args.checkpoint)
        atomic.write_json(args.json, result)
        row = result["predictors"][name]
        print(name, f"{row['success_rate']:.3f}",
              {g: {k: v for k, v in m.items() if k in ("n", "settle_lead_s", "gap_at_settle_m", "err_0.3_m",
                                                          "basket_0.2_m", "distance_m")}
               for g, m in row["by_outcome"].items()}, f"({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
