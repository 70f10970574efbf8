"""sims.catch: the velocity law, the catch loop in MJX (UR5 + basket + thrown banana): oracle catches
succeed, a deliberately wrong predictor fails, with the failure named.

One compiled batch of three worlds serves the loop tests (MJX compiles slowly on CPU): two with the
true future, one with the true future shifted by 25 cm (more than the basket's 10 cm radius)."""
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sims import catch, throws, ur5


def test_releases_that_cannot_reach_the_catch_height_are_redrawn_and_the_others_kept():
    profile = throws.Profile(*(jnp.asarray(x, jnp.float32) for x in throws.PROFILES["banana"]))
    keys = throws.world_keys(int(np.random.SeedSequence().entropy % 2**31), 0, 256)

    def apex(rel):  # drag-free, float64
        z, vz = np.asarray(rel.qpos[:, 2], np.float64), np.asarray(rel.qvel[:, 2], np.float64)
        return z + np.maximum(vz, 0.0) ** 2 / (2 * 9.81)

    first = jax.vmap(lambda k: throws.sample_release(k, profile))(keys)
    height = float(np.quantile(apex(first), 0.3))  # a catch plane that 30% of the first draws never reach
    got = jax.jit(jax.vmap(lambda k: catch.catchable_release(k, profile, height)))(keys)
    low = apex(first) < height
    assert 0.2 < low.mean() < 0.4
    # reference: draw i of a world is sample_release(fold_in(key, i)) (draw 0: the key itself); the first that
    # reaches the height is kept, else the last allowed (a world ends below it with probability ~0.3^8)
    draws = [first] + [jax.vmap(lambda k: throws.sample_release(jax.random.fold_in(k, i), profile))(keys)
                       for i in range(1, catch.RELEASE_DRAWS)]
    reach = np.stack([apex(d) >= height for d in draws])  # [draws, worlds]
    chosen = np.where(reach.any(axis=0), reach.argmax(axis=0), catch.RELEASE_DRAWS - 1)
    for field in ("qpos", "qvel"):
        want = np.stack([np.asarray(getattr(d, field)) for d in draws])[chosen, np.arange(len(chosen))]
        np.testing.assert_allclose(np.asarray(getattr(got, field)), want, rtol=1e-6, atol=1e-6)
    assert (apex(got)[reach.any(axis=0)] >= height - 1e-5).all()
    moved = np.abs(np.asarray(got.qpos)[low] - np.asarray(first.qpos)[low]).max(axis=1)
    assert (moved > 1e-3).all()  # each low draw was replaced
    # with a single draw allowed, nothing is redrawn
    once = jax.vmap(lambda k: catch.catchable_release(k, profile, height, draws=1))(keys)
    np.testing.assert_allclose(np.asarray(once.qvel), np.asarray(first.qvel), rtol=1e-6, atol=1e-6)


