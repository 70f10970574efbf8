"""How deep does a thrown object sink into the catch basket's net, how far does it sit in it at rest, does it stay?

    python -m benchmarks.net_drop --object banana --stiffness 1000 500 350 --damping 100 --n 40 --json OUT.json

Drops in MuJoCo C (no MJX, no predictor, no fluid): the catch scene of ``sims.catch`` (its defaults, the net's
stiffness and damping from the flags), the arm holding the basket at its home pose (velocity servos at zero).
Drop i (``numpy`` seed, then i): the object starts 0.2 m out along a direction within ``--max-angle-deg`` of
the opening's axis, up to 3 cm off the axis, in a uniformly random orientation with a random spin (3 rad/s per
axis), and flies at ``--speed`` m/s straight at the basket; 1 s simulated. Per net, over the drops:

- ``impact_penetration_m``: median and max of the deepest penetration of any object contact (MuJoCo's contact
  ``dist``, negative inside), i.e. how far into the collision solids behind the net's surface the impact
  goes (the floor is ``ur5.ArmConfig.floor_thickness`` thick, the capsules ``wall_radius``);
- ``rest_penetration_m``: median and max of the deepest contact at the end (the net's sag under the object);
- ``kept``: drops that end inside the cup (``sims.catch.in_cup``) and at rest (below ``settle_speed``).

A proxy, not the catch: the basket does not move and the object arrives straight; the catch rates are
``sims.catch``'s. Lengths m, speeds m/s, MuJoCo world z up.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform

import mujoco
import numpy as np

from jaxnae import atomic
from sims import catch, objects, ur5

SPIN = 3.0  # rad/s per axis, std of the object's initial spin
START = 0.2  # m, the object's start from the catch point
OFFSET = 0.03  # m, at most this far off the axis
SECONDS = 1.0


def drop(m: mujoco.MjModel, d: mujoco.MjData, scene: catch.Scene, rng: np.random.Generator, speed: float,
         max_angle: float) -> tuple:
    """One drop: (deepest penetration during it m (>= 0), deepest at the end m (>= 0), kept bool)."""
    mujoco.mj_resetData(m, d)
    d.qpos[7:13] = scene.q_home
    centre, axis = (np.asarray(x, np.float64) for x in ur5.basket_pose(scene.q_home, scene.arm))
    e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    tilt, phi = rng.uniform(0.0, max_angle), rng.uniform(0.0, 2.0 * np.pi)
    direction = np.cos(tilt) * axis + np.sin(tilt) * (np.cos(phi) * e1 + np.sin(phi) * e2)
    off = rng.uniform(-OFFSET, OFFSET, 2)
    quat = rng.normal(size=4)
    d.qpos[:3] = centre + off[0] * e1 + off[1] * e2 + START * direction
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    d.qvel[:3] = -speed * direction
    d.qvel[3:6] = rng.normal(size=3) * SPIN
    body = m.geom_bodyid
    deepest = last = 0.0
    for _ in range(int(round(SECONDS / m.opt.timestep))):
        mujoco.mj_step(m, d)
        mine = [c.dist for c in d.contact[:d.ncon] if body[c.geom1] == 1 or body[c.geom2] == 1]
        last = -min(mine, default=0.0)
        deepest = max(deepest, last)
    centre, axis = ur5.basket_pose(d.qpos[7:13], scene.arm)
    kept = bool(catch.in_cup(d.qpos[:3], np.asarray(centre), np.asarray(axis), scene.arm)) and float(
        np.linalg.norm(d.qvel[:3])) < scene.config.settle_speed
    return max(deepest, 0.0), max(last, 0.0), kept


def net_row(name: str, stiffness: float, damping: float, n: int, seed: int, speed: float,
            max_angle: float) -> dict:
    """The drops of one net (see the module docstring); the same n drops for every net of a seed."""
    scene = catch.build(name, catch.CatchConfig(net_stiffness=stiffness, net_damping=damping))
    m = scene.mj_model
    d = mujoco.MjData(m)
    runs = np.array([drop(m, d, scene, np.random.default_rng([seed, i]), speed, max_angle) for i in range(n)])
    impact, rest = runs[:, 0], runs[:, 1]
    return {"net_stiffness": stiffness, "net_damping": damping, "n": n, "kept": int(runs[:, 2].sum()),
            "impact_penetration_m": {"median": float(np.median(impact)), "max": float(impact.max())},
            "rest_penetration_m": {"median": float(np.median(rest)), "max": float(rest.max())}}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.net_drop", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--object", default="banana", choices=objects.NAMES)
    ap.add_argument("--stiffness", type=float, nargs="+", default=[catch.CatchConfig().net_stiffness],
                    help="net stiffnesses to drop into, s^-2 (one row each)")
    ap.add_argument("--damping", type=float, default=catch.CatchConfig().net_damping, help="s^-1")
    ap.add_argument("--n", type=int, default=40, help="drops per net")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed", type=float, default=6.0, help="m/s")
    ap.add_argument("--max-angle-deg", type=float, default=20.0, help="arrival within this of the axis")
    ap.add_argument("--json", help="write the rows here (atomically)")
    args = ap.parse_args(argv)
    positive = [args.speed, args.damping, *args.stiffness]
    if args.n < 1 or not all(np.isfinite(x) and x > 0.0 for x in positive):
        ap.error(f"--n {args.n} --speed {args.speed} --damping {args.damping} --stiffness {args.stiffness}: "
                 "need n >= 1 and finite speed, damping, stiffnesses > 0")
    rows = []
    for k in args.stiffness:
        rows.append(net_row(args.object, k, args.damping, args.n, args.seed, args.speed,
                            float(np.radians(args.max_angle_deg))))
        r = rows[-1]
        print(f"{args.object} net {k:g} / {args.damping:g}: kept {r['kept']}/{r['n']}, impact penetration median "
              f"{100 * r['impact_penetration_m']['median']:.1f} cm (max {100 * r['impact_penetration_m']['max']:.1f}),"
              f" at rest {1000 * r['rest_penetration_m']['median']:.1f} mm", flush=True)
    if args.json:
        atomic.write_json(args.json, {"object": args.object, "speed": args.speed, "max_angle_deg": args.max_angle_deg,
                                      "seed": args.seed, "rows": rows,
                                      "machine": {"host": platform.node(), "cpus": os.cpu_count()},
                                      "date": datetime.datetime.now(datetime.timezone.utc).isoformat()})


if __name__ == "__main__":
    main()
