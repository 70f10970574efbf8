"""sims.aero against MuJoCo C's ellipsoid fluid model (the independent reference)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sims import aero, objects, throws

MIXED = """<mujoco><option density="1.3" viscosity="1.8e-5" wind="1.5 -2 0.5"/>
<worldbody><body><freejoint/>
<geom type="capsule" size="0.02 0.1" pos="0 0.01 0" euler="0 90 0" mass="0.05" fluidshape="ellipsoid"
      fluidcoef="0.6 0.3 1.2 1.1 0.9"/>
<geom type="ellipsoid" size="0.03 0.05 0.02" pos="0.1 0 0.02" euler="10 20 30" mass="0.02" fluidshape="ellipsoid"/>
<geom type="cylinder" size="0.03 0.04" pos="-0.1 0 0.02" euler="40 20 30" mass="0.02" fluidshape="ellipsoid"/>
<geom type="sphere" size="0.02" pos="0 0.05 0" mass="0.01"/>
</body></worldbody></mujoco>"""

_wrench = jax.jit(jax.vmap(aero.free_body_wrench, in_axes=(None, 0, 0)))


def _c_models():
    ms = {name: objects.model(name, density=1.2, viscosity=1.8e-5, wind=(0.7, -1.1, 0.3)) for name in objects.NAMES}
    ms["mixed"] = mujoco.MjModel.from_xml_string(MIXED)
    return ms


@pytest.mark.parametrize("name", list(objects.NAMES) + ["mixed"])
def test_wrench_matches_mujoco_c(name):
    """Same generalized fluid force as MuJoCo C's qfrc_fluid on random states (float32 vs float64)."""
    m = _c_models()[name]
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    qpos = np.concatenate([rng.normal(size=(32, 3)), rng.normal(size=(32, 4))], 1)
    qpos[:, 3:] /= np.linalg.norm(qpos[:, 3:], axis=1, keepdims=True)
    qvel = rng.normal(size=(32, 6)) * np.array([6, 6, 6, 25, 25, 25])
    qvel[0] = 0.0  # at rest: every guard against 0/0 must hold
    p = aero.params_from_model(m)
    wr = np.asarray(_wrench(p, jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32)), np.float64)
    assert np.all(np.isfinite(wr))
    for i in range(len(qpos)):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_forward(m, d)
        ours = np.zeros(m.nv)
        mujoco.mj_applyFT(m, d, wr[i, :3].copy(), wr[i, 3:].copy(), d.xipos[1].copy(), 1, ours)
        ref = d.qfrc_fluid
        np.testing.assert_allclose(ours, ref, rtol=0, atol=2e-5 * np.abs(ref).max() + 1e-9)


@pytest.fixture(scope="module")
def banana_rollouts():
    """Release states, MJX rollouts with air and without, for 3 banana throws of 1 s."""
    sim = throws.build("banana")
    n, frames = 3, 121
    rel = jax.vmap(throws.sample_release, in_axes=(0, None))(
        throws.world_keys(3, 0, n), throws.Profile(*(jnp.asarray(x, jnp.float32) for x in sim.profile)))
    air = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), sim.aero)
    vacuum = air._replace(density=jnp.zeros(n), viscosity=jnp.zeros(n))
    qp_air, _ = throws.rollout_many(sim.model, air, rel.qpos, rel.qvel, frames)
    qp_vac, _ = throws.rollout_many(sim.model, vacuum, rel.qpos, rel.qvel, frames)
    return sim, np.asarray(rel.qpos), np.asarray(rel.qvel), np.asarray(qp_air), np.asarray(qp_vac)


def test_trajectories_match_mujoco_c(banana_rollouts):
    """MJX + sims.aero (float32) vs MuJoCo C fluidshape="ellipsoid" (float64), RK4, same dt: the body
    origin stays within 0.5 mm over 1 s, while the air moves it by more than 10 cm."""
    sim, qpos0, qvel0, qp_air, qp_vac = banana_rollouts
    m = objects.model("banana", density=1.2, viscosity=throws.AIR_VISCOSITY, timestep=throws.PHYSICS_DT,
                      integrator="RK4")
    d = mujoco.MjData(m)
    for i in range(len(qpos0)):
        d.qpos[:], d.qvel[:] = qpos0[i], qvel0[i]
        ref = [d.qpos[:3].copy()]
        for _ in range(qp_air.shape[1] - 1):
            for _ in range(throws.SUBSTEPS):
                mujoco.mj_step(m, d)
            ref.append(d.qpos[:3].copy())
        ref = np.array(ref)
        err = np.linalg.norm(qp_air[i, :, :3] - ref, axis=1).max()
        effect = np.linalg.norm(qp_vac[i, :, :3] - ref, axis=1).max()
        assert err < 5e-4, (i, err)
        assert effect > 0.1, (i, effect)


def test_zero_fluid_is_exact_parabola(banana_rollouts):
    """Without air the centre of mass of a tumbling body follows p0 + v0 t + g t^2 / 2 (to float32)."""
    sim, qpos0, qvel0, _, qp_vac = banana_rollouts
    com = np.asarray(sim.mj_model.body_ipos[1])
    t = np.arange(qp_vac.shape[1]) / throws.FRAME_HZ
    for i in range(len(qpos0)):
        rots = np.stack([np.asarray(aero.quat_to_mat(jnp.asarray(q))) for q in qp_vac[i, :, 3:]])
        c = qp_vac[i, :, :3] + rots @ com
        v_com = qvel0[i, :3] + rots[0] @ np.cross(qvel0[i, 3:], com)
        expect = c[0] + v_com * t[:, None] + 0.5 * throws.GRAVITY_MJ * t[:, None] ** 2
        assert np.abs(c - expect).max() < 2e-4