def test_a_flight_that_never_comes_down_through_the_catch_height_is_redrawn_and_the_others_kept():
    # an episode of 97 frames (0.8 s, about the median crossing time of a banana throw at 1.49 m): about half
    # of the first releases, as flown with drag, come down through the catch height too late to count
    config = catch.CatchConfig(frames=97)
    scene = catch.build("banana")
    profile = throws.Profile(*(jnp.asarray(x, jnp.float32) for x in scene.profile))
    ranges = throws.Ranges(*(jnp.asarray(x, jnp.float32) for x in scene.ranges))
    arrays = (scene.flight_model, scene.aero, profile, ranges, config)
    worlds = jax.jit(jax.vmap(lambda k, n: catch.make_world(arrays, k, n), in_axes=(0, None)))
    keys = throws.world_keys(int(np.random.SeedSequence().entropy % 2**31), 0, 64)
    first, redrawn = worlds(keys, 1), worlds(keys, catch.FLIGHT_DRAWS)
    hit1, hit = np.isfinite(np.asarray(first.crossing)), np.isfinite(np.asarray(redrawn.crossing))
    assert 0.2 < (~hit1).mean() < 0.8, (~hit1).mean()  # the case under test occurs
    for field in ("qpos0", "qvel0", "truth", "crossing_point", "noise"):  # a release that crossed is kept
        kept, before = np.asarray(getattr(redrawn, field))[hit1], np.asarray(getattr(first, field))[hit1]
        np.testing.assert_array_equal(kept, before)
    moved = np.abs(np.asarray(redrawn.qvel0)[~hit1] - np.asarray(first.qvel0)[~hit1]).max(axis=1)
    assert (moved > 1e-3).all()  # every release that did not cross was drawn again
    # with 4 flights a world stays without a crossing only if all 4 fail (~0.5^3 of the redrawn ones)
    assert hit[~hit1].mean() > 0.6, hit[~hit1].mean()
    # a world that crosses does so within the episode, coming down through the catch height (dataset y up)
    truth = np.asarray(redrawn.truth)
    t_cross = np.asarray(redrawn.crossing)[hit]
    assert (t_cross <= (config.frames - 1) / 120 + 1e-6).all()
    assert (truth[hit, :, 1].max(axis=1) > config.aim_centre[2]).all()
    frame = np.minimum(np.floor(t_cross * 120).astype(int), config.frames - 2)
    y = truth[hit][np.arange(hit.sum()), frame, 1], truth[hit][np.arange(hit.sum()), frame + 1, 1]
    assert (y[0] >= config.aim_centre[2] - 1e-4).all() and (y[1] <= config.aim_centre[2] + 1e-4).all()


def test_velocity_law_against_the_paper_formula():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    d = rng.uniform(0.0, 1.5, 200)
    k, v_max = 12.0, 1.85
    want = (1 - np.exp(-k * d)) / (1 + np.exp(-k * d)) * v_max  # float64 reference, the paper's form
    got = np.asarray(catch.approach_speed(jnp.asarray(d, jnp.float32), k, v_max))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert float(catch.approach_speed(0.0)) == 0.0
    np.testing.assert_allclose(float(catch.approach_speed(10.0)), 1.85, rtol=1e-6)
    # the paper's literal d = |p_cur - p_tar|^2 is the power-2 form
    want2 = (1 - np.exp(-k * d**2)) / (1 + np.exp(-k * d**2)) * v_max
    np.testing.assert_allclose(np.asarray(catch.approach_speed(jnp.asarray(d), k, v_max, 2.0)), want2,
                               rtol=1e-5, atol=1e-6)
    assert not np.allclose(want, want2)


def test_acceleration_limit_ramps_the_leading_axis_linearly_and_keeps_the_direction():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    a, dt = 8.0, catch.FRAME_DT
    for _ in range(20):
        prev, want = rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6)
        # float64 reference: a UR speedj(qd, a) ramp, its leading axis at a rad/s^2, all joints in proportion
        change = want - prev
        frames = int(np.ceil(np.max(np.abs(change)) / (a * dt)))
        ref = [prev + change * min(1.0, (i + 1) / (np.max(np.abs(change)) / (a * dt))) for i in range(frames)]
        cmd, got = jnp.asarray(prev, jnp.float32), []
        for _ in range(frames + 2):
            cmd = catch.limit_acceleration(jnp.asarray(want, jnp.float32), cmd, a * dt)
            got.append(np.asarray(cmd))
        np.testing.assert_allclose(got[:frames], ref, atol=2e-5)
        np.testing.assert_allclose(got[-1], want, atol=1e-6)  # reached, then held
    # a per-joint clip (the wrong rule) would send the second joint as fast as the leading one
    first = np.asarray(catch.limit_acceleration(jnp.array([3.0, 1.0, 0, 0, 0, -1.5]), jnp.zeros(6), a * dt))
    np.testing.assert_allclose(first, np.array([3.0, 1.0, 0, 0, 0, -1.5]) * a * dt / 3.0, rtol=1e-6)
    small = rng.uniform(-0.5, 0.5, 6) * a * dt
    q = jnp.asarray(rng.uniform(-1, 1, 6), jnp.float32)
    assert np.array_equal(np.asarray(catch.limit_acceleration(q + small, q, a * dt)), np.asarray(q + small))
    assert np.array_equal(np.asarray(catch.limit_acceleration(q * 3, q, np.inf)), np.asarray(q * 3))


