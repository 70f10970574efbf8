"""benchmarks.net_drop: drops into the held basket in MuJoCo C, per net."""

import json

import numpy as np
import pytest

from benchmarks import net_drop


def test_a_softer_net_sags_more_and_a_throw_away_from_the_basket_is_not_kept(tmp_path):
    seed = int(np.random.SeedSequence().entropy % 1000)
    out = tmp_path / "drop.json"
    net_drop.main(["--stiffness", "3000", "200", "--n", "2", "--seed", str(seed), "--json", str(out)])
    got = json.loads(out.read_text())
    stiff, soft = got["rows"]
    assert (stiff["net_stiffness"], soft["net_stiffness"], stiff["net_damping"]) == (3000.0, 200.0, 100.0)
    # the soft net keeps a 6 m/s banana arriving near the axis, which sinks centimetres into the net on impact;
    # the stiff one throws a few back (2026-12-23, seeds 0, 5, ..., 995, two drops each: 15 of 400 not kept
    # at 3000 s^-2, 0 of 400 at 200), so of its two at least one stays (both thrown back: ~0.1% of seeds)
    assert soft["kept"] == 2 and stiff["kept"] >= 1
    assert 0.01 < stiff["impact_penetration_m"]["median"] < 0.08
    # at rest the softer net holds the object deeper (the same drops: the seed names them)
    assert soft["rest_penetration_m"]["median"] > stiff["rest_penetration_m"]["median"] > 0.0
    for bad in (["--stiffness", "350", "nan"], ["--damping", "0"], ["--speed", "inf"], ["--n", "0"]):
        with pytest.raises(SystemExit):
            net_drop.main([*bad, "--json", str(tmp_path / "bad.json")])
    assert not (tmp_path / "bad.json").exists()
    # thrown away from the basket: no contact, not kept
    row = net_drop.net_row("banana", 350.0, 100.0, 1, seed, -6.0, 0.0)
    assert row["kept"] == 0 and row["impact_penetration_m"]["max"] == 0.0
