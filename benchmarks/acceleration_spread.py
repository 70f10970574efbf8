"""How far the input accelerations of a throw's first frames spread, against the flight's: what
``--norm-first-frame`` is for.

    python -m benchmarks.acceleration_spread --data DIR --json OUT.json [--objects Banana ...] [--first-frame 14]

The causal input state of frame k (``jaxnae.states.causal_states``) is a quadratic fit over frames
max(0, k - 14)..k; before frame 14 the fit is shorter: it reaches back to the release, the hand's last push
(and over 3-5 frames it amplifies the mocap's noise; frames 0-1 have no acceleration yet).
Per object (train split, as the normaliser sees it; no augmentation) and per frame range (all real frames,
frames before ``--first-frame``, frames from it on): the std of each acceleration component (y up, m/s^2)
and the 99th percentile of |a - g|. JSON + markdown table (machine and date).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform

import numpy as np

from jaxnae import atomic, data, states


def spread_rows(name: str, accelerations: np.ndarray, mask: np.ndarray, first_frame: int) -> list:
    """Rows of one object: ``accelerations`` [B, T, 3] m/s^2 (y up), ``mask`` [B, T] real frames."""
    frame = np.arange(mask.shape[1])[None]
    ranges = {"all": mask > 0, f"< {first_frame}": (mask > 0) & (frame < first_frame),
              f">= {first_frame}": (mask > 0) & (frame >= first_frame)}
    rows = []
    for label, chosen in ranges.items():
        a = accelerations[chosen]
        empty = len(a) == 0
        rows.append({"object": name, "frames": label, "count": int(len(a)),
                     "std_m_s2": [float("nan")] * 3 if empty else [float(x) for x in a.std(0)],
                     "p99_a_minus_g_m_s2": float("nan") if empty else
                     float(np.percentile(np.linalg.norm(a - data.GRAVITY, axis=1), 99))})
    return rows


def markdown(result: dict) -> str:
    lines = [f"# Input acceleration spread by frame ({result['date']}, {result['machine']['host']}, "
             f"{result['machine']['cpus']} cpus)", "",
             "Causal input accelerations of the train split (m/s^2, y up): std per component and the 99th "
             "percentile of |a - g|, over all real frames, the frames before the first full 15-frame fit, and "
             "the frames from it on.", "",
             "| object | frames | count | std x / y / z | p99 of abs(a - g) |", "|---|---|---|---|---|"]
    for row in result["rows"]:
        std = " / ".join(f"{s:.1f}" for s in row["std_m_s2"])
        lines.append(f"| {row['object']} | {row['frames']} | {row['count']} | {std} | "
                     f"{row['p99_a_minus_g_m_s2']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.acceleration_spread", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset root with trimmed_<Object>_<N> folders")
    ap.add_argument("--json", required=True, help="output JSON (a .md table is written beside it)")
    ap.add_argument("--objects", nargs="+", default=None, help="default: every object present")
    ap.add_argument("--first-frame", type=int, default=states.CAUSAL_WINDOW - 1,
                    help="the frame whose causal fit is the first full one")
    args = ap.parse_args(argv)
    rows = []
    for name in args.objects or data.available_objects(args.data):
        dataset, _ = data.load_dataset(args.data, [name], split="train")
        tr = dataset.trajectories
        inputs, _ = states.batch_states(tr)
        rows.extend(spread_rows(name, np.asarray(inputs)[..., 6:9], tr.mask, args.first_frame))
    result = {"machine": {"host": platform.node() or platform.machine(), "cpus": os.cpu_count()},
              "date": datetime.date.today().isoformat(), "data": args.data, "first_frame": args.first_frame,
              "rows": rows}
    print(atomic.write_json_and_table(args.json, result, markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
