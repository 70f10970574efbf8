"""benchmarks.catch_compare: the exact tests against brute-force enumeration, and its file pairing."""

import itertools
import json
from fractions import Fraction

import numpy as np
import pytest

from benchmarks import catch_compare
from sims import catch


def fisher_by_enumeration(wins_a, n_a, wins_b, n_b):
    """Every way of dealing the pooled worlds into a group of n_a and one of n_b, counted: the share of
    deals whose A-wins are no more likely than the ones seen (the definition, not the hypergeometric formula)."""
    pooled = [1] * (wins_a + wins_b) + [0] * (n_a + n_b - wins_a - wins_b)
    counts = {}
    for group in itertools.combinations(range(len(pooled)), n_a):
        k = sum(pooled[i] for i in group)
        counts[k] = counts.get(k, 0) + 1
    total = sum(counts.values())
    return float(Fraction(sum(c for c in counts.values() if c <= counts[wins_a]), total))


def mcnemar_by_enumeration(only_a, only_b):
    """Every sign pattern of the discordant worlds: the share at least as uneven as the one seen."""
    m = only_a + only_b
    seen = abs(only_a - m / 2)
    hits = sum(abs(sum(signs) - m / 2) >= seen for signs in itertools.product((0, 1), repeat=m))
    return hits / 2 ** m


def test_fisher_exact_against_enumeration():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    for _ in range(12):
        n_a, n_b = (int(x) for x in rng.integers(1, 8, 2))
        wins_a, wins_b = int(rng.integers(0, n_a + 1)), int(rng.integers(0, n_b + 1))
        assert catch_compare.fisher_exact(wins_a, n_a, wins_b, n_b) == pytest.approx(
            fisher_by_enumeration(wins_a, n_a, wins_b, n_b), rel=1e-12), (wins_a, n_a, wins_b, n_b)
    assert catch_compare.fisher_exact(3, 4, 1, 4) == pytest.approx(34 / 70)  # Fisher's tea tasting
    assert catch_compare.fisher_exact(3, 4, 1, 4) != pytest.approx(catch_compare.fisher_exact(4, 4, 0, 4))
    with pytest.raises(ValueError, match="out of range"):
        catch_compare.fisher_exact(5, 4, 1, 4)


def test_mcnemar_exact_against_enumeration():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    for _ in range(12):
        only_a, only_b = (int(x) for x in rng.integers(0, 9, 2))
        assert catch_compare.mcnemar_exact(only_a, only_b) == pytest.approx(
            mcnemar_by_enumeration(only_a, only_b), rel=1e-12), (only_a, only_b)
    assert catch_compare.mcnemar_exact(1, 9) == pytest.approx(22 / 1024)
    assert catch_compare.mcnemar_exact(5, 5) == 1.0


def test_compare_counts_world_by_world():
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    codes = [catch.SUCCESS, *range(len(catch.CAUSES))]
    a, b = rng.choice(codes, 50), rng.choice(codes, 50)
    got = catch_compare.compare(catch.outcome_names(a), catch.outcome_names(b))
    wa, wb = a == catch.SUCCESS, b == catch.SUCCESS
    assert got["paired"] == {"both": int(np.sum(wa & wb)), "only_a": int(np.sum(wa & ~wb)),
                             "only_b": int(np.sum(wb & ~wa)), "neither": int(np.sum(~wa & ~wb)),
                             "mcnemar_p": catch_compare.mcnemar_exact(int(np.sum(wa & ~wb)), int(np.sum(wb & ~wa)))}
    assert got["unpaired"]["a"] == [int(wa.sum()), 50] and got["unpaired"]["b"] == [int(wb.sum()), 50]
    with pytest.raises(ValueError, match="not the same worlds"):
        catch_compare.compare(["success"], ["success", "late"])


def write_run(path, seed, codes_by_name, **loop):
    """A ``sims.catch --json`` file as its writer lays it out (summarize + seed + loop settings)."""
    path.write_text(json.dumps({name: {**catch.summarize(np.asarray(c)), "complete": True, "seed": seed,
                                       "joint_accel": 10.0, **loop} for name, c in codes_by_name.items()}))
    return path