def test_descending_crossing_on_an_analytic_parabola():
    """The catch plane is crossed on the way down, never on the way up."""
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    p0, v0, h = np.array([0.0, 0.0, 1.0]), np.array([5.0, rng.uniform(-0.5, 0.5), 4.5]), 1.3
    t = np.arange(150) / 120.0
    pts = p0 + v0 * t[:, None] + 0.5 * np.array([0.0, 0.0, -9.81]) * t[:, None] ** 2
    hit, tc, pc, _ = catch._descending_crossing(jnp.asarray(t), jnp.asarray(pts), h)
    t_exact = (v0[2] + np.sqrt(v0[2] ** 2 - 2 * 9.81 * (h - p0[2]))) / 9.81  # the later root
    assert bool(hit)
    np.testing.assert_allclose(float(tc), t_exact, atol=2e-4)
    np.testing.assert_allclose(np.asarray(pc), p0 + v0 * t_exact + [0, 0, -0.5 * 9.81 * t_exact**2], atol=2e-3)
    hit_high, _, _, _ = catch._descending_crossing(jnp.asarray(t), jnp.asarray(pts), 3.0)  # above the apex
    assert not bool(hit_high)


def test_velocity_at_the_crossing_on_an_analytic_parabola():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    p0, v0, h = np.array([0.0, 0.0, 1.0]), np.array([5.0, rng.uniform(-0.5, 0.5), rng.uniform(3.5, 5.0)]), 1.3
    t = np.arange(150) / 120.0
    g = np.array([0.0, 0.0, -9.81])
    pts = p0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2
    _, tc, _, vel = catch._descending_crossing(jnp.asarray(t), jnp.asarray(pts), h)
    # the chord of one 1/120 s segment: within g dt / 2 of the velocity at the crossing
    np.testing.assert_allclose(np.asarray(vel), v0 + g * float(tc), atol=0.5 * 9.81 / 120 + 1e-4)
    assert np.asarray(vel)[2] < -1.0  # on the way down


def _tilt_and_azimuth(u):
    return np.degrees(np.arctan2(np.hypot(u[0], u[1]), u[2])), np.degrees(np.arctan2(u[1], u[0]))


def test_opening_axis_faces_the_arriving_object_within_the_tilt_cap():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    fixed = catch.basket_axis(catch.CatchConfig())
    for _ in range(20):
        heading, descent, speed = rng.uniform(-40, 40), rng.uniform(10, 80), rng.uniform(3, 8)  # deg, deg, m/s
        h, d = np.radians(heading), np.radians(descent)
        v = speed * np.array([np.cos(d) * np.cos(h), np.cos(d) * np.sin(h), -np.sin(d)])
        vj = jnp.asarray(v, jnp.float32)
        # align 0: the fixed opening, whatever the arrival
        np.testing.assert_allclose(np.asarray(catch.opening_axis(catch.CatchConfig(align=0.0), vj)), fixed,
                                   atol=1e-6)
        # align 1: facing the object (-v), unless that leans more than max_tilt from vertical: then the cap,
        # in the object's azimuth
        cap = rng.uniform(30, 70)
        got = np.asarray(catch.opening_axis(catch.CatchConfig(align=1.0, max_tilt=float(np.radians(cap))), vj))
        np.testing.assert_allclose(np.linalg.norm(got), 1.0, atol=1e-6)
        tilt, az = _tilt_and_azimuth(got)
        want_tilt = 90.0 - descent  # -v leans (90 - descent) from vertical, towards the thrower
        np.testing.assert_allclose(tilt, min(want_tilt, cap), atol=1e-3)
        np.testing.assert_allclose(az, heading + 180.0 if heading < 0 else heading - 180.0, atol=1e-3)
        if want_tilt < cap:
            np.testing.assert_allclose(got, -v / speed, atol=1e-6)
        # align 1/2: in between (a normalised blend of the two unit vectors, before any cap)
        half = np.asarray(catch.opening_axis(catch.CatchConfig(align=0.5, max_tilt=np.pi / 2), vj))
        want = fixed - v / speed
        np.testing.assert_allclose(half, want / np.linalg.norm(want), atol=1e-6)


