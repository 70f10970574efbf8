"""MuJoCo's ellipsoid fluid model as a pure JAX function, for a single free body.

MJX's JAX backend (``mujoco.mjx._src.passive``) implements only the *inertia-box* fluid model; a geom with
``fluidshape="ellipsoid"`` is accepted and silently ignored there. This module re-implements the ellipsoid
model of MuJoCo C (``mj_ellipsoidFluidModel`` in ``engine_passive.c``, documented under "Fluid forces" ->
"Ellipsoid model" in the MuJoCo docs) so that it can be applied through ``xfrc_applied`` at every MJX step.

Per geom g of the body, with semi-axes s = (s0, s1, s2) (``mju_geomSemiAxes``: sphere (r, r, r),
capsule (r, r, h + r), cylinder (r, r, h), ellipsoid/box (s0, s1, s2)) and the geom-frame 6D velocity
(w, v) of the geom centre relative to the wind, the local wrench is the sum of

* added-mass (velocity) terms:  F = (rho m_v * v) x w,   T = (rho m_v * v) x v + (rho I_v * w) x w,
  with the virtual mass m_v and inertia I_v that MuJoCo's compiler stores in ``geom_fluid[6:12]``
  (the acceleration-dependent part is disabled in MuJoCo C too);
* Magnus force:  C_M rho V (w x v),  V = 4/3 pi s0 s1 s2;
* Kutta lift:  (C_K rho cos(alpha) A_proj (n x v)) x v, with n the (unnormalised) normal of the projected
  cross-section and A_proj the ellipsoid's area projected along v;
* linear drag:  -(beta 3 pi D + rho |v| (C_Dblunt A_proj + C_Dslender (A_max - A_proj))) v,
  D = 2/3 (s0 + s1 + s2), beta the viscosity;
* angular drag:  -(beta pi D^3 + rho |m|) w,  m_i = w_i (C_Dang I_i + C_Dslender (I_max - I_i)).

The resulting force acts at the geom centre. All quantities are SI (m, kg, s, N, N m); the world frame is
MuJoCo's (z up). Verified against MuJoCo C (``qfrc_fluid``) in ``tests/test_sims_aero.py``.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_MINVAL = 1e-15  # mjMINVAL: guards the divisions exactly where MuJoCo C does


class AeroParams(NamedTuple):
    """Fluid parameters of one free body with G fluid geoms (all arrays; vmap-able per world).

    geom_pos: (G, 3) geom centre in the body frame, m.
    geom_mat: (G, 3, 3) rotation geom frame -> body frame.
    semiaxes: (G, 3) equivalent ellipsoid semi-axes, m.
    coef: (G, 5) blunt drag, slender drag, angular drag, Kutta lift, Magnus lift (dimensionless).
    virtual_mass: (G, 3) added-mass volumes, m^3 (multiplied by density to give kg).
    virtual_inertia: (G, 3) added-inertia factors, m^5 (times density gives kg m^2).
    interaction: (G,) 1 where the geom takes part, 0 where it does not.
    com: (3,) body centre of mass in the body frame, m (where xfrc_applied acts).
    density: () fluid density, kg/m^3.
    viscosity: () dynamic viscosity, Pa s.
    wind: (3,) wind velocity in the world frame, m/s.
    """

    geom_pos: jnp.ndarray
    geom_mat: jnp.ndarray
    semiaxes: jnp.ndarray
    coef: jnp.ndarray
    virtual_mass: jnp.ndarray
    virtual_inertia: jnp.ndarray
    interaction: jnp.ndarray
    com: jnp.ndarray
    density: jnp.ndarray
    viscosity: jnp.ndarray
    wind: jnp.ndarray


def geom_semiaxes(size: np.ndarray, geom_type: int) -> np.ndarray:
    """Semi-axes (3,) of the equivalent ellipsoid of one geom, as ``mju_geomSemiAxes``."""
    s0, s1, s2 = (float(x) for x in size)
    if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.array([s0, s0, s0])
    if geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return np.array([s0, s0, s1 + s0])
    if geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.array([s0, s0, s1])
    return np.array([s0, s1, s2])


def params_from_model(m: mujoco.MjModel, body: int = 1, density: float | None = None,
                      viscosity: float | None = None, wind=None, dtype=np.float32) -> AeroParams:
    """Reads the ellipsoid-model parameters of ``body``'s geoms from a compiled MuJoCo model.

    The fluid coefficients and virtual mass/inertia come from ``m.geom_fluid`` (so the geoms need
    ``fluidshape="ellipsoid"`` in the MJCF); density, viscosity and wind default to ``m.opt``.
    """
    ids = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_fluid[g, 0] > 0]
    if not ids:
        raise ValueError(f"body {body} has no geom with fluidshape='ellipsoid'")
    mats = []
    for g in ids:
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, m.geom_quat[g])
        mats.append(mat.reshape(3, 3))
    fl = m.geom_fluid[ids]
    cast = lambda x: np.asarray(x, dtype)
    return AeroParams(
        geom_pos=cast(m.geom_pos[ids]),
        geom_mat=cast(np.stack(mats)),
        semiaxes=cast(np.stack([geom_semiaxes(m.geom_size[g], m.geom_type[g]) for g in ids])),
        coef=cast(fl[:, 1:6]),
        virtual_mass=cast(fl[:, 6:9]),
        virtual_inertia=cast(fl[:, 9:12]),
        interaction=cast(fl[:, 0]),
        com=cast(m.body_ipos[body]),
        density=cast(m.opt.density if density is None else density),
        viscosity=cast(m.opt.viscosity if viscosity is None else viscosity),
        wind=cast(m.opt.wind if wind is None else wind),
    )


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation matrix (3, 3) of a quaternion (4,) in MuJoCo order (w, x, y, z); normalises first."""
    q = q / jnp.linalg.norm(q)
    w, x, y, z = q
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def local_wrench(lvel: jnp.ndarray, s: jnp.ndarray, coef: jnp.ndarray, vmass: jnp.ndarray,
                 vinertia: jnp.ndarray, density, viscosity) -> jnp.ndarray:
    """Fluid wrench (6,) = (torque, force) in the geom frame of one ellipsoid.

    lvel: (6,) geom-frame (angular rad/s, linear m/s) velocity relative to the fluid.
    s: (3,) semi-axes, m. coef: (5,) blunt, slender, angular, Kutta, Magnus.
    """
    w, v = lvel[:3], lvel[3:]
    c_blunt, c_slender, c_ang, c_kutta, c_magnus = coef
    # added mass, velocity-dependent part only (as MuJoCo C)
    lin_mom = density * vmass * v
    ang_mom = density * vinertia * w
    torque = jnp.cross(lin_mom, v) + jnp.cross(ang_mom, w)
    force = jnp.cross(lin_mom, w)

    volume = 4.0 / 3.0 * jnp.pi * s[0] * s[1] * s[2]
    d_max, d_min = jnp.max(s), jnp.min(s)
    d_mid = jnp.sum(s) - d_max - d_min
    a_max = jnp.pi * d_max * d_mid
    magnus = c_magnus * density * volume * jnp.cross(w, v)

    pairs = jnp.array([s[1] * s[2], s[2] * s[0], s[0] * s[1]])
    proj_denom = jnp.sum(pairs ** 4 * v ** 2)
    proj_num = jnp.sum((pairs * v) ** 2)
    a_proj = jnp.pi * jnp.sqrt(proj_denom / jnp.maximum(_MINVAL, proj_num))
    normal = pairs ** 2 * v
    speed = jnp.sqrt(jnp.sum(v * v))
    cos_alpha = proj_num / jnp.maximum(_MINVAL, speed * proj_denom)
    circ = c_kutta * density * cos_alpha * a_proj * jnp.cross(normal, v)
    kutta = jnp.cross(circ, v)

    eq_d = 2.0 / 3.0 * jnp.sum(s)
    i_max = 8.0 / 15.0 * jnp.pi * d_mid * d_max ** 4
    # moment of the ellipsoid about axis i with the larger of the two other semi-axes
    other = jnp.maximum(jnp.array([s[1], s[2], s[0]]), jnp.array([s[2], s[0], s[1]]))
    ii = 8.0 / 15.0 * jnp.pi * s * other ** 4
    mom = w * (c_ang * ii + c_slender * (i_max - ii))
    drag_lin = viscosity * 3.0 * jnp.pi * eq_d + density * speed * (
        a_proj * c_blunt + c_slender * (a_max - a_proj))
    drag_ang = viscosity * jnp.pi * eq_d ** 3 + density * jnp.sqrt(jnp.sum(mom * mom))

    torque = torque - drag_ang * w
    force = force + magnus + kutta - drag_lin * v
    return jnp.concatenate([torque, force])


