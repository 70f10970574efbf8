"""Which component order do the dataset's quaternions have? Measured from the throws themselves.

    python -m benchmarks.quaternion_order --data DIR --json OUT.json [--objects Banana ...]

The source does not document it. The tracked point of a throw is a fixed point of the object, off its
centre of mass by some body-frame vector r, so the recorded positions are p(t) = c(t) + R(t) r with c(t) the
centre of mass's smooth path (a cubic per axis here: gravity and a little drag) and R(t) the orientation. Per
throw, r is fitted by least squares with the cubic projected out. Read in the right order, R(t) is the
object's real rotation: the fit removes much of what the cubic leaves, and every throw of an object gives
about the same r. Read in a wrong order, R(t) is some other rotation and neither holds. Per object and order:
the median |r|, the median distance of the throws' r from their median (the spread), and the median share of
the cubic's residual the fit explains. JSON + markdown table (machine and date).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform

import numpy as np

from jaxnae import atomic, data

ORDERS = {"x,y,z,w": [0, 1, 2, 3], "w,x,y,z": [1, 2, 3, 0]}  # columns that put each reading in (x, y, z, w)


def offset_fit(raw: data.RawTrajectory, order: str) -> tuple:
    """(r [3] m, share of the cubic's residual explained) of one throw, its quaternion read in ``order``."""
    rot = data.rotation_matrices(raw.quaternion[:, ORDERS[order]])  # [T, 3, 3]
    t = raw.t - raw.t[0]
    basis = np.stack([np.ones_like(t), t, t**2, t**3], 1)
    residual_maker = np.eye(len(t)) - basis @ np.linalg.pinv(basis)  # projects the cubic out
    a = np.concatenate([residual_maker @ rot[:, axis, :] for axis in range(3)])  # [3T, 3]
    b = np.concatenate([residual_maker @ raw.position[:, axis] for axis in range(3)])  # [3T]
    r = np.linalg.lstsq(a, b, rcond=None)[0]
    return r, 1.0 - float(np.sum((a @ r - b) ** 2) / np.sum(b**2))


def object_rows(raws, name: str) -> list:
    rows = []
    for order in ORDERS:
        fits = [offset_fit(raw, order) for raw in raws]
        r = np.array([f[0] for f in fits])
        centre = np.median(r, axis=0)
        rows.append({"object": name, "order": order, "throws": len(raws),
                     "median_offset_m": float(np.linalg.norm(centre)),
                     "median_spread_m": float(np.median(np.linalg.norm(r - centre, axis=1))),
                     "median_explained": float(np.median([f[1] for f in fits]))})
    return rows


def markdown(result: dict) -> str:
    lines = [f"# Quaternion component order of the dataset ({result['date']}, {result['machine']['host']}, "
             f"{result['machine']['cpus']} cpus)", "",
             "Per throw p(t) = cubic(t) + R(t) r fitted with R read in each order; the right order gives one r "
             "per object (small spread) and explains most of the cubic's residual.", "",
             "| object | order | throws | median offset (cm) | median spread (cm) | median share explained |",
             "|---|---|---|---|---|---|"]
    for row in result["rows"]:
        lines.append(f"| {row['object']} | {row['order']} | {row['throws']} | {100 * row['median_offset_m']:.2f} | "
                     f"{100 * row['median_spread_m']:.2f} | {row['median_explained']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.quaternion_order", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders")
    ap.add_argument("--json", required=True, help="output JSON (a .md table is written beside it)")
    ap.add_argument("--objects", nargs="+", default=list(data.OBJECTS))
    args = ap.parse_args(argv)
    rows = []
    for name in args.objects:
        raws, _ = data.load_object(args.data, name)
        rows.extend(object_rows(raws, name))
    result = {"machine": {"host": platform.node() or platform.machine(), "cpus": os.cpu_count()},
              "date": datetime.date.today().isoformat(), "data": args.data, "rows": rows}
    print(atomic.write_json_and_table(args.json, result, markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