def test_follow_point_moves_past_the_target_along_the_horizontal_arrival():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    for _ in range(20):
        follow, lead = rng.uniform(0.02, 0.3), rng.uniform(0.0, 0.05)
        config = catch.CatchConfig(follow=follow, follow_lead=lead)
        target, v = rng.normal(size=3), rng.normal(size=3) * 4.0
        t_hit = rng.uniform(0.5, 1.0)
        args = (jnp.asarray(target, jnp.float32), jnp.float32(t_hit), jnp.asarray(v, jnp.float32))
        before = np.asarray(catch.follow_point(config, *args, jnp.float32(t_hit - lead - 0.02)))
        after = np.asarray(catch.follow_point(config, *args, jnp.float32(t_hit - lead + 0.01)))
        np.testing.assert_allclose(before, target, atol=1e-6)  # still the interception point
        h = np.array([v[0], v[1], 0.0])
        np.testing.assert_allclose(after, target + follow * h / np.linalg.norm(h), atol=1e-5)
        assert abs(after[2] - target[2]) < 1e-6  # the shift is horizontal: the basket stays at the catch height
    # a vertical arrival has no direction to follow: the point stays
    still = catch.follow_point(catch.CatchConfig(follow=0.2), jnp.zeros(3), jnp.float32(0.5),
                               jnp.array([0.0, 0.0, -5.0]), jnp.float32(1.0))
    np.testing.assert_allclose(np.asarray(still), 0.0, atol=1e-7)


class _Seen(NamedTuple):
    """What a recording predictor was given, in order: the loop's own account of its inputs."""

    rotation: jax.Array  # (F, 3, 3) orientations
    t: jax.Array  # (F,) s, stamps
    count: jax.Array  # () frames given


def _recording_oracle(config: catch.CatchConfig) -> catch.Predictor:
    """The oracle (``catch.predictor("oracle")``), also recording every frame the loop gives it."""
    oracle = catch.predictor("oracle", config.horizon)
    frames = config.frames

    def init(params, world):
        return oracle.init(params, world), _Seen(jnp.zeros((frames, 3, 3)), jnp.zeros(frames), jnp.zeros((), jnp.int32))

    def step(params, state, t, position, rotation):
        inner, seen = state
        inner, times, points, valid = oracle.step(params, inner, t, position, rotation)
        seen = _Seen(seen.rotation.at[seen.count].set(rotation), seen.t.at[seen.count].set(t), seen.count + 1)
        return (inner, seen), times, points, valid

    return catch.Predictor("oracle", oracle.params, init, step)


@pytest.fixture(scope="module")
def three_catches():
    """Three oracle catches (one a deliberately wrong oracle), one compile of the whole loop for the tests
    below: (scene, Record, World, outcomes, what the predictor was given)."""
    config = catch.CatchConfig()  # the full 1.5 s: a slow, high throw may not come down within a shorter episode
    scene = catch.build("banana", config)
    run = catch.make_runner(scene, _recording_oracle(config), per_world=True, final_state=True)
    offsets = jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.25, 0.0, 0.0]])  # dataset frame: 25 cm in X
    # fixed throws: even the oracle loses a few percent of random throws (bounced out of the net), so 2 of 2
    # random throws made this test fail now and then; the success rate itself is the benchmark's (sims.catch)
    keys = throws.world_keys(0, 0, 3)
    rec, worlds, (_, seen) = run(keys, offsets)
    return scene, rec, worlds, catch.classify(rec, worlds, config, scene.arm), seen


