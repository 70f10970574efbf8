"""The shipped NAE of each object inside an untrained NAE-DF filter: validation first hit and stay against R and Q_a.

Run from the repository root: python benchmarks/results/session47_cpu/untrained_filter_scan.py DATA OBJ [OBJ ...]
Prints one JSON line per setting. The filter is today's FilterConfig (aligned acceleration, NAE start); the NAE
start window is the NAE file's; Q's position and velocity std are the trainer's defaults (1e-4 m, 0.01 m/s);
R starts near r² I plus the floor (0.05 m/s²)², the noise head's weights near zero (nae_df.init, key 0).
"""
import json
import sys

import jax

from jaxnae import data, nae_df, train

SETTINGS = [(r, 1.0) for r in (0.01, 0.1, 0.3, 0.6, 1.0)] + [(0.3, 0.3), (0.3, 3.0), (1.0, 3.0)]  # (r, q_a) m/s²

root, objects = sys.argv[1], sys.argv[2:]
for obj in objects:
    nae_params, mconf, _ = train.load_params(f"checkpoints/nae/{obj}.npz")
    val, _ = data.load_dataset(root, [obj], split="val")
    print(json.dumps({"object": obj, "model": "nae", "start_window": mconf.start_window,
                      **train.validation_leading_time(nae_params, mconf, val.trajectories)}), flush=True)
    dconf = mconf._replace(model="nae_df", filter=nae_df.FilterConfig())
    for r, qa in SETTINGS:
        params = nae_df.init(jax.random.PRNGKey(0), nae_params, q_std=(1e-4, 0.01, qa), r_std=r)
        print(json.dumps({"object": obj, "model": "nae_df untrained", "r_std": r, "q_std_acceleration": qa,
                          **train.validation_leading_time(params, dconf, val.trajectories)}), flush=True)
