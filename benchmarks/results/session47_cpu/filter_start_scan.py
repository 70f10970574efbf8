"""Validation first hit / stay of NAE-DF files with predictions started from NAE's (p, v) (nae_start, the shipped
setting) and from the filter's own belief. Run from the repository root; the two runs/held_Paige_r03 files are this
session's (seed 0, epochs 5 and 40; not kept: make them with the command in README.md)."""
import sys
from jaxnae import train, data
root="../shared/data/nae_paper_dataset/origin"
for path, obj in [("runs/held_Paige_r03/seed0/last.npz","Paige"),("runs/held_Paige_r03/seed0/best.npz","Paige"),("checkpoints/nae_df/Bamboo.npz","Bamboo"),("checkpoints/nae_df/Green.npz","Green")]:
    params, mconf, _ = train.load_params(path)
    val,_=data.load_dataset(root,[obj],split="val")
    for ns in (True, False):
        c = mconf._replace(filter=mconf.filter._replace(nae_start=ns))
        print(path, obj, "nae_start", ns, train.validation_leading_time(params, c, val.trajectories), flush=True)
