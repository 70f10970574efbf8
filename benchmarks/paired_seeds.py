"""Is NAE-DF better than NAE over several seeds? Training runs paired by object and seed, side by side.

    python -m benchmarks.paired_seeds --runs DIR/*.jsonl [--evals DIR/eval_*.json] [--json OUT.json]

Each run is a trainer's ``metrics.jsonl`` with its ``config.json`` beside it (``<run>.jsonl`` and
``<run>.config.json``, or ``metrics.jsonl`` and ``config.json`` in a run folder). Runs are paired by (object,
seed); a pair is an NAE and an NAE-DF run whose configs differ in the model (and the weight of L4, which only
NAE-DF has), so both start from the same NAE weights and see the same minibatches. Runs whose configs set a
``VARIANT_FIELDS`` field away from the trainer's default form a group of their own, named after it (e.g.
``Paige start_window=4``), so the same object and seed can be run with and without it. From the trainer's
validations (every ``eval_every`` epochs, on whatever device trained it) a run is summarised by its mean first
hit over all validations and over the last ``--last-epochs`` epochs, the mean stay over those, and its best
validation.
``--evals`` adds ``python -m jaxnae.evaluate`` metrics files named ``eval_<file>_<Object>_s<seed>.json`` (e.g.
``eval_last_Gourd_s1.json``, both methods in one file; ``..._s<seed>_w<W>.json`` for a ``start_window`` W
group): first hit, stay (s) and goal error 0.1 / 0.2 / 0.3 s out (cm) of that file of each run, as columns
``eval_<file>_...``.

The paired summary per object, and pooled over the objects, counts the seeds on which NAE-DF's figure is the
higher (goal errors: the lower), with the two-sided sign test's p-value (ties dropped): with a handful of seeds,
nothing short of every seed agreeing reaches p < 0.1. Leading Time in s, goal errors in cm.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

from jaxnae import atomic
from jaxnae.metrics import sign_test_p
from jaxnae.train import Config

MODELS = ("nae", "nae_df")
LEADS = ("0.1", "0.2", "0.3")  # s before the goal
RUN_FIGURES = ("mean_first_hit_s", "late_first_hit_s", "late_stay_s", "best_first_hit_s")  # higher is better
VARIANT_FIELDS = ("start_window",)  # config fields that set a run's group apart when not the trainer's default
EVAL_NAME = re.compile(r"eval_(?P<file>[A-Za-z0-9]+)_(?P<object>[A-Za-z]+)_s(?P<seed>\d+)(?:_w(?P<w>\d+))?\.json$")


def group_name(obj: str, variant: dict) -> str:
    """The object, followed by each ``VARIANT_FIELDS`` field (``name=value``) that is not the trainer's default."""
    defaults = Config._field_defaults
    return " ".join([obj] + [f"{k}={variant[k]}" for k in VARIANT_FIELDS
                             if variant.get(k, defaults[k]) != defaults[k]])


def _config_path(jsonl_path: str) -> str:
    if os.path.basename(jsonl_path) == "metrics.jsonl":
        return os.path.join(os.path.dirname(jsonl_path), "config.json")
    return jsonl_path[: -len(".jsonl")] + ".config.json"