def test_oracle_catches_and_wrong_predictor_misses(three_catches):
    scene, rec, worlds, outcome, _ = three_catches
    assert np.all(np.isfinite(np.asarray(rec.obj_pos)))
    assert list(outcome[:2]) == [catch.SUCCESS, catch.SUCCESS], outcome
    assert outcome[2] != catch.SUCCESS and catch.CAUSES[outcome[2]] in ("missed", "unreachable"), outcome
    # the caught object sits in the basket, at rest, when the episode ends
    end = np.asarray(rec.obj_pos)[:2, -1] - np.asarray(rec.centre)[:2, -1]
    assert np.all(np.linalg.norm(end, axis=-1) < scene.arm.basket_radius)
    summary = catch.summarize(outcome)
    assert summary["n"] == 3 and abs(summary["success_rate"] - 2 / 3) < 1e-9
    assert sum(summary["failures"].values()) == 1


def test_aimed_throws_come_down_in_the_aim_disc(three_catches):
    scene, rec, worlds, _, _ = three_catches
    cp = np.asarray(worlds.crossing_point)
    assert np.all(np.isfinite(np.asarray(worlds.crossing)))
    r = np.linalg.norm(cp[:, :2] - np.asarray(scene.config.aim_centre[:2]), axis=-1)
    assert np.all(r <= scene.config.aim_radius + 1e-4)
    # the truth the oracle reads is the catch world's own flight until the object reaches the basket
    truth_mj = np.asarray(worlds.truth) @ catch.C_DATA
    obj = np.asarray(rec.obj_pos)
    f = int(np.min(np.asarray(worlds.crossing)) * 120) - 20
    np.testing.assert_allclose(obj[:, : f - 1], truth_mj[:, 1:f], atol=2e-4)


def test_wilson_interval():
    lo, hi = catch.wilson(83, 100)
    assert lo < 0.83 < hi and 0.74 < lo < 0.76 and 0.89 < hi < 0.90  # standard Wilson values 0.7437, 0.8943
    assert catch.wilson(0, 0) == (0.0, 1.0)


def test_video_renders_recorded_frames(tmp_path):
    """render_video writes one mp4 frame per kept record frame (MuJoCo C renderer; skipped without GL)."""
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    import mujoco

    scene = catch.build("banana")
    try:
        mujoco.Renderer(scene.mj_model, 48, 64).close()
    except Exception as exc:  # no OpenGL context on this machine
        pytest.skip(f"no OpenGL context: {exc}")
    frames = 6
    qpos = np.zeros((2, frames, scene.mj_model.nq))
    qpos[..., :3] = np.asarray(scene.config.aim_centre) + [[[-0.5, 0.0, 0.5]]]
    qpos[..., 3] = 1.0
    qpos[..., 7:] = scene.q_home
    zeros = np.zeros((2, frames, 3))
    rec = catch.Record(zeros, zeros, zeros, zeros, zeros, np.zeros((2, frames), bool), np.zeros((2, frames), bool), qpos)
    path = str(tmp_path / "two.mp4")
    catch.render_video(scene, rec, ["a", "b"], path, width=64, height=48, every=2)
    with imageio.get_reader(path) as reader:
        images = [im for im in reader]
    assert len(images) == 2 * frames // 2
    assert images[0].shape[:2] == (48, 64) and images[0].std() > 0  # something was drawn


