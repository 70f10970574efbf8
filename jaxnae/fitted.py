"""Fitted baselines (``svr``, ``ekf``): fitted on an object's training split, saved as small npz, loaded back.

They are fitted the way the learned checkpoints were trained: on ``data.load_dataset(root, [Object],
split="train", seed=0)`` (90% of the object's development files). A saved file is a
:mod:`jaxnae.checkpoint` npz (parameters + JSON metadata: method, object, the training throws' names, the fit
report, the fit's wall time), at ``<checkpoints>/<method>/<Object>.npz``:

    python -m jaxnae.fitted --data ../shared/data/nae_paper_dataset/origin --out checkpoints   # all objects

Evaluation loads these files and fits a missing one on the fly (SVR about 10 s, EKF about 6 s per object on
a 2-core CPU; scikit-learn is needed to fit the SVR, not to use it).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from jaxnae import checkpoint, data, ekf, svr

MODULES = {"svr": svr, "ekf": ekf}  # each: fit(trajectories) -> (params, report), template(meta), predictor(params)


def path_of(checkpoints: str, method: str, object_name: str) -> str:
    return os.path.join(checkpoints, method, f"{object_name}.npz")


def fit_object(method: str, root: str, object_name: str, seed: int = 0, skip_bad: bool = False) -> tuple:
    """(params, meta) of ``method`` fitted on ``object_name``'s training split under ``root``."""
    module = MODULES[method]
    dataset, skipped = data.load_dataset(root, [object_name], split="train", seed=seed, skip_bad=skip_bad)
    start = time.perf_counter()
    params, report = module.fit(dataset.trajectories)
    meta = {"kind": method, "object": object_name, "split": "train", "split_seed": seed,
            "train_names": list(dataset.names), "data_source": {object_name: data.throw_source(root, object_name)},
            "fit": report, "fit_seconds": time.perf_counter() - start,
            "skipped": [p for p, _ in skipped]}
    if "n_support" in report:
        meta["n_support"] = report["n_support"]
    return params, meta


def save(path: str, params, meta: dict) -> None:
    checkpoint.save(path, params, meta)


def load(method: str, path: str) -> tuple:
    """(params, meta) of a saved fit; errors name the file."""
    meta = checkpoint.read_meta(path)
    if meta.get("kind") != method:
        raise ValueError(f"{path}: holds a {meta.get('kind')!r} fit, not {method!r}")
    params, meta = checkpoint.load(path, MODULES[method].template(meta))
    return params, meta


def load_or_fit(method: str, object_name: str, checkpoints: str, root: str, skip_bad: bool = False) -> tuple:
    """(Predictor, meta with the names of the throws it was fitted on): the saved fit if there is one, else a fresh
    fit."""
    path = path_of(checkpoints, method, object_name)
    if os.path.exists(path):
        params, meta = load(method, path)
    else:
        print(f"{path} not found: fitting {method} on the {object_name} training split", file=sys.stderr)
        params, meta = fit_object(method, root, object_name, skip_bad=skip_bad)
    return MODULES[method].predictor(params, method), meta


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnae.fitted", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders")
    p.add_argument("--out", required=True, help="checkpoint folder; writes <out>/<method>/<Object>.npz")
    p.add_argument("--methods", nargs="+", default=list(MODULES), choices=list(MODULES))
    p.add_argument("--objects", nargs="+", default=None, help="default: every object under --data")
    p.add_argument("--seed", type=int, default=0, help="train/validation split seed (the checkpoints': 0)")
    p.add_argument("--skip-bad", action="store_true")
    args = p.parse_args(argv)
    try:
        objects = args.objects or [o for o in data.OBJECTS if o in data.available_objects(args.data)]
        for method in args.methods:
            for obj in objects:
                params, meta = fit_object(method, args.data, obj, args.seed, args.skip_bad)
                save(path_of(args.out, method, obj), params, meta)
                print(f"{method} {obj}: fitted in {meta['fit_seconds']:.1f} s, {meta['fit']}")
    except (data.DataError, ValueError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