def free_body_wrench(p: AeroParams, qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
    """World-frame fluid wrench on a free body, in ``xfrc_applied`` layout.

    qpos: (7,) free-joint position (body origin m, quaternion w, x, y, z), world frame z up.
    qvel: (6,) free-joint velocity (linear m/s of the body origin in the world frame, angular rad/s
      in the body frame).
    Returns (6,) = (force N, torque N m) acting at the body's centre of mass, world frame.
    Computed from (qpos, qvel) alone, so it is valid on MJX data whose kinematics are stale after a step.
    """
    rot = quat_to_mat(qpos[3:7])
    w_world = rot @ qvel[3:6]
    arm = p.geom_pos @ rot.T  # (G, 3) body origin -> geom centre, world
    v_geom = qvel[None, :3] + jnp.cross(w_world[None], arm) - p.wind[None]
    rg = rot[None] @ p.geom_mat  # (G, 3, 3) geom -> world
    lw = jnp.einsum("gji,j->gi", rg, w_world)
    lv = jnp.einsum("gji,gj->gi", rg, v_geom)
    lvel = jnp.concatenate([lw, lv], axis=-1)
    lfrc = jax.vmap(local_wrench, in_axes=(0, 0, 0, 0, 0, None, None))(
        lvel, p.semiaxes, p.coef, p.virtual_mass, p.virtual_inertia, p.density, p.viscosity)
    lfrc = lfrc * p.interaction[:, None]
    torque_w = jnp.einsum("gij,gj->gi", rg, lfrc[:, :3])
    force_w = jnp.einsum("gij,gj->gi", rg, lfrc[:, 3:])
    com_arm = arm - (rot @ p.com)[None]  # CoM -> geom centre
    force = jnp.sum(force_w, axis=0)
    torque = jnp.sum(torque_w + jnp.cross(com_arm, force_w), axis=0)
    return jnp.concatenate([force, torque])
