"""Every run's validations (epoch, first hit s, stay s, as the training device computed them) -> runs.json.

    python benchmarks/results/session58_frame_w4/summarise_runs.py RUN_DIR [RUN_DIR ...] > runs.json

RUN_DIR: a trainer's --seeds output folder (seed<S>/metrics.jsonl). Summaries: best validation, the mean first hit
over all validations and over epochs >= 130 (the cosine's second half of what every run reached), the mean stay
over those.
"""

import glob
import json
import os
import sys


def summarise(path):
    rows = [json.loads(line) for line in open(path)]
    vals = [[r["epoch"], round(r["val_leading_time_s"], 4), round(r["val_leading_time_stay_s"], 4)]
            for r in rows if "val_leading_time_s" in r]
    late = [v for v in vals if v[0] >= 130]
    return {
        "epochs_run": rows[-1]["epoch"],
        "validations": vals,
        "best": max(vals, key=lambda v: v[1]),
        "mean_first_hit_s": round(sum(v[1] for v in vals) / len(vals), 4),
        "late_first_hit_s": round(sum(v[1] for v in late) / len(late), 4),
        "late_stay_s": round(sum(v[2] for v in late) / len(late), 4),
    }


out = {}
for run in sys.argv[1:]:
    seeds = sorted(glob.glob(os.path.join(run, "seed*", "metrics.jsonl")))
    out[os.path.basename(os.path.normpath(run))] = {
        os.path.basename(os.path.dirname(m))[4:]: summarise(m) for m in seeds}
json.dump(out, sys.stdout, indent=1)
print()
