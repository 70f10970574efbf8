"""Evaluation on recorded throws: ``python -m jaxnae.evaluate --data DIR --out DIR [--checkpoints DIR]``.

Every method goes through the same protocol (:mod:`jaxnae.metrics`): at each frame k = 9..T-2 it has seen
frames 0..k and predicts the position at the time of the last frame. Writes

- ``OUT/metrics.json``: ``{"leading_time_s": {Object: {method: {"mean", "std", "n"}}}, "leading_time_stay_s": …}``
- ``OUT/predictions/<method>/<Object>/<file stem>.npz``: ``goal_pred`` (T, 3), row k = ĝ_k, NaN outside 9..T-2
  (NAE-DF adds ``goal_cov`` (T, 3, 3));
- ``OUT/report.md`` (and the same table on stdout) beside the paper's Table I, and
  ``OUT/error_vs_frames_to_goal.png`` (the paper's Fig. 7/8: mean and std band per method, per object).

Which throws: with ``--split auto`` (the default) every throw of an object that none of the loaded
checkpoints was trained on, i.e. the validation split on the development data and every throw on new data.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from jaxnae import data, metrics, predictors

DEFAULT_CHECKPOINTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "checkpoints")
METHODS = ("newton", "newton_ls", "nae", "nae_df")
NEWTON_LS_WINDOW = 5

# the paper's Table I, Leading Time in seconds (mean, std)
PAPER_TABLE_I = {
    "Newton": {"Bottle": (0.15, 0.03), "Bamboo": (0.11, 0.02), "Banana": (0.10, 0.02), "Green": (0.08, 0.01),
               "Gourd": (0.10, 0.02), "Paige": (0.09, 0.01)},
    "SVR": {"Bottle": (0.12, 0.08), "Bamboo": (0.14, 0.15), "Banana": (0.16, 0.09), "Green": (0.04, 0.08),
            "Gourd": (0.09, 0.11), "Paige": (0.14, 0.11)},
    "NAE": {"Bottle": (0.21, 0.08), "Bamboo": (0.23, 0.05), "Banana": (0.25, 0.08), "Green": (0.17, 0.06),
            "Gourd": (0.25, 0.06), "Paige": (0.26, 0.07)},
    "NAE-DF": {"Bottle": (0.25, 0.09), "Bamboo": (0.30, 0.08), "Banana": (0.30, 0.09), "Green": (0.20, 0.04),
               "Gourd": (0.26, 0.07), "Paige": (0.28, 0.10)},
}


def checkpoint_path(root: str, model: str, object_name: str) -> str:
    return os.path.join(root, model, f"{object_name}.npz")


def load_predictor(method: str, object_name: str, checkpoints: str):
    """(Predictor, names of the throws it was trained on) for ``method`` on ``object_name``."""
    if method == "newton":
        return predictors.newton(2), set()
    if method == "newton_ls":
        return predictors.newton(NEWTON_LS_WINDOW), set()
    from jaxnae.train import load_params

    path = checkpoint_path(checkpoints, method, object_name)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint for {method} on {object_name}: {path}")
    params, mconf, meta = load_params(path)
    return predictors.learned(method, params, mconf), set(meta.get("train_names", []))


def evaluate_object(root: str, object_name: str, methods, checkpoints: str, split: str = "auto",
                    skip_bad: bool = False, seed: int = 0) -> dict:
    """Goal predictions and Leading Times of every method on one object's throws."""
    loaded = {m: load_predictor(m, object_name, checkpoints) for m in methods}
    if split == "auto":
        dataset, skipped = data.load_dataset(root, [object_name], split="all", skip_bad=skip_bad)
        trained_on = set().union(*(names for _, names in loaded.values()))
        keep = np.array([i for i, n in enumerate(dataset.names) if n not in trained_on])
        if keep.size == 0:
            raise data.DataError(f"{root}: every {object_name} throw was used to train the checkpoints")
        dataset = data.select(dataset, keep)
    else:
        dataset, skipped = data.load_dataset(root, [object_name], split=split, skip_bad=skip_bad, seed=seed)
    tr = dataset.trajectories
    result = {"names": dataset.names, "trajectories": tr, "skipped": skipped, "methods": {}}
    for method, (predictor, _) in loaded.items():
        extra = {}
        if method == "nae_df":
            goal_pred, goal_cov = predictors.batch_goal_beliefs(predictor, tr)
            extra["goal_cov"] = goal_cov
        else:
            goal_pred = predictors.batch_goal_predictions(predictor, tr)
        lts = np.array([metrics.leading_times(goal_pred[i], tr.t[i], tr.position[i], int(tr.length[i]))
                        for i in range(len(goal_pred))])
        result["methods"][method] = {"goal_pred": goal_pred, "leading_time": lts, **extra}
    return result


