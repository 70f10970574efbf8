"""How fast the catch scene's UR5 can move its basket across the catch plane, for candidate base placements.

    python -m benchmarks.arm_placement --offsets 0.4,0,-0.5 0.5,0,-0.4 --json OUT.json

For each base offset (m, from the aim centre, MuJoCo world z up; ``sims.catch.CatchConfig.base_offset``)
and each point of a polar grid on the catch plane (radius 0 to ``reach_radius``, 16 directions): the IK
(``sims.ur5.ik``, 60 iterations from the home pose at the aim centre) with the scene's fixed opening; then the
5-DoF Jacobian of (catch point, opening) in the first five joints, solved (least squares) for a pure
horizontal translation at 1 m/s in 8 directions with the opening held; the speed the basket reaches along
a direction with every joint at most 180 deg/s is pi / max |dq|. Reported per placement: the share of
points where the IK converges (residual < 1e-4), and the worst-direction speed over the aim disc (minimum,
10th percentile, median) and over the reach disc (minimum). Kinematics only: no servo, no latency.

OUT.json: ``{"rows": [{"base_offset", "converged_aim", "converged_reach", "speed_aim_min",
"speed_aim_p10", "speed_aim_median", "speed_reach_min"}], "machine", "date"}`` (speeds m/s).
"""

from __future__ import annotations

import argparse
import datetime
import platform

import jax
import jax.numpy as jnp
import numpy as np

from jaxnae import atomic
from sims import catch, ur5


def translation_rates(q, arm: ur5.ArmConfig, directions):
    """Joint rates (5, D) rad/s of the first five joints that move the basket's catch point at 1 m/s along
    each of ``directions`` (D, 3) with its opening held, at joints q (6,) rad (least squares on the 5-DoF
    Jacobian of (catch point, opening), ``sims.ur5.basket_pose``)."""
    pose = lambda q5: jnp.concatenate(ur5.basket_pose(jnp.concatenate([q5, q[5:]]), arm))
    rhs = jnp.concatenate([jnp.asarray(directions, q.dtype).T, jnp.zeros((3, len(directions)), q.dtype)])
    return jnp.linalg.lstsq(jax.jacfwd(pose)(q[:5]), rhs)[0]


def placement_row(offset, config: catch.CatchConfig = catch.CatchConfig(), radii: int = 7, angles: int = 16,
                  directions: int = 8) -> dict:
    """The measurements above for one base offset (3,) m."""
    aim = np.asarray(config.aim_centre, np.float64)
    axis = jnp.asarray(catch.basket_axis(config), jnp.float32)
    arm = catch.scene_arm(config._replace(base_offset=tuple(float(x) for x in offset)))
    rs = np.linspace(0.0, config.reach_radius, radii)
    phis = np.linspace(0.0, 2 * np.pi, angles, endpoint=False)
    pts = np.array([[aim[0] + r * np.cos(p), aim[1] + r * np.sin(p), aim[2]] for r in rs
                    for p in (phis if r > 0 else [0.0])])
    radius = np.linalg.norm(pts[:, :2] - aim[:2], axis=1)
    dirs = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0.0, np.pi, directions, endpoint=False)])
    q_home, _ = ur5.ik(jnp.asarray(catch.HOME_SEED, jnp.float32), jnp.asarray(aim, jnp.float32), axis, arm, iters=200)

    def one(p):
        q, res = ur5.ik(q_home, p, axis, arm, iters=60)
        dq = translation_rates(q, arm, dirs)
        return res, jnp.min(ur5.JOINT_SPEED / jnp.max(jnp.abs(dq), axis=0))

    res, speed = map(np.asarray, jax.jit(jax.vmap(one))(jnp.asarray(pts, jnp.float32)))
    ok = res < 1e-4
    in_aim = radius <= config.aim_radius + 1e-9
    good = ok & in_aim
    return {"base_offset": [float(x) for x in offset], "converged_aim": float(ok[in_aim].mean()),
            "converged_reach": float(ok.mean()), "speed_aim_min": float(speed[good].min()),
            "speed_aim_p10": float(np.percentile(speed[good], 10)),
            "speed_aim_median": float(np.median(speed[good])), "speed_reach_min": float(speed[ok].min())}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.arm_placement", description=__doc__.split("\n")[0])
    ap.add_argument("--offsets", nargs="+", default=["0.4,0,-0.5"], metavar="X,Y,Z",
                    help="base offsets from the aim centre, m (MuJoCo world, z up)")
    ap.add_argument("--json", required=True)
    args = ap.parse_args(argv)
    offsets = []
    for text in args.offsets:
        parts = text.split(",")
        if len(parts) != 3:
            ap.error(f"--offsets {text!r}: want three numbers x,y,z")
        offsets.append(tuple(float(x) for x in parts))
    rows = []
    for off in offsets:
        rows.append(placement_row(off))
        print(rows[-1], flush=True)
    atomic.write_json(args.json, {"rows": rows, "machine": f"{platform.node()} {platform.processor()}".strip(),
                                  "date": datetime.date.today().isoformat()})


if __name__ == "__main__":
    main()
