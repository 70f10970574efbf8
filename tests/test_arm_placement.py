"""benchmarks.arm_placement: the joint rates it solves for do translate the basket (FK finite differences)."""
import jax.numpy as jnp
import numpy as np

from benchmarks import arm_placement
from sims import catch, ur5


def test_translation_rates_move_the_catch_point_and_hold_the_opening():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    arm = catch.scene_arm()
    q = jnp.asarray(np.array(catch.HOME_SEED) + rng.uniform(-0.3, 0.3, 6))
    angles = rng.uniform(0, 2 * np.pi, 4)
    dirs = np.stack([np.cos(angles), np.sin(angles), rng.uniform(-0.5, 0.5, 4)], axis=1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dq = np.asarray(arm_placement.translation_rates(q.astype(jnp.float32), arm, dirs))  # (5, 4)
    c0, n0 = (np.asarray(x, np.float64) for x in ur5.basket_pose(q.astype(jnp.float32), arm))
    h = 1e-3  # s: a small step along each solution
    for k in range(4):
        q1 = (q + h * jnp.concatenate([jnp.asarray(dq[:, k]), jnp.zeros(1)])).astype(jnp.float32)
        c1, n1 = (np.asarray(x, np.float64) for x in ur5.basket_pose(q1, arm))
        np.testing.assert_allclose((c1 - c0) / h, dirs[k], atol=2e-2)  # float32 FK, second-order term ~h
        assert np.linalg.norm((n1 - n0) / h) < 2e-2


def test_placement_row_of_the_scene():
    row = arm_placement.placement_row(catch.CatchConfig().base_offset, radii=3, angles=8, directions=4)
    assert row["converged_aim"] == 1.0
    # the basket is never faster than the fastest joint at the arm's full reach (~1 m) allows
    assert 0.0 < row["speed_aim_min"] <= row["speed_aim_p10"] <= row["speed_aim_median"] < np.pi * 1.0