def write_predictions(out: str, object_name: str, result: dict) -> None:
    for method, res in result["methods"].items():
        folder = os.path.join(out, "predictions", method, object_name)
        os.makedirs(folder, exist_ok=True)
        for i, name in enumerate(result["names"]):
            n = int(result["trajectories"].length[i])
            arrays = {"goal_pred": res["goal_pred"][i, :n].astype(np.float32)}
            if "goal_cov" in res:
                arrays["goal_cov"] = res["goal_cov"][i, :n].astype(np.float32)
            tmp = os.path.join(folder, f".tmp-{name}.npz")
            np.savez(tmp, **arrays)
            os.replace(tmp, os.path.join(folder, f"{name}.npz"))


def metrics_json(results: dict) -> dict:
    out = {"leading_time_s": {}, "leading_time_stay_s": {}}
    for obj, result in results.items():
        for key, col in (("leading_time_s", 0), ("leading_time_stay_s", 1)):
            out[key][obj] = {m: metrics.summary(r["leading_time"][:, col]) for m, r in result["methods"].items()}
    return out


def report_table(summary: dict, objects) -> str:
    """Markdown: our Leading Times (first hit, stay) beside the paper's Table I."""
    objects = list(objects)
    lines = ["| method | " + " | ".join(objects) + " |", "|---|" + "---|" * len(objects)]
    methods = sorted({m for obj in objects for m in summary["leading_time_s"][obj]}, key=METHODS.index)
    for m in methods:
        for key, label in (("leading_time_s", ""), ("leading_time_stay_s", " (stay)")):
            cells = []
            for obj in objects:
                s = summary[key][obj].get(m)
                cells.append(f"{s['mean']:.3f}±{s['std']:.3f} (n={s['n']})" if s else "–")
            lines.append(f"| jaxnae {m}{label} | " + " | ".join(cells) + " |")
    for name, row in PAPER_TABLE_I.items():
        lines.append(f"| paper {name} | " + " | ".join(f"{row[o][0]:.2f}±{row[o][1]:.2f}" if o in row else "–"
                                                     for o in objects) + " |")
    return "\n".join(lines)


def plot_error_vs_frames(results: dict, path: str, max_frames: int = 100) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = list(results)
    cols = min(3, len(objects))
    rows = (len(objects) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    for ax, obj in zip(axes.flat, objects):
        tr = results[obj]["trajectories"]
        for method, res in results[obj]["methods"].items():
            err = metrics.error_by_frames_to_goal(res["goal_pred"], tr, max_frames)
            count = np.sum(np.isfinite(err), axis=0)
            keep = count >= max(3, len(err) // 4)
            frames = np.arange(err.shape[1])[keep]
            with np.errstate(invalid="ignore"):
                mean, std = np.nanmean(err[:, keep], 0), np.nanstd(err[:, keep], 0)
            ax.plot(frames, mean, label=method)
            ax.fill_between(frames, np.maximum(mean - std, 1e-4), mean + std, alpha=0.2)
        ax.axhline(metrics.TOLERANCE, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_xlabel("frames to goal (120 Hz)")
        ax.set_ylabel("goal error (m)")
        ax.set_title(obj)
        ax.invert_xaxis()
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(objects):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(root: str, out: str, methods, checkpoints: str, objects=None, split: str = "auto",
        skip_bad: bool = False, progress: bool = True) -> dict:
    from tqdm import tqdm

    objects = objects or [o for o in data.OBJECTS if o in data.available_objects(root)]
    if not objects:
        raise data.DataError(f"{root}: no trimmed_<Object>_<N> folders")
    os.makedirs(out, exist_ok=True)
    results = {}
    for obj in tqdm(objects, desc="evaluate", disable=not progress):
        results[obj] = evaluate_object(root, obj, methods, checkpoints, split, skip_bad)
        for path, reason in results[obj]["skipped"]:
            print(f"skipped {reason}", file=sys.stderr)
        write_predictions(out, obj, results[obj])
    summary = metrics_json(results)
    tmp = os.path.join(out, ".tmp-metrics.json")
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=1)
    os.replace(tmp, os.path.join(out, "metrics.json"))
    table = report_table(summary, objects)
    plot_error_vs_frames(results, os.path.join(out, "error_vs_frames_to_goal.png"))
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write("# jaxnae evaluation\n\n")
        f.write(f"Data: `{root}`, throws per object: " +
                ", ".join(f"{o} {len(results[o]['names'])}" for o in objects) + ".\n\n")
        f.write("Leading Time in seconds (mean ± std over throws): how early the predicted goal position is "
                "within 1 cm (first hit), and from when on it stays within 1 cm (stay).\n\n")
        f.write(table + "\n\n![goal error against frames to goal](error_vs_frames_to_goal.png)\n")
    print(table)
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnae.evaluate", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders (y up, 120 Hz)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--checkpoints", default=DEFAULT_CHECKPOINTS, help="folder with <model>/<Object>.npz")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--objects", nargs="+", default=None, help="objects to evaluate (default: all present)")
    p.add_argument("--split", default="auto", choices=("auto", "all", "train", "val"),
                   help="auto: the throws no loaded checkpoint was trained on")
    p.add_argument("--skip-bad", action="store_true", help="skip and list bad files instead of stopping")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        run(args.data, args.out, args.methods, args.checkpoints, args.objects, args.split, args.skip_bad,
            not args.no_progress)
    except (data.DataError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
