"""Validation first hit / stay of NAE-DF files with predictions started from NAE's (p, v) (``nae_start``, the
shipped setting) and from the filter's own belief.

Run from the repository root: python benchmarks/results/session47_cpu/filter_start_scan.py DATA
The two runs/held_Paige_r03 files are this session's (seed 0, epochs 40 and 5) and are not kept: make them with the
command in README.md.
"""
import sys

from jaxnae import data, train

FILES = [("runs/held_Paige_r03/seed0/last.npz", "Paige"), ("runs/held_Paige_r03/seed0/best.npz", "Paige"),
         ("checkpoints/nae_df/Bamboo.npz", "Bamboo"), ("checkpoints/nae_df/Green.npz", "Green")]

root = sys.argv[1]
for path, obj in FILES:
    params, mconf, _ = train.load_params(path)
    val, _ = data.load_dataset(root, [obj], split="val")
    for nae_start in (True, False):
        config = mconf._replace(filter=mconf.filter._replace(nae_start=nae_start))
        print(path, obj, "nae_start", nae_start, train.validation_leading_time(params, config, val.trajectories),
              flush=True)