@pytest.mark.parametrize("name", ["svr", "ekf"])
def test_fitted_predictor_streams_like_the_offline_baseline(name):
    """The loop's svr/ekf predictor, fed one noisy frame at a time, looks ahead to where the module's offline
    batch function (``jaxnae.svr`` / ``jaxnae.ekf`` ``goal_predictions``) puts the goal of a throw cut at
    several lengths, with one RK4 step per frame and with its default 8 (to float32 tolerance)."""
    from jaxnae import ekf, flight, svr

    module = {"svr": svr, "ekf": ekf}[name]
    horizon, n = 40, 80
    pred = catch.predictor(name, horizon)
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    t = np.arange(n) / 120.0
    v0 = np.array([rng.uniform(-0.3, 0.3), rng.uniform(3.0, 4.0), rng.uniform(4.0, 5.5)])
    pos = np.array([1.5, 1.2, -2.0]) + v0 * t[:, None] + 0.5 * catch.GRAVITY_DATA * t[:, None] ** 2
    pos = (pos + rng.normal(0.0, 1e-3, pos.shape)).astype(np.float32)
    t32 = jnp.asarray(t, jnp.float32)

    def stream(state, frame):
        state, times, points, valid = pred.step(pred.params, state, *frame)
        return state, (times, points, valid)

    still = jnp.broadcast_to(jnp.eye(3), (n, 3, 3))  # orientation: these predictors do not read it
    _, (times, points, valid) = jax.jit(lambda f: jax.lax.scan(stream, pred.init(pred.params, None), f))(
        (t32, jnp.asarray(pos), still))
    times, points = np.asarray(times), np.asarray(points)
    assert points.shape == (n, horizon, 3) and np.all(np.asarray(valid)) and np.all(np.isfinite(points))
    np.testing.assert_allclose(times, t[:, None] + np.arange(1, horizon + 1) / 120.0, atol=1e-5)
    lengths = jnp.array([n, n - 13, n - 31])
    masks = (jnp.arange(n)[None] < lengths[:, None]).astype(jnp.float32)
    # float tolerance: the EKF agrees to ~1e-6 m; the SVR's RBF sum over ~1000 support vectors (dual
    # coefficients up to C = 3 m/s^2) is summed in another order by the batch and the stream (3e-5 m measured).
    # The RK4 step length (1 frame here, 8 offline) moves the goal by < 1e-6 m on these flights.
    tol = {"svr": 1e-4, "ekf": 1e-5}[name]
    for fps in (1, flight.FRAMES_PER_STEP):
        goal = jax.jit(jax.vmap(lambda m, L: module.goal_predictions(pred.params, t32, jnp.asarray(pos), m, L,
                                                                     frames_per_step=fps)))(masks, lengths)
        compared = 0
        for row, length in zip(np.asarray(goal), np.asarray(lengths), strict=True):
            for k in range(9, length - 1):
                j = length - 2 - k  # look-ahead row at the goal's time t[length - 1]
                if j < horizon:
                    np.testing.assert_allclose(points[k, j], row[k], atol=tol, err_msg=f"{name} k={k} L={length}")
                    compared += 1
        assert compared > 60


def test_classify_names_success_and_a_diverged_world():
    """Synthetic records: a world at rest in the cup is a success; the same world with one non-finite frame is
    'diverged' (counted, not raised); one that left the cup is 'bounced_out'."""
    from types import SimpleNamespace

    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    arm = ur5.ArmConfig()
    n, frames = 3, 20
    centre = np.broadcast_to(rng.uniform(-1, 1, 3), (n, frames, 3)).copy()
    axis = np.broadcast_to([0.0, 0.0, 1.0], (n, frames, 3)).copy()
    obj = centre + [0.0, 0.0, 0.01]  # in the cup
    obj[1, 7, 2] = np.nan
    obj[2, -1] += [0.0, 0.0, 0.5]  # out of the cup at the end, in it before
    zeros = np.zeros((n, frames, 3))
    rec = catch.Record(obj, zeros, centre, axis, centre, np.ones((n, frames), bool), np.ones((n, frames), bool),
                       np.zeros((n, frames, 13)))
    world = SimpleNamespace(crossing=np.full(n, 0.05), crossing_point=centre[:, -1])
    out = catch.classify(rec, world, catch.CatchConfig(), arm)
    assert [catch.CAUSES[o] if o != catch.SUCCESS else "success" for o in out] == ["success", "diverged",
                                                                                   "bounced_out"]
    assert catch.summarize(out)["failures"]["diverged"] == 1
    assert catch.summarize(out)["outcomes"] == ["success", "diverged", "bounced_out"]


