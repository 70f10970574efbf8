"""sims.free_body: the catch world's object rotation against a float64 backward-Euler step and MuJoCo C."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sims import aero, catch, free_body


def _mat(q):
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(q, np.float64) / np.linalg.norm(q))
    return r.reshape(3, 3)


def test_correction_gives_the_implicit_step():
    """Explicit step + correction = the linearised backward-Euler step of Euler's equation (float64 numpy, in
    the world frame, from the full inertia tensor), on random bodies, spins and torques."""
    rng = np.random.default_rng(7)
    fn = jax.jit(free_body.implicit_gyroscopic_torque)
    for _ in range(20):
        inertia = rng.permutation(rng.uniform(1e-4, 5e-4) * np.array([1.0, rng.uniform(0.8, 1.2), 0.1]))
        iquat, quat = rng.normal(size=4), rng.normal(size=4)
        qvel = np.concatenate([rng.normal(size=3), rng.normal(size=3) * 60])
        torque = rng.normal(size=3) * 1e-3
        dt = rng.choice([1 / 600, 1 / 120])
        qpos = np.concatenate([rng.normal(size=3), quat])
        got = np.asarray(fn(*(jnp.asarray(x, jnp.float32) for x in (inertia, iquat, qpos, qvel, torque)), dt),
                         np.float64)
        rot = _mat(quat) @ _mat(iquat)
        i_world = rot @ np.diag(inertia) @ rot.T
        w = _mat(quat) @ qvel[3:]  # world angular velocity
        f = torque - np.cross(w, i_world @ w)
        # f'(w) = -d(w x I w)/dw in the world frame, I held over the step
        wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        iw = i_world @ w
        iwx = np.array([[0, -iw[2], iw[1]], [iw[2], 0, -iw[0]], [-iw[1], iw[0], 0]])
        jac = iwx - wx @ i_world
        w_implicit = w + dt * np.linalg.solve(i_world - dt * jac, f)
        w_explicit = w + dt * np.linalg.solve(i_world, f)
        # what the correction adds to MJX's explicit step is what the implicit step differs from it by
        want = w_implicit - w_explicit
        assert np.abs(want).max() > 1e-4 * np.abs(w).max()  # so that a zero correction fails
        np.testing.assert_allclose(dt * np.linalg.solve(i_world, got), want, rtol=0, atol=1e-2 * np.abs(want).max())


def _spin(model_xml, w0, fluid, frames):
    """Rotational energy and world angular momentum of a free object spun at w0 rad/s (a fixed random axis),
    after ``frames`` 120 Hz frames, over their start values: MuJoCo C implicitfast (its own ellipsoid fluid,
    "C") and catch.physics_frame on MJX ("mjx")."""
    wdir = np.random.default_rng(0).normal(size=3)
    wdir /= np.linalg.norm(wdir)
    m = mujoco.MjModel.from_xml_string(model_xml)

    def stats(qpos, qvel):
        ri = _mat(m.body_iquat[1])
        wi = ri.T @ np.asarray(qvel[3:6], np.float64)
        inertia = m.body_inertia[1]
        return 0.5 * np.sum(inertia * wi ** 2), np.linalg.norm(_mat(qpos[3:7]) @ ri @ (inertia * wi))

    def start(model):
        d = mujoco.MjData(model)
        d.qpos[:3], d.qvel[:3], d.qvel[3:6] = (0, 0, 2.0), (5, 0, 3), w0 * wdir
        return d

    mc = mujoco.MjModel.from_xml_string(model_xml)
    if fluid:
        mc.opt.density, mc.opt.viscosity = 1.2, 1.8e-5
    d = start(mc)
    e0, l0 = stats(d.qpos, d.qvel)
    for _ in range(frames * catch.SUBSTEPS):
        mujoco.mj_step(mc, d)
    out = {"C": stats(d.qpos, d.qvel)}
    params = aero.params_from_model(m, 1, density=1.2 if fluid else 0.0, viscosity=1.8e-5 if fluid else 0.0,
                                    wind=np.zeros(3))
    mx = mujoco.mjx.put_model(m)
    run = jax.jit(lambda dx: jax.lax.fori_loop(0, frames, lambda _, c: catch.physics_frame(mx, params, c), dx))
    dx = run(mujoco.mjx.put_data(m, start(m)))
    out["mjx"] = stats(np.asarray(dx.qpos, np.float64), np.asarray(dx.qvel, np.float64))
    return {k: (e / e0, l / l0) for k, (e, l) in out.items()}


@pytest.mark.parametrize("name,w0,fluid", [("banana", 120.0, False), ("bottle", 60.0, True)])
def test_spinning_object_matches_mujoco_c(name, w0, fluid, monkeypatch):
    """A fast-tumbling object in the catch world's physics keeps MuJoCo C implicitfast's energy and angular
    momentum (within 1% after 0.5 s); without the correction MJX pumps energy in (the wrong answer fails)."""
    xml = catch.scene_mjcf(name, catch.scene_arm(), with_arm=False)
    got = _spin(xml, w0, fluid, 60)
    np.testing.assert_allclose(got["mjx"], got["C"], rtol=0.01)
    monkeypatch.setattr(free_body, "implicit_gyroscopic_torque", lambda *a: jnp.zeros(3))
    plain = _spin(xml, w0, fluid, 60)
    np.testing.assert_allclose(plain["C"], got["C"], rtol=1e-9)
    assert plain["mjx"][0] > 1.3 * got["C"][0]
