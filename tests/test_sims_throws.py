"""sims.throws: writer -> core loader round trip, cache, determinism, randomisation ranges, bad worlds."""
import glob
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnae import data
from sims import throws

N = 6


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("sim"))
    summary = throws.simulate_to_dir("banana", N, root, seed=0, progress=False)
    return root, summary


def _arrays(root):
    out = []
    for path in sorted(glob.glob(os.path.join(root, "trimmed_Banana_6", "*.npz"))):
        with np.load(path) as z:
            out.append({k: z[k] for k in z.files})
    return out


def test_layout_and_core_loader_round_trip(written):
    root, summary = written
    folder = os.path.join(root, "trimmed_Banana_6")
    names = sorted(os.listdir(folder))
    assert names == sorted([f"trimmed_Banana_{i}.npz" for i in range(N)] + ["_sim.json"])
    assert not glob.glob(os.path.join(folder, ".tmp-*"))
    assert data.available_objects(root) == ["Banana"]
    raws, skipped = data.load_object(root, "Banana")
    assert len(raws) == N and not skipped
    for raw in raws:
        with np.load(raw.path) as z:
            assert sorted(z.files) == ["frame_num", "position", "quaternion", "time_step"]
            assert all(z[k].dtype == np.float32 for k in z.files)
            np.testing.assert_allclose(np.diff(z["frame_num"]), 1.0)
        np.testing.assert_allclose(np.diff(raw.t), 1 / 120, atol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(raw.quaternion, axis=1), 1.0, atol=1e-5)
        # y up: a parabola fit of the height gives about -g (air and noise change it a little)
        acc = 2 * np.polyfit(raw.t, raw.position[:, 1], 2)[0]
        assert -11.5 < acc < -8.0
        assert 0.3 < raw.position[0, 1] < 2.0 and raw.position[:, 1].max() > raw.position[0, 1]
        assert len(raw.t) >= data.MIN_FRAMES
    assert summary["quaternion_order"] == "x,y,z,w"


def test_seed_determinism(written, tmp_path):
    root, _ = written
    again = throws.simulate_to_dir("banana", N, str(tmp_path / "same"), seed=0, progress=False)
    other = throws.simulate_to_dir("banana", N, str(tmp_path / "other"), seed=1, progress=False)
    a, b, c = _arrays(root), _arrays(str(tmp_path / "same")), _arrays(str(tmp_path / "other"))
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.allclose(a[0]["position"][:5], c[0]["position"][:5])
    assert again["worlds_simulated"] == other["worlds_simulated"] == N


def test_ensure_dataset_caches(written):
    root, _ = written
    folder = os.path.join(root, "trimmed_Banana_6")
    stamp = {f: os.path.getmtime(os.path.join(folder, f)) for f in os.listdir(folder)}
    assert throws.ensure_dataset("banana", N, root, seed=0) == root
    assert stamp == {f: os.path.getmtime(os.path.join(folder, f)) for f in os.listdir(folder)}
    os.remove(os.path.join(folder, "trimmed_Banana_3.npz"))  # incomplete -> simulated again
    throws.ensure_dataset("banana", N, root, seed=0)
    assert os.path.exists(os.path.join(folder, "trimmed_Banana_3.npz"))
    with open(os.path.join(folder, "_sim.json")) as f:
        info = json.load(f)
    assert info["seed"] == 0
    # a cache written under another release profile is stale: simulated again
    marker = os.path.join(folder, "_sim.json")
    info["release_profile"]["lateral_centre"] += 0.5
    with open(marker, "w") as f:
        json.dump(info, f)
    throws.ensure_dataset("banana", N, root, seed=0)
    with open(marker) as f:  # rewritten by the new simulation
        assert json.load(f)["release_profile"]["lateral_centre"] == throws.PROFILES["banana"].lateral_centre