def test_cli_keeps_the_part_of_a_run_that_was_stopped(tmp_path, monkeypatch):
    """``main`` rewrites its JSON after every chunk: a run stopped after two chunks leaves those worlds counted,
    marked incomplete, and the entries of other predictors already in the file untouched."""
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    chunks = [rng.choice([catch.SUCCESS, *range(len(catch.CAUSES))], 8) for _ in range(3)]
    out = tmp_path / "catch.json"
    out.write_text('{"oracle": {"n": 1}}')

    seen = {}

    def stopped_after_two_chunks(*args, on_chunk=None, config=None, **kwargs):
        seen["config"] = config
        on_chunk(chunks[0])
        on_chunk(np.concatenate(chunks[:2]))
        raise KeyboardInterrupt  # as a time box would stop it

    monkeypatch.setattr(catch, "catch_rate", stopped_after_two_chunks)
    with pytest.raises(KeyboardInterrupt):
        catch.main(["--object", "banana", "--predictor", "newton", "--n", "24", "--chunk", "8", "--json", str(out),
                    "--align", "0.5", "--max-tilt-deg", "30", "--follow", "0.12", "--follow-lead", "0.03",
                    "--joint-accel", "6", "--control-latency", "4", "--perception-latency", "2",
                    "--basket-depth", "0.09", "--net-stiffness", "700", "--net-damping", "160",
                    "--net-friction", "1.3"])
    got = json.loads(out.read_text())
    # the pose and motion rules reach the loop's config and are kept with the rates
    assert seen["config"].align == 0.5 and seen["config"].max_tilt == pytest.approx(np.radians(30.0))
    assert seen["config"].follow == 0.12 and seen["config"].follow_lead == 0.03
    assert got["newton"]["align"] == 0.5 and got["newton"]["max_tilt_deg"] == 30.0
    assert got["newton"]["follow"] == 0.12 and got["newton"]["follow_lead"] == 0.03
    # and so do the robot's limits
    assert (seen["config"].joint_accel, seen["config"].control_latency, seen["config"].perception_latency) == (
        6.0, 4, 2)
    assert (got["newton"]["joint_accel"], got["newton"]["control_latency"], got["newton"]["law_power"]) == (
        6.0, 4, 1.0)
    # and the basket's depth, which reaches the scene's arm
    assert seen["config"].basket_depth == 0.09 and got["newton"]["basket_depth"] == 0.09
    assert catch.scene_arm(seen["config"]).basket_depth == 0.09
    # and the net's contact, which reaches the compiled model's basket geoms (and nothing else of theirs)
    assert (got["newton"]["net_stiffness"], got["newton"]["net_damping"], got["newton"]["net_friction"]) == (
        700.0, 160.0, 1.3)
    arm = catch.scene_arm(seen["config"])
    m = mujoco.MjModel.from_xml_string(catch.scene_mjcf("banana", arm))
    net = [g for g in range(m.ngeom) if m.geom(g).name.startswith("basket")]
    assert len(net) > 2 * arm.wall_capsules
    np.testing.assert_allclose(m.geom_solref[net], np.tile([-700.0, -160.0], (len(net), 1)))
    np.testing.assert_allclose(m.geom_friction[net], np.tile([1.3, *ur5.ArmConfig().net_friction[1:]], (len(net), 1)))
    for bad in (["--basket-depth", "0.01"], ["--net-damping", "0"], ["--net-stiffness", "nan"],
                ["--net-friction", "-1"], ["--align", "1.5"], ["--follow", "-0.1"],
                ["--follow", "0.1", "--follow-lead", "2"],
                ["--joint-accel", "0"], ["--control-latency", "-1"], ["--chunk", "0"], ["--n", "0"]):
        with pytest.raises(SystemExit):
            catch.main(["--object", "banana", "--n", "1", "--json", str(tmp_path / "x.json"), *bad])
    done = np.concatenate(chunks[:2])
    assert got["oracle"] == {"n": 1}
    assert got["newton"]["complete"] is False and got["newton"]["n"] == 16
    assert got["newton"]["success_rate"] == pytest.approx(np.mean(done == catch.SUCCESS))
    # world by world, in world order, with the seed that names the worlds (benchmarks.catch_compare pairs them)
    assert got["newton"]["seed"] == 0
    assert got["newton"]["outcomes"] == ["success" if o == catch.SUCCESS else catch.CAUSES[o] for o in done]
    assert sum(got["newton"]["failures"].values()) == 16 - np.sum(done == catch.SUCCESS)
    assert not list(tmp_path.glob(".tmp-*"))  # the atomic write left no temporary file


