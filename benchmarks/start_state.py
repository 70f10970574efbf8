"""How well is the state known that a prediction starts from? Causal estimators against the centred fit.

    python -m benchmarks.start_state --data DIR --json OUT.json [--objects Banana ...] [--windows 4,6,8,12]

On each object's validation split (``--split``), for the frames k with a full window on both sides, the start
state (p, v) of every causal estimator is compared with the centred 15-frame fit (the training target, which
also sees 7 frames after k):

- ``quadratic``: the causal quadratic fit of the last 15 frames (every model's input state);
- ``known_acc_W``: :func:`jaxnae.states.known_acceleration_fit` over the last W frames, with the shipped NAE's
  one-step accelerations (what ``ModelConfig.start_window`` = W uses);
- ``nae_df_filter``: the shipped NAE-DF's filtered mean.

Rows: rms (3-d) position and velocity error, and the goal error 0.1 / 0.2 / 0.3 s before the goal when the
*recorded* future acceleration (the centred fit's) is integrated from that start: what the start alone costs
a perfect acceleration model. JSON + markdown table (machine and date).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np

from jaxnae import atomic, data, nae, nae_df, predictors, states
from jaxnae.evaluate import checkpoint_path
from jaxnae.train import load_params

LEADS = (0.1, 0.2, 0.3)  # s


def _integrate(p, v, acc, dts):
    """Position after the steps ``dts`` [S] with the accelerations ``acc`` [S, 3] of the frames reached."""
    for a, d in zip(acc, dts):
        p, v = p + v * d + 0.5 * a * d * d, v + a * d
    return p


def estimator_starts(trajectories, nae_params, nae_config, df_params, df_config, windows) -> dict:
    """{name: [B, T, 6]} start (p, v) of every estimator, and the centred states [B, T, 9]."""
    t = jnp.asarray(trajectories.t, jnp.float32)
    position = jnp.asarray(trajectories.position, jnp.float32)
    mask = jnp.asarray(trajectories.mask, jnp.float32)
    inputs, centred = states.batch_states(trajectories)
    dts = jax.vmap(predictors.time_steps)(t, jnp.asarray(trajectories.length))
    forced = jax.vmap(lambda i, p, d: predictors.forced_rollout(nae_params, nae_config,
                                                                 i, p, d))(inputs, position, dts)
    given = jax.vmap(nae.estimated_accelerations)(inputs, forced.state[..., 6:9])
    out = {"quadratic": inputs[..., :6]}
    for w in windows:
        fit = jax.vmap(lambda tt, p, m, a, x: states.known_acceleration_states(tt, p, m, a, w, x))
        out[f"known_acc_{w}"] = fit(t, position, mask, given, inputs)[..., :6]
    df_forced = jax.vmap(lambda i, p, d: predictors.forced_rollout(df_params.nae, df_config, i, p, d))(
        inputs, position, dts)
    filtered = jax.vmap(lambda i, p, d, f: nae_df.filter_observed(df_params, df_config.filter, i, p, d, f))(
        inputs, position, dts, df_forced)
    out["nae_df_filter"] = filtered.mean[..., :6]
    return {k: np.asarray(v, np.float64) for k, v in out.items()}, np.asarray(centred, np.float64)


def object_rows(root: str, object_name: str, checkpoints: str, windows, split: str = "val") -> list:
    dataset, _ = data.load_dataset(root, [object_name], split=split, seed=0)
    tr = dataset.trajectories
    nae_params, nae_config, _ = load_params(checkpoint_path(checkpoints, "nae", object_name))
    df_params, df_config, _ = load_params(checkpoint_path(checkpoints, "nae_df", object_name))
    starts, centred = estimator_starts(tr, nae_params, nae_config, df_params, df_config, windows)
    half = states.CENTRED_HALF_WINDOW
    lengths = np.asarray(tr.length)
    valid = np.zeros(centred.shape[:2], bool)
    for b, n in enumerate(lengths):
        valid[b, states.CAUSAL_WINDOW:n - 1 - half] = True
    t = np.asarray(tr.t, np.float64)
    position = np.asarray(tr.position, np.float64)
    rows = []
    for name, start in starts.items():
        err = start - centred[..., :6]
        row = {"object": object_name, "estimator": name, "frames": int(valid.sum()),
               "position_rms_mm": 1e3 * float(np.sqrt(np.mean(np.sum(err[valid][:, :3] ** 2, -1)))),
               "velocity_rms_m_s": float(np.sqrt(np.mean(np.sum(err[valid][:, 3:6] ** 2, -1))))}
        for lead in LEADS:
            errors = []
            for b, n in enumerate(lengths):
                k = int(np.argmin(np.abs(t[b, n - 1] - t[b, :n] - lead)))
                if not valid[b, k]:
                    continue
                goal = _integrate(start[b, k, :3], start[b, k, 3:6], centred[b, k + 1:n, 6:9], np.diff(t[b, k:n]))
                errors.append(np.linalg.norm(goal - position[b, n - 1]))
            row[f"goal_error_cm_{lead}"] = 100 * float(np.mean(errors)) if errors else None
        rows.append(row)
    return rows


def markdown(result: dict) -> str:
    lines = [f"# Start-state error against the centred fit ({result['date']}, {result['machine']['host']}, "
             f"{result['machine']['cpus']} cpus)", "",
             f"Split: {result['split']}; goal error when the recorded future acceleration is integrated from the start.", "",
             "| object | estimator | p rms (mm) | v rms (m/s) | goal error 0.1 / 0.2 / 0.3 s (cm) |",
             "|---|---|---|---|---|"]
    for r in result["rows"]:
        goal = " / ".join("–" if r[f"goal_error_cm_{lead}"] is None else f"{r[f'goal_error_cm_{lead}']:.2f}"
                          for lead in LEADS)
        lines.append(f"| {r['object']} | {r['estimator']} | {r['position_rms_mm']:.2f} | {r['velocity_rms_m_s']:.3f} "
                     f"| {goal} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.start_state", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders")
    ap.add_argument("--json", required=True, help="output JSON (a .md table is written beside it)")
    ap.add_argument("--checkpoints", default=os.path.join(os.path.dirname(__file__), "..", "checkpoints"))
    ap.add_argument("--objects", nargs="+", default=list(data.OBJECTS))
    ap.add_argument("--windows", default="4,6,8,12", help="known-acceleration fit windows (frames)")
    ap.add_argument("--split", default="val", choices=["train", "val", "all"], help="throws of the dev data (seed 0)")
    args = ap.parse_args(argv)
    windows = [int(w) for w in args.windows.split(",")]
    rows = []
    for name in args.objects:
        rows.extend(object_rows(args.data, name, args.checkpoints, windows, args.split))
    result = {"machine": {"host": platform.node() or platform.machine(), "cpus": os.cpu_count(),
                          "jax": jax.__version__}, "split": args.split, "checkpoints": args.checkpoints,
              "date": datetime.date.today().isoformat(), "rows": rows}
    print(atomic.write_json_and_table(args.json, result, markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