@pytest.mark.parametrize("flags", [["--n", "0"], ["--chunk", "0"], ["--drop-prob", "1.5"], ["--wind", "-1"]])
def test_cli_refuses_bad_counts_and_ranges_by_flag(tmp_path, flags, capsys):
    out = tmp_path / "sim"
    with pytest.raises(SystemExit) as exit_info:
        throws.main(["--object", "banana", "--n", "2", "--out", str(out), *flags])
    assert exit_info.value.code == 2 and flags[0] in capsys.readouterr().err
    assert not out.exists()
    for n, chunk in ((0, 8), (2, 0)):  # the library call too (chunk 0 looped forever)
        with pytest.raises(ValueError, match="at least 1"):
            throws.simulate_to_dir("banana", n, str(out), chunk=chunk, progress=False)
    assert not out.exists()


def test_randomisation_stays_in_ranges():
    sim = throws.build("bottle", throws.Ranges(wind=2.0))
    keys = throws.world_keys(5, 0, 4000)
    fields, p = jax.jit(jax.vmap(throws.randomize, in_axes=(0, None, None, None)))(
        keys, sim.model, sim.aero, sim.ranges)
    r = sim.ranges
    m0 = float(sim.model.body_mass[1])
    scale = np.asarray(fields["body_mass"][:, 1]) / m0
    assert scale.min() >= r.mass_scale[0] - 1e-6 and scale.max() <= r.mass_scale[1] + 1e-6
    np.testing.assert_allclose(np.asarray(fields["body_inertia"][:, 1]) / np.asarray(sim.model.body_inertia[1]),
                               np.repeat(scale[:, None], 3, 1), rtol=1e-5)
    off = np.asarray(fields["body_ipos"][:, 1]) - np.asarray(sim.model.body_ipos[1])
    assert np.abs(off).max() <= r.com_offset + 1e-6
    np.testing.assert_allclose(np.asarray(p.com), np.asarray(fields["body_ipos"][:, 1]), atol=1e-7)
    ratio = np.asarray(p.coef) / np.asarray(sim.aero.coef)
    assert ratio.min() >= r.fluid_scale[0] - 1e-6 and ratio.max() <= r.fluid_scale[1] + 1e-6
    rho = np.asarray(p.density)
    assert rho.min() >= r.air_density[0] and rho.max() <= r.air_density[1]
    wind = np.asarray(p.wind)
    assert np.abs(wind[:, :2]).max() <= 2.0 and np.all(wind[:, 2] == 0) and wind[:, :2].std() > 0.5
    # release: mean + chol @ z with |z_i| <= TRUNC, a random direction along +-x; a throw along -x is one
    # along +x turned 180 deg about the vertical through the lateral centre (MuJoCo y = dataset X)
    prof = throws.Profile(*(jnp.asarray(x, jnp.float32) for x in sim.profile))
    rel = jax.jit(jax.vmap(throws.sample_release, in_axes=(0, None)))(keys, prof)
    mean, chol = np.array(sim.profile.mean), np.array(sim.profile.chol)
    bound = throws.TRUNC * np.abs(chol).sum(1) + 1e-4
    sign = np.asarray(rel.sign)
    qpos, qvel = np.asarray(rel.qpos), np.asarray(rel.qvel)
    c = sim.profile.lateral_centre
    vec = np.stack([c + (qpos[:, 1] - c) * sign, qpos[:, 0] * sign, qpos[:, 2], np.asarray(rel.y_end),
                    qvel[:, 1] * sign, qvel[:, 0] * sign, qvel[:, 2]], 1)
    assert np.all(np.abs(vec - mean) <= bound)
    assert 0.45 < np.mean(sign > 0) < 0.55
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:], axis=1), 1.0, atol=1e-5)
    omega = np.linalg.norm(qvel[:, 3:], axis=1)
    lo, sd = sim.profile.omega
    assert omega.max() <= lo + throws.TRUNC * sd + 1e-3