def test_mocap_rotation_against_the_dataset_writer():
    """``mocap_rotation`` (jax matrices) == the orientation ``sims.throws`` writes to its files (numpy
    quaternions, MuJoCo C's frame quaternion), noise included, for random orientations and noise; the noise
    turned the other way (or in the world frame) does not match."""
    from jaxnae import data

    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    quat = rng.normal(size=(16, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    noise = rng.normal(scale=0.2, size=(16, 3))
    qpos = np.concatenate([rng.normal(size=(16, 3)), quat], 1)
    _, q_data = throws.to_dataset(qpos)
    reference = data.rotation_matrices(throws._quat_mul(q_data, throws._rotvec_quat(noise))[:, [1, 2, 3, 0]])
    with jax.enable_x64(True):
        got, wrong = (np.asarray(jax.vmap(catch.mocap_rotation)(jnp.asarray(quat), jnp.asarray(n)))
                      for n in (noise, -noise))
        zero = np.asarray(catch.mocap_rotation(jnp.asarray(quat[0]), jnp.zeros(3, jnp.float64)))
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, reference, atol=1e-12)
    assert np.min(np.max(np.abs(wrong - reference), axis=(1, 2))) > 1e-3
    noise_free = data.rotation_matrices(q_data[:, [1, 2, 3, 0]])
    world_noise = data.rotation_matrices(throws._rotvec_quat(noise)[:, [1, 2, 3, 0]]) @ noise_free
    assert np.min(np.max(np.abs(world_noise - reference), axis=(1, 2))) > 1e-3
    np.testing.assert_allclose(zero, noise_free[0], atol=1e-12)


def test_the_loop_gives_the_predictor_the_mocap_orientation_after_the_perception_latency(three_catches):
    """The recording oracle in the real loop (the fixture's) was given, in order, frame j's stamp and the
    orientation of the object after j frames of physics, with frame j's rotation noise, one perception
    latency later: every frame of the episode but the last latency's."""
    from jaxnae import data

    scene, rec, worlds, _, seen = three_catches
    config = scene.config
    ranges = throws.Ranges(*(jnp.asarray(x, jnp.float32) for x in scene.ranges))
    frames = config.frames - config.perception_latency
    for i in range(len(seen.count)):
        assert int(seen.count[i]) == frames
        noise = np.asarray(worlds.rot_noise[i, :frames], np.float64)
        assert float(np.std(noise)) > 0.1 * float(ranges.quat_noise)
        qpos = np.concatenate([np.asarray(worlds.qpos0[i])[None], np.asarray(rec.qpos[i, :frames - 1, :7])])
        _, q_data = throws.to_dataset(qpos.astype(np.float64))
        reference = data.rotation_matrices(throws._quat_mul(q_data, throws._rotvec_quat(noise))[:, [1, 2, 3, 0]])
        np.testing.assert_allclose(np.asarray(seen.rotation[i, :frames]), reference, atol=1e-5)
        np.testing.assert_allclose(np.asarray(seen.t[i, :frames]), np.arange(frames) / catch.FRAME_HZ, atol=1e-6)
        assert np.max(np.abs(reference[1:] - reference[:-1])) > 1e-3  # it tumbles: a frame off would not match


def test_learned_predictors_refuse_a_checkpoint_of_another_kind():
    import os

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    with pytest.raises(ValueError, match="orientation"):
        catch.predictor("nae", checkpoint=os.path.join(root, "nae_orientation", "Banana.npz"))
    with pytest.raises(ValueError, match="orientation"):
        catch.predictor("nae_orientation", checkpoint=os.path.join(root, "nae", "Banana.npz"))
    pred = catch.predictor("nae_orientation")
    assert pred.params[1].model.orientation_input
