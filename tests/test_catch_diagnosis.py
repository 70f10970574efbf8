"""benchmarks.catch_diagnosis: the settling measures on hand-made targets (no simulation)."""

import numpy as np

from benchmarks import catch_diagnosis
from sims import catch

HZ = catch.FRAME_HZ


def _targets(rng, frames=60):
    """Two worlds crossing at frame 50: world 0's target wanders then settles at frame 30; world 1's is right
    from frame 10 to 20, off after, never back."""
    cp = rng.normal(size=(2, 3))
    target = np.repeat(cp[:, None], frames, axis=1).copy()
    have = np.ones((2, frames), bool)
    have[:, :5] = False
    off = rng.normal(size=3)
    off *= 0.2 / np.linalg.norm(off)  # 20 cm off: outside a 5 cm tolerance
    target[0, :30] += off
    target[1, :10] += off
    target[1, 20:] += off
    crossing = np.full(2, 50 / HZ + 0.3 / HZ)  # between frames 50 and 51
    # the basket moves along x at 1 m/s from 0.5 m off the crossing point, world 1's from 1 m off
    centre = cp[:, None] + np.array([1.0, 0, 0]) * (np.array([0.5, 1.0])[:, None, None]
                                                    - np.arange(frames)[None, :, None] / HZ)
    return target, have, centre, crossing, cp


def test_settle_and_first_leads_on_hand_made_targets():
    rng = np.random.default_rng()
    target, have, centre, crossing, cp = _targets(rng)
    out = catch_diagnosis.target_settling(target, have, centre, crossing, cp, 0.05, cp[0] + [0.3, 0.4, 7.0])
    np.testing.assert_allclose(out["settle_lead_s"], [crossing[0] - 30 / HZ, 0.0])
    np.testing.assert_allclose(out["first_lead_s"], [crossing[0] - 30 / HZ, crossing[1] - 10 / HZ])
    # 0.3 s before the crossing (frame 14): world 0 still 20 cm off, world 1 right
    np.testing.assert_allclose(out["err_0.3_m"], [0.2, 0.0], atol=1e-12)
    # the basket when world 0's target settled (frame 30), and 0.2 s out (frame 26) in both worlds
    np.testing.assert_allclose(out["gap_at_settle_m"][0], 0.5 - 30 / HZ, atol=1e-12)
    assert np.isnan(out["gap_at_settle_m"][1])
    np.testing.assert_allclose(out["basket_0.2_m"], np.abs([0.5 - 26 / HZ, 1.0 - 26 / HZ]), atol=1e-12)
    # path length: world 0 jumps once by 20 cm, world 1 twice
    np.testing.assert_allclose(out["wander_m"], [0.2, 0.4], atol=1e-12)
    np.testing.assert_allclose(out["distance_m"], [0.5, np.linalg.norm((cp[1] - cp[0])[:2] - [0.3, 0.4])])
    # 0.5 s out is before the episode began (frame -10): NaN, not a number made up
    assert np.isnan(out["err_0.5_m"]).all()


def test_a_throw_that_never_comes_down_gets_no_figures_and_the_groups_split_by_outcome():
    rng = np.random.default_rng()
    target, have, centre, crossing, cp = _targets(rng)
    crossing[1] = np.inf
    out = catch_diagnosis.target_settling(target, have, centre, crossing, cp, 0.05, np.zeros(3))
    assert np.isnan(out["settle_lead_s"][1]) and np.isfinite(out["settle_lead_s"][0])
    groups = catch_diagnosis.group_medians(out, np.array([catch.SUCCESS, catch.CAUSES.index("late")]))
    assert groups["success"]["n"] == 1 and groups["late"]["n"] == 1 and groups["other"]["n"] == 0
    assert groups["success"]["settle_lead_s"] == out["settle_lead_s"][0]
    assert groups["late"]["settle_lead_s"] is None and groups["other"]["wander_m"] is None