def summarise_run(jsonl_path: str, last_epochs: int) -> dict:
    """Model, object, seed and the trainer's validation figures of one run; a missing config or a run without
    validations raises ``ValueError`` naming the file."""
    config_path = _config_path(jsonl_path)
    if not os.path.exists(config_path):
        raise ValueError(f"{jsonl_path}: no config beside it ({config_path})")
    with open(config_path) as f:
        config = json.load(f)
    with open(jsonl_path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    vals = [r for r in rows if "val_leading_time_s" in r]
    if not vals:
        raise ValueError(f"{jsonl_path}: no validation rows (val_leading_time_s)")
    end = rows[-1]["epoch"]
    late = [r for r in vals if r["epoch"] > end - last_epochs]
    best = max(vals, key=lambda r: r["val_leading_time_s"])
    return {"run": jsonl_path, "model": config["model"], "object": config["object"],
            "group": group_name(config["object"], config), "seed": int(config["seed"]),
            "w_filter": config.get("w_filter"), "epochs": end,
            "mean_first_hit_s": sum(r["val_leading_time_s"] for r in vals) / len(vals),
            "late_first_hit_s": sum(r["val_leading_time_s"] for r in late) / len(late),
            "late_stay_s": sum(r["val_leading_time_stay_s"] for r in late) / len(late),
            "best_first_hit_s": best["val_leading_time_s"], "best_epoch": best["epoch"]}


def read_evaluation(path: str) -> dict:
    """{(file, group, seed, model): {first_hit_s, stay_s, goal_error_cm: [3]}} from one evaluate metrics file."""
    match = EVAL_NAME.search(os.path.basename(path))
    if match is None:
        raise ValueError(f"{path}: not named eval_<file>_<Object>_s<seed>[_w<W>].json")
    with open(path) as f:
        m = json.load(f)
    obj, out = match["object"], {}
    group = group_name(obj, {} if match["w"] is None else {"start_window": int(match["w"])})
    for model in MODELS:
        if model not in m["leading_time_s"].get(obj, {}):
            continue
        out[(match["file"], group, int(match["seed"]), model)] = {
            "first_hit_s": m["leading_time_s"][obj][model]["mean"],
            "stay_s": m["leading_time_stay_s"][obj][model]["mean"],
            "goal_error_cm": [100.0 * m["goal_error_m"][lead][obj][model]["mean"] for lead in LEADS]}
    return out


def paired_table(runs: list, evaluations: dict) -> dict:
    """Per group (an object, or an object with a variant field set): the seeds with both models, each figure
    side by side, and the sign counts."""
    by_key = {}
    for r in runs:
        key = (r["group"], r["seed"], r["model"])
        if key in by_key:
            raise ValueError(f"{r['run']} and {by_key[key]['run']}: two {r['model']} runs of {r['group']} seed "
                             f"{r['seed']}")
        by_key[key] = r
    figures = {name: +1 for name in RUN_FIGURES}
    files = sorted({k[0] for k in evaluations})
    for file in files:  # named eval_<file>_... so that an evaluation of best.npz is not the trainer's best_...
        figures.update({f"eval_{file}_first_hit_s": +1, f"eval_{file}_stay_s": +1})
        figures.update({f"eval_{file}_goal_error_{lead}_cm": -1 for lead in LEADS})
    out = {}
    for obj in sorted({r["group"] for r in runs}):
        seeds = sorted(s for (o, s, m) in by_key if o == obj and m == "nae"
                       and (o, s, "nae_df") in by_key)
        rows = []
        for s in seeds:
            row = {"seed": s}
            for model in MODELS:
                run = by_key[(obj, s, model)]
                vals = {k: run[k] for k in RUN_FIGURES}
                for file in files:
                    ev = evaluations.get((file, obj, s, model))
                    if ev is None:
                        continue
                    vals[f"eval_{file}_first_hit_s"], vals[f"eval_{file}_stay_s"] = ev["first_hit_s"], ev["stay_s"]
                    for lead, e in zip(LEADS, ev["goal_error_cm"]):
                        vals[f"eval_{file}_goal_error_{lead}_cm"] = e
                row[model] = vals
            rows.append(row)
        signs = {}
        for name, better in figures.items():
            pairs = [(r["nae"][name], r["nae_df"][name]) for r in rows if name in r["nae"] and name in r["nae_df"]]
            wins = sum(1 for a, b in pairs if better * (b - a) > 0)
            losses = sum(1 for a, b in pairs if better * (b - a) < 0)
            signs[name] = {"nae_df_better": wins, "nae_better": losses, "tied": len(pairs) - wins - losses,
                           "sign_test_p": sign_test_p(wins, losses)}
        out[obj] = {"seeds": rows, "signs": signs}
    return out


def pooled_signs(table: dict) -> dict:
    """The sign counts of every group added up (each seed of each group one pair), with their sign test."""
    pooled = {}
    for t in table.values():
        for name, s in t["signs"].items():
            p = pooled.setdefault(name, {"nae_df_better": 0, "nae_better": 0, "tied": 0})
            for k in p:
                p[k] += s[k]
    for p in pooled.values():
        p["sign_test_p"] = sign_test_p(p["nae_df_better"], p["nae_better"])
    return pooled


def _sign_cells(signs: dict) -> list:
    return [f"{s['nae_df_better']}–{s['nae_better']} (p {s['sign_test_p']:.2f})" for s in signs.values()]


def markdown(table: dict) -> str:
    lines = []
    for obj, t in table.items():
        names = list(t["signs"])
        lines += [f"### {obj}", "", "| seed | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for row in t["seeds"]:
            cells = []
            for n in names:
                a, b = row["nae"].get(n), row["nae_df"].get(n)
                cells.append("" if a is None or b is None else f"{a:.3f} / {b:.3f}")
            lines.append(f"| {row['seed']} | " + " | ".join(cells) + " |")
        lines += ["| NAE-DF better–worse | " + " | ".join(_sign_cells(t["signs"])) + " |", ""]
    pooled = pooled_signs(table)
    lines += ["### All objects, seeds pooled", "", "| " + " | ".join(pooled) + " |", "|---" * len(pooled) + "|",
              "| " + " | ".join(_sign_cells(pooled)) + " |", ""]
    return "\n".join(lines) + "\n(cells: NAE / NAE-DF; counts: seeds where NAE-DF is better–worse)\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", nargs="+", required=True, help="trainer metrics files (.jsonl), configs beside them")
    p.add_argument("--evals", nargs="*", default=[], help="evaluate metrics files eval_<file>_<Object>_s<seed>.json")
    p.add_argument("--last-epochs", type=int, default=100, help="the late window of the trainer's validations")
    p.add_argument("--json", default="", help="write the table here as JSON (atomically)")
    args = p.parse_args(argv)
    try:
        runs = [summarise_run(path, args.last_epochs) for path in args.runs]
        evaluations = {}
        for path in args.evals:
            evaluations.update(read_evaluation(path))
        table = paired_table(runs, evaluations)
    except (ValueError, OSError, KeyError, json.JSONDecodeError) as e:
        print(f"paired_seeds: {e}", file=sys.stderr)
        return 2
    print(markdown(table))
    if args.json:
        atomic.write_json(args.json, {"last_epochs": args.last_epochs, "runs": runs, "objects": table,
                                      "pooled": pooled_signs(table)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
