"""sims.ur5: the MJCF compiles (MuJoCo C and MJX), our DH forward kinematics equals MuJoCo's site poses,
the published zero pose, and IK <-> FK round trips on random reachable poses."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import dot_precisions

from sims import ur5

ARM = ur5.ArmConfig(base_pos=(0.3, -0.2, 0.9), base_yaw=0.7)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(ur5.mjcf(ARM))


def test_model_tables(model):
    links = [model.body(f"link{i + 1}").id for i in range(6)]
    np.testing.assert_allclose(model.body_mass[links], ur5.MASS, rtol=1e-6)
    np.testing.assert_allclose(model.jnt_range, np.tile([-2 * np.pi, 2 * np.pi], (6, 1)), rtol=1e-6)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], ur5.TORQUE, rtol=1e-6)
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], np.pi, rtol=1e-6)
    # the basket collides, no link does
    names = [model.geom(g).name for g in range(model.ngeom)]
    colliding = {n for g, n in enumerate(names) if model.geom_contype[g] or model.geom_conaffinity[g]}
    assert colliding and all(n.startswith("basket_") for n in colliding)


def test_fk_matches_mujoco_sites(model):
    """Our DH product against MuJoCo C's kinematics of the generated body tree (float64), random q."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    fk = jax.jit(lambda q: (ur5.fk(q, ARM), ur5.basket_pose(q, ARM)))
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, (20, 6)):
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        t, (centre, axis) = fk(jnp.asarray(q, jnp.float32))
        site = model.site("flange").id
        np.testing.assert_allclose(t[:3, 3], d.site_xpos[site], atol=2e-5)
        np.testing.assert_allclose(t[:3, :3], d.site_xmat[site].reshape(3, 3), atol=2e-5)
        np.testing.assert_allclose(centre, d.site_xpos[model.site("basket_centre").id], atol=2e-5)
        np.testing.assert_allclose(axis, d.site_xmat[site].reshape(3, 3)[:, 2], atol=2e-5)


def test_fk_zero_pose_is_the_published_one():
    """At q = 0 the UR5 flange is at (a2 + a3, -(d4 + d6), d1 - d5) in the base frame."""
    t = np.asarray(ur5.fk(jnp.zeros(6)))
    np.testing.assert_allclose(t[:3, 3], [-0.81725, -0.19145, 0.089159 - 0.09465], atol=1e-6)
    assert not np.allclose(t[:3, 3], [-0.81725, 0.19145, 0.089159 - 0.09465], atol=1e-3)  # sign matters


def test_ik_round_trip_random_reachable_poses():
    """Random joints near a start -> (centre, axis) by FK -> IK from the start -> FK: same pose."""
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    q_start = np.array([-0.33, 0.37, -1.91, 3.53, -1.43, 0.0])
    q_true = q_start + rng.uniform(-0.5, 0.5, (64, 6))
    centre, axis = jax.vmap(lambda q: ur5.basket_pose(q, ARM))(jnp.asarray(q_true, jnp.float32))
    solve = jax.jit(jax.vmap(lambda c, n: ur5.ik(jnp.asarray(q_start, jnp.float32), c, n, ARM, iters=60)))
    q, residual = solve(centre, axis)
    c2, n2 = jax.vmap(lambda q: ur5.basket_pose(q, ARM))(q)
    ok = np.asarray(residual) < 1e-4
    assert ok.mean() > 0.95, ok.mean()
    np.testing.assert_allclose(np.asarray(c2)[ok], np.asarray(centre)[ok], atol=1e-4)
    np.testing.assert_allclose(np.asarray(n2)[ok], np.asarray(axis)[ok], atol=1e-4)
    assert bool(jnp.all(jax.vmap(ur5.within_limits)(q)))
    # an unreachable point (2 m from the shoulder) is reported by the residual, never silently "solved"
    far = jnp.asarray(ARM.base_pos, jnp.float32) + jnp.array([2.0, 0.0, 0.0])
    _, r_far = ur5.ik(jnp.asarray(q_start, jnp.float32), far, jnp.array([0.0, 0.0, 1.0]), ARM, iters=60)
    assert float(r_far) > 0.5