def test_bad_worlds_are_dropped_never_written():
    n, f = 4, 30
    t = np.arange(f) / 120.0
    qpos = np.zeros((n, f, 7), np.float32)
    qpos[..., 3] = 1.0
    qpos[:, :, 0] = 6.0 * t  # along +x at 6 m/s, up at 5 m/s
    qpos[:, :, 2] = 1.0 + 5.0 * t - 4.905 * t**2
    qvel = np.zeros((n, f, 6), np.float32)
    qpos[1, 10, 2] = np.nan
    qvel[2, 20, 4] = 1e4  # explodes
    ok = np.asarray(throws.world_ok(jnp.asarray(qpos), jnp.asarray(qvel)))
    assert ok.tolist() == [True, False, False, True]
    batch = throws.Batch(qpos, qvel, np.full(n, 0.5), ok, np.zeros((n, f, 3)), np.zeros((n, f, 3)),
                         np.ones((n, f), bool))
    good, bad = throws.trajectories(batch)
    assert [i for i, _ in good] == [0, 3] and bad == [1, 2]
    pos = good[0][1]["position"]
    np.testing.assert_allclose(pos[:, 1], qpos[0, :, 2], atol=1e-6)  # dataset y = MuJoCo z
    np.testing.assert_allclose(pos[:, 2], qpos[0, :, 0], atol=1e-6)  # dataset z = MuJoCo x


def test_written_quaternion_is_scalar_last_and_the_body_rotation_in_the_y_up_world():
    """File quaternion, read as the real files are ((x, y, z, w), ``data.rotation_matrices``), against MuJoCo C:
    mju_quat2Mat of the simulated (w, x, y, z) orientation, carried into the y-up world by (X, Y, Z) = (y, z, x)."""
    import mujoco

    n, f = 1, 30
    rng = np.random.default_rng()
    t = np.arange(f) / 120.0
    qpos = np.zeros((n, f, 7))
    qpos[0, :, 0] = 6.0 * t
    qpos[0, :, 2] = 1.0 + 5.0 * t - 4.905 * t**2
    quat = rng.normal(size=(f, 4))
    qpos[0, :, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    batch = throws.Batch(qpos, np.zeros((n, f, 6)), np.full(n, 0.5), np.ones(n, bool), np.zeros((n, f, 3)),
                         np.zeros((n, f, 3)), np.ones((n, f), bool))
    (_, fields), = throws.trajectories(batch)[0]
    got = data.rotation_matrices(fields["quaternion"])
    to_y_up = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    for k in range(len(got)):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, qpos[0, k, 3:7])
        np.testing.assert_allclose(got[k], to_y_up @ mat.reshape(3, 3), atol=1e-5)
    # read in MuJoCo's order instead, the same numbers are other rotations
    wrong = data.rotation_matrices(fields["quaternion"][:, [3, 0, 1, 2]])
    assert np.abs(wrong - got).max() > 0.1


def test_dropped_frames_option():
    n, f = 1, 40
    qpos = np.zeros((n, f, 7), np.float32)
    qpos[..., 3] = 1.0
    qpos[0, :, 2] = 1.0 + np.sin(np.linspace(0, 3, f))
    keep = np.ones((n, f), bool)
    keep[0, [5, 17]] = False
    batch = throws.Batch(qpos, np.zeros((n, f, 6)), np.zeros(n), np.ones(n, bool), np.zeros((n, f, 3)),
                         np.zeros((n, f, 3)), keep)
    (_, fields), = throws.trajectories(batch)[0]
    assert 5 not in fields["frame_num"] and 17 not in fields["frame_num"]
    np.testing.assert_allclose(fields["time_step"], fields["frame_num"] / 120, rtol=1e-6)