def test_cli_pairs_files_and_refuses_other_worlds(tmp_path, capsys):
    rng = np.random.default_rng(np.random.SeedSequence().entropy)
    codes = [catch.SUCCESS, *range(len(catch.CAUSES))]
    draws = {k: rng.choice(codes, 16) for k in ("a12", "b12", "a13", "b13")}
    f12 = write_run(tmp_path / "s12.json", 12, {"nae": draws["a12"], "nae_df": draws["b12"]})
    f13a = write_run(tmp_path / "s13a.json", 13, {"nae": draws["a13"]})
    f13b = write_run(tmp_path / "s13b.json", 13, {"nae_df": draws["b13"]})
    out = tmp_path / "cmp.json"
    catch_compare.main(["--a", f"{f12}:nae", f"{f13a}:nae", "--b", f"{f12}:nae_df", f"{f13b}:nae_df",
                        "--json", str(out)])
    got = json.loads(out.read_text())
    want = catch_compare.compare(catch.outcome_names(np.concatenate([draws["a12"], draws["a13"]])),
                                 catch.outcome_names(np.concatenate([draws["b12"], draws["b13"]])))
    assert got["n"] == 32 and got["paired"] == want["paired"] and got["unpaired"] == want["unpaired"]
    assert "McNemar p" in capsys.readouterr().out
    # a run still going (fewer worlds) is refused, or with --prefix compared on the worlds both have
    short = write_run(tmp_path / "short.json", 12, {"nae_df": draws["b12"][:10]})
    with pytest.raises(SystemExit, match="'n'.*--prefix"):
        catch_compare.main(["--a", f"{f12}:nae", "--b", f"{short}:nae_df"])
    catch_compare.main(["--a", f"{f12}:nae", "--b", f"{short}:nae_df", "--prefix", "--json", str(out)])
    want = catch_compare.compare(catch.outcome_names(draws["a12"][:10]), catch.outcome_names(draws["b12"][:10]))
    assert json.loads(out.read_text())["paired"] == want["paired"]
    # other worlds, another loop, a file from before per-world outcomes, a missing entry: refused by name
    other_loop = write_run(tmp_path / "l6.json", 12, {"nae_df": draws["b12"]}, control_latency=6)
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"nae": {"n": 16, "success_rate": 0.5}}))
    deeper = write_run(tmp_path / "d10.json", 12, {"nae_df": draws["b12"]}, basket_depth=0.1)
    for a, b, says in ((f"{f12}:nae", f"{f13b}:nae_df", "'seed'"), (f"{f12}:nae", f"{other_loop}:nae_df",
                       "'control_latency'"), (f"{f12}:nae", f"{deeper}:nae_df", "'basket_depth'"),
                       (f"{old}:nae", f"{f12}:nae_df", "no 'outcomes'"),
                       (f"{f12}:svr", f"{f12}:nae_df", "no entry 'svr'")):
        with pytest.raises(SystemExit, match=says):
            catch_compare.main(["--a", a, "--b", b])
    # one predictor under two baskets on the same worlds, when asked: the settings that differ are written
    catch_compare.main(["--a", f"{f12}:nae_df", "--b", f"{deeper}:nae_df", "--loops-differ", "--json", str(out)])
    got = json.loads(out.read_text())
    assert got["loops_differ"] == {"basket_depth": [0.06, 0.1]} and got["paired"]["only_a"] == 0
    with pytest.raises(SystemExit, match="'seed'"):  # but never other worlds
        catch_compare.main(["--a", f"{f12}:nae", "--b", f"{f13b}:nae_df", "--loops-differ"])
    # a file from before the basket_depth key ran the 6 cm basket: it pairs with one that says 0.06
    same = write_run(tmp_path / "d06.json", 12, {"nae_df": draws["b12"]}, basket_depth=0.06)
    catch_compare.main(["--a", f"{f12}:nae", "--b", f"{same}:nae_df", "--json", str(out)])
    assert json.loads(out.read_text())["n"] == 16
    # and the fixed opening and the stiffer net of before 2026-12-22: not the worlds of today's defaults
    today = {"align": catch.CatchConfig().align, "net_stiffness": catch.CatchConfig().net_stiffness}
    assert today["align"] != 0.0 and today["net_stiffness"] != 1000.0
    before = write_run(tmp_path / "before.json", 12, {"nae_df": draws["b12"]}, align=0.0, net_stiffness=1000.0)
    catch_compare.main(["--a", f"{f12}:nae", "--b", f"{before}:nae_df", "--json", str(out)])
    assert json.loads(out.read_text())["n"] == 16
    for key, value in today.items():
        now = write_run(tmp_path / f"now_{key}.json", 12, {"nae_df": draws["b12"]}, **{key: value})
        with pytest.raises(SystemExit, match=repr(key)):
            catch_compare.main(["--a", f"{f12}:nae", "--b", f"{now}:nae_df"])