def test_ik_nearest_keeps_the_solution_on_the_arms_branch():
    """Targets in the catch region have two basket solutions (the base ~2 rad apart, the shoulder flipped):
    from starts on both, ik_nearest returns the converged one nearest the reference joints."""
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    home = jnp.array([-0.33, 0.37, -1.91, 3.53, -1.43, 0.0])
    flipped = jnp.array([-2.07, -0.81, -2.35, 4.51, -1.19, 0.0])  # the other branch, seen in a catch world
    centre0 = np.array([2.64, 1.53, 1.49])  # the catch scene's aim centre, its base 0.4 m beyond, 0.5 m below
    arm = ur5.ArmConfig(base_pos=tuple(centre0 + np.array([0.4, 0.0, -0.5])))
    r, phi = 0.25 * np.sqrt(rng.uniform(size=16)), rng.uniform(0, 2 * np.pi, 16)
    targets = centre0 + np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-0.05, 0.05, 16)], axis=1)
    tilt = np.radians(25.0)
    axis = jnp.array([-np.sin(tilt), 0.0, np.cos(tilt)], jnp.float32)
    targets = jnp.asarray(targets, jnp.float32)
    one = jax.jit(jax.vmap(lambda c, q0: ur5.ik(q0, c, axis, arm, iters=30), in_axes=(0, None)))
    (qa, ra), (qb, rb) = one(targets, home), one(targets, flipped)
    qa, ra, qb, rb = map(np.asarray, (qa, ra, qb, rb))
    two = (ra < 1e-4) & (rb < 1e-4) & (np.abs(qa - qb).max(axis=1) > 1.0)
    assert two.mean() > 0.75, two.mean()  # the case under test occurs
    near = jax.jit(jax.vmap(lambda c, ref: ur5.ik_nearest(jnp.stack([home, flipped]), ref, c, axis, arm, iters=30)))
    for want in (qa, qb):
        ref = jnp.asarray(want + rng.uniform(-0.2, 0.2, want.shape), jnp.float32)
        got, res = map(np.asarray, near(targets, ref))
        np.testing.assert_allclose(got[two], want[two], atol=1e-5)
        assert (res[two] < 1e-4).all()
    # none converges (2 m out): the least residual is returned, and reported
    far = jnp.asarray(arm.base_pos, jnp.float32) + jnp.array([2.0, 0.0, 0.0])
    q, res = ur5.ik_nearest(jnp.stack([home, flipped]), home, far, axis, arm, iters=30)
    r_each = [float(ur5.ik(s, far, axis, arm, iters=30)[1]) for s in (home, flipped)]
    assert float(res) > 0.5 and abs(float(res) - min(r_each)) < 1e-6


def test_joint_limits_clip():
    q = jnp.full(6, 7.0)
    assert not bool(ur5.within_limits(q))
    q_ik, _ = ur5.ik(jnp.zeros(6), jnp.array([5.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]), iters=50)
    assert bool(ur5.within_limits(q_ik))


def test_servo_tracks_commanded_joint_velocity(model):
    """The velocity servos move the joints at the commanded rates (MuJoCo C; gravity compensated).
    MJX runs the same model inside the catch loop (tests/test_catch.py)."""
    d = mujoco.MjData(model)
    d.qpos[:] = [-0.33, 0.37, -1.91, 3.53, -1.43, 0.0]
    command = np.array([0.5, -0.5, 0.3, -0.4, 0.6, 1.0])
    d.ctrl[:] = command
    for _ in range(120):
        mujoco.mj_step(model, d)
    np.testing.assert_allclose(d.qvel, command, atol=0.02)
    d.ctrl[:] = [0.0, 0.0, 0.0, 0.0, 0.0, 2 * np.pi]  # beyond the 180 deg/s limit: clipped by ctrlrange
    for _ in range(120):
        mujoco.mj_step(model, d)
    np.testing.assert_allclose(d.qvel[5], np.pi, atol=0.02)


def test_kinematics_keep_full_precision_under_a_low_default():
    """FK and IK ask for full-precision products themselves: under a low default matmul precision (a GPU's
    TF32 default reads as such) every dot in their programs still says HIGHEST. On a GPU a TF32 FK puts the
    flange of a base 2.6 m out mm off and the catch scene's home-pose IK fails; this CPU cannot show that
    numerically, so the programs are read."""
    q = jnp.asarray(np.random.default_rng().uniform(-1, 1, 6), jnp.float32)
    centre, axis = jnp.array([0.5, 0.1, 1.2]), jnp.array([0.0, 0.0, 1.0])

    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    for fn in (lambda q: ur5.fk(q, ARM), lambda q: ur5.ik(q, centre, axis, ARM, iters=2)):
        got = dot_precisions(fn, q)
        assert got and all(p == highest for p in got), got
    # the check can fail: a product left at the default does not say HIGHEST
    assert dot_precisions(lambda q: ur5.fk(q, ARM)[:3, :3] @ q[:3], q)[-1] != highest


def test_basket_depth_moves_the_rim_and_the_catch_point():
    """``basket_depth`` (``--basket-depth`` of the catch loop) is what MuJoCo builds: in the compiled model the
    rim's line lies that far above the floor's top face, and a deeper basket moves the catch point out by
    half the change (it stays 4 mm below half way, as it always was)."""
    depths = np.random.default_rng().uniform(0.04, 0.15, 2)
    heights = []
    for depth in depths:
        arm = ur5.ArmConfig(basket_depth=float(depth))
        m = mujoco.MjModel.from_xml_string(ur5.mjcf(arm))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        basket = m.body("basket").id
        rot, origin = d.xmat[basket].reshape(3, 3), d.xpos[basket]  # its z: the opening's direction

        def local_z(world):
            return float((rot.T @ (np.asarray(world) - origin))[2])

        floor = m.geom("basket_floor").id
        floor_top = local_z(d.geom_xpos[floor]) + m.geom_size[floor][1]
        # a rim capsule thicker than 7 mm grows outwards and down: its axis plus that growth is the rim's line
        rim = max(local_z(d.geom_xpos[m.geom(f"basket_rim{k}").id]) for k in range(arm.wall_capsules))
        assert rim + (arm.wall_radius - ur5.INNER_WALL) - floor_top == pytest.approx(depth, abs=1e-6)
        heights.append(local_z(d.site_xpos[m.site("basket_centre").id]) - floor_top)
    assert heights[1] - heights[0] == pytest.approx(0.5 * (depths[1] - depths[0]), abs=1e-6)
    assert heights[0] == pytest.approx(0.5 * depths[0] - 0.004, abs=1e-6)
