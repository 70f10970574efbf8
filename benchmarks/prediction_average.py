"""Does the first-hit Leading Time rank accuracy? Each method's goal predictions beside their mean.

    python -m benchmarks.prediction_average --data DIR --eval EVAL --json OUT.json [--methods nae nae_df] [--objects ...]

Reads the goal predictions ``EVAL/predictions/<method>/<Object>/<throw>.npz`` that ``python -m jaxnae.evaluate
--out EVAL`` wrote, for the throws every method has, and scores each method and the mean of their predictions
(ĝ_k averaged over the methods, frame by frame: a causal predictor, as causal as its parts) with the
evaluation's metrics: first-hit and stay Leading Time (s), goal error 0.1 / 0.2 / 0.3 s before the goal (cm),
and the share of throws whose first hit comes at least 0.1 s before they stay within 1 cm (a chance crossing
of the 1 cm ball). A predictor whose ĝ_k wanders more crosses the ball early more often, so a first hit can
rise while the goal errors do not fall. JSON + markdown table (machine and date).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys

import numpy as np

from jaxnae import atomic, data, metrics

LEADS = (0.1, 0.2, 0.3)  # s
EARLY_S = 0.1  # s: a first hit this much before the stay time counts as a chance crossing
MEAN = "mean"


def predictions_folder(eval_dir: str, method: str, object_name: str) -> str:
    return os.path.join(eval_dir, "predictions", method, object_name)


def throws_predicted(eval_dir: str, method: str, object_name: str) -> set:
    """Names of the throws ``method`` has goal predictions for (none if its folder is missing)."""
    folder = predictions_folder(eval_dir, method, object_name)
    if not os.path.isdir(folder):
        return set()
    return {os.path.splitext(f)[0] for f in os.listdir(folder)
            if f.endswith(".npz") and not f.startswith(atomic.TMP_PREFIX)}


def load_goal_predictions(eval_dir: str, method: str, object_name: str, names) -> list:
    """[T_i, 3] goal predictions (m, y up) of ``method`` for each throw in ``names``; a missing or malformed
    file raises ``ValueError`` naming it."""
    out = []
    for name in names:
        path = os.path.join(predictions_folder(eval_dir, method, object_name), f"{name}.npz")
        if not os.path.exists(path):
            raise ValueError(f"{path}: no goal predictions of {method} for {object_name} throw {name}")
        with np.load(path) as f:
            if "goal_pred" not in f.files or f["goal_pred"].ndim != 2 or f["goal_pred"].shape[1] != 3:
                raise ValueError(f"{path}: field 'goal_pred' missing or not of shape (T, 3)")
            out.append(np.asarray(f["goal_pred"], np.float64))
    return out


def throw_rows(goal_preds, trajectories) -> np.ndarray:
    """Per throw of goal predictions [T_i, 3] on their throws: [n, 3 + len(LEADS)] of first hit (s), stay (s),
    early crossing (0/1) and the goal errors at ``LEADS`` (cm; NaN where a throw is shorter than the lead)."""
    rows = []
    for i, g in enumerate(goal_preds):
        n = int(trajectories.length[i])
        if len(g) != n:
            raise ValueError(f"throw {i}: {len(g)} goal predictions for {n} frames")
        t, p = np.asarray(trajectories.t[i, :n], np.float64), np.asarray(trajectories.position[i, :n], np.float64)
        first, stay = metrics.leading_times(g, t, p, n)
        rows.append([first, stay, first - stay >= EARLY_S]
                    + [100 * metrics.goal_error_at_lead(g, t, p, n, lead) for lead in LEADS])
    return np.array(rows, np.float64)


def score(goal_preds, trajectories) -> dict:
    """Mean first hit / stay (s), goal errors at ``LEADS`` (cm) and the early-crossing share of goal
    predictions [T_i, 3] on their throws."""
    rows = throw_rows(goal_preds, trajectories)
    out = {"first_hit_s": float(rows[:, 0].mean()), "stay_s": float(rows[:, 1].mean()),
           "early_crossing_share": float(rows[:, 2].mean()), "n": len(rows)}
    out.update({f"goal_error_cm_{lead}": float(np.nanmean(rows[:, 3 + j])) for j, lead in enumerate(LEADS)})
    return out


def throws_of_every_source(root: str, object_name: str, sources):
    """The dataset's ``object_name`` throws that every (eval folder, method) of ``sources`` has predictions for:
    (names, trajectories); none raises ``ValueError``."""
    dataset, _ = data.load_dataset(root, [object_name], split="all")
    present = [throws_predicted(eval_dir, m, object_name) for eval_dir, m in sources]
    keep = [i for i, name in enumerate(dataset.names) if all(name in s for s in present)]
    if not keep:
        raise ValueError(f"no {object_name} throw has predictions of every one of {list(sources)}")
    dataset = data.select(dataset, np.array(keep))
    return dataset.names, dataset.trajectories


def object_rows(root: str, eval_dir: str, object_name: str, methods) -> list:
    names, trajectories = throws_of_every_source(root, object_name, [(eval_dir, m) for m in methods])
    preds = {m: load_goal_predictions(eval_dir, m, object_name, names) for m in methods}
    preds[MEAN] = [np.mean(parts, 0) for parts in zip(*preds.values())]
    return [{"object": object_name, "method": m, **score(g, trajectories)} for m, g in preds.items()]


def markdown(result: dict) -> str:
    lines = [f"# Goal predictions and their mean ({result['date']}, {result['machine']['host']}, "
             f"{result['machine']['cpus']} cpus)", "",
             f"Predictions: `{result['eval']}`; `{MEAN}` = the frame-by-frame mean of "
             f"{', '.join(result['methods'])}.", "",
             "| object | method | first hit (s) | stay (s) | early crossings | goal error 0.1 / 0.2 / 0.3 s (cm) | n |",
             "|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        goal = " / ".join(f"{r[f'goal_error_cm_{lead}']:.2f}" for lead in LEADS)
        lines.append(f"| {r['object']} | {r['method']} | {r['first_hit_s']:.3f} | {r['stay_s']:.3f} "
                     f"| {100 * r['early_crossing_share']:.0f}% | {goal} | {r['n']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.prediction_average", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders")
    ap.add_argument("--eval", required=True, help="an output folder of python -m jaxnae.evaluate")
    ap.add_argument("--json", required=True, help="output JSON (a .md table is written beside it)")
    ap.add_argument("--methods", nargs="+", default=["nae", "nae_df"])
    ap.add_argument("--objects", nargs="+", default=list(data.OBJECTS))
    args = ap.parse_args(argv)
    if len(args.methods) < 2:
        ap.error("--methods: give at least two")
    try:
        rows = [r for name in args.objects for r in object_rows(args.data, args.eval, name, args.methods)]
    except (ValueError, data.DataError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    result = {"machine": {"host": platform.node() or platform.machine(), "cpus": os.cpu_count()},
              "eval": args.eval, "methods": args.methods, "date": datetime.date.today().isoformat(), "rows": rows}
    print(atomic.write_json_and_table(args.json, result, markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
