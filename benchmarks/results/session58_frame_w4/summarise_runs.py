"""Every run's validations (epoch, first hit s, stay s, as the training device computed them) -> runs.json.

    python benchmarks/results/session58_frame_w4/summarise_runs.py RUN_DIR [RUN_DIR ...] > runs.json

RUN_DIR: a trainer's --seeds output folder (seed<S>/metrics.jsonl). Besides the validations: the best one, and
the mean first hit and stay over epochs 130–230, the window that every run here and session 55's 8-frame runs
reached (the README's same-seed table; ``benchmarks.paired_seeds`` windows from each run's own last epoch, which
differs between these runs).
"""

import glob
import json
import os
import sys

WINDOW = (130, 230)  # epochs, both ends included


def summarise(path):
    rows = [json.loads(line) for line in open(path)]
    vals = [[r["epoch"], round(r["val_leading_time_s"], 4), round(r["val_leading_time_stay_s"], 4)]
            for r in rows if "val_leading_time_s" in r]
    window = [v for v in vals if WINDOW[0] <= v[0] <= WINDOW[1]]
    return {
        "epochs_run": rows[-1]["epoch"],
        "validations": vals,
        "best": max(vals, key=lambda v: v[1]),
        "window_epochs": list(WINDOW),
        "window_first_hit_s": round(sum(v[1] for v in window) / len(window), 4),
        "window_stay_s": round(sum(v[2] for v in window) / len(window), 4),
    }


out = {}
for run in sys.argv[1:]:
    seeds = sorted(glob.glob(os.path.join(run, "seed*", "metrics.jsonl")))
    out[os.path.basename(os.path.normpath(run))] = {
        os.path.basename(os.path.dirname(m))[4:]: summarise(m) for m in seeds}
json.dump(out, sys.stdout, indent=1)
print()