def test_integrate_matches_mujoco_with_liquid_rotor():
    """``_integrate`` (free joint + the bottle rotor's ball joint) against mj_integratePos."""
    import mujoco
    sim = throws.build("bottle")
    m = sim.mj_model
    assert m.nq == 11 and m.nv == 9 and throws.build("banana").mj_model.nq == 7
    rng = np.random.default_rng(0)
    qpos = np.concatenate([rng.normal(size=3), rng.normal(size=4), rng.normal(size=4)])
    qpos[3:7] /= np.linalg.norm(qpos[3:7])
    qpos[7:11] /= np.linalg.norm(qpos[7:11])
    qvel = rng.normal(size=9) * 10
    ref = qpos.copy()
    mujoco.mj_integratePos(m, ref, qvel, 0.01)
    got = np.asarray(throws._integrate(jnp.asarray(qpos), jnp.asarray(qvel), 0.01))
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_liquid_rotor_slows_tumbling_and_conserves_angular_momentum():
    """In vacuum the bottle's own tumbling rate falls (its water rotor, at rest at release, takes up angular
    momentum) while the angular momentum of bottle + rotor about the CoM stays (MuJoCo C subtree_angmom)."""
    import mujoco
    sim = throws.build("bottle")
    vac = sim.aero._replace(density=jnp.float32(0.0), viscosity=jnp.float32(0.0))
    qpos0 = jnp.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], jnp.float32)
    qvel0 = jnp.array([6.0, 0.0, 5.0, 15.0, 0.0, 0.0], jnp.float32)  # end over end, 15 rad/s
    qpos, qvel = throws.rollout(sim.model, vac, qpos0, qvel0, 61)
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
    rate = np.linalg.norm(qvel[:, 3:6], axis=1)
    assert rate[0] == pytest.approx(15.0) and rate[-1] < 0.6 * rate[0]
    d = mujoco.MjData(sim.mj_model)
    moms = []
    for f in (0, 30, 60):
        d.qpos[:], d.qvel[:] = qpos[f], qvel[f]
        mujoco.mj_forward(sim.mj_model, d)
        mujoco.mj_subtreeVel(sim.mj_model, d)
        moms.append(d.subtree_angmom[1].copy())
    np.testing.assert_allclose(moms[1], moms[0], atol=1e-3 * np.linalg.norm(moms[0]))
    np.testing.assert_allclose(moms[2], moms[0], atol=1e-3 * np.linalg.norm(moms[0]))


def test_release_profile_turns_the_minus_z_throws_about_the_lateral_centre():
    """Half the throws run along -z from the far side, each a +z throw turned 180 deg about the vertical
    line X = c, Z = 0 (as the banana's throwers stood): the profile recovers c and the +z throws' tight
    lateral start and velocity; without the turn they would spread over both sides (std ~ |x0 - c|)."""
    from sims import fidelity

    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    c, n = rng.uniform(0.5, 1.0), 40
    g = np.array([0.0, -9.81, 0.0])
    x0, vx = rng.normal(0.1, 0.02, n), rng.normal(2.0, 0.1, n)
    trajs = []
    for i in range(n):
        p0 = np.array([x0[i], rng.normal(1.0, 0.05), rng.normal(-2.0, 0.1)])
        v0 = np.array([vx[i], rng.normal(4.5, 0.2), rng.normal(5.5, 0.2)])
        if i % 2:  # turned: X -> 2c - X, Z -> -Z, velocities likewise
            p0, v0 = p0 * [-1, 1, -1] + [2 * c, 0, 0], v0 * [-1, 1, -1]
        t = np.arange(rng.integers(fidelity.FIT_FRAMES + 5, 120)) / 120.0  # the end height varies too
        trajs.append((t, p0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2))
    mean, chol, centre = fidelity.release_profile(trajs)
    std = np.sqrt(np.diag(chol @ chol.T))
    # the centre is estimated as the mean lateral start of all throws: c within the starts' sampling error
    np.testing.assert_allclose(centre, c, atol=0.015)
    np.testing.assert_allclose(mean[0], x0.mean(), atol=0.03)
    np.testing.assert_allclose(mean[4], vx.mean(), atol=1e-6)  # velocities turn exactly
    np.testing.assert_allclose(std[4], vx.std(ddof=1), rtol=1e-4)
    assert std[0] < 0.05 < abs(c - 0.1)  # tight, where the unsigned starts would spread by |c - x0|
