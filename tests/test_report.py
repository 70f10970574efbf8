import numpy as np

from jaxnae import metrics, report


def _summary(rng):
    """A metrics.json-shaped dict for two objects from random per-throw Leading Times (Gourd has no nae_df)."""
    times = {"Banana": {m: rng.uniform(0.0, 0.4, 20) for m in ("newton", "nae", "nae_df")},
             "Gourd": {m: rng.uniform(0.0, 0.4, 9) for m in ("newton", "nae")}}
    out = {"leading_time_s": {}, "leading_time_ci95_s": {}, "leading_time_paired_s": {}}
    for obj, per in times.items():
        out["leading_time_s"][obj] = {m: metrics.summary(v) for m, v in per.items()}
        out["leading_time_ci95_s"][obj] = {m: metrics.bootstrap_mean_interval(v) for m, v in per.items()}
        out["leading_time_paired_s"][obj] = {f"{a}-{b}": metrics.paired_difference(per[a], per[b])
                                             for a, b in (("nae_df", "nae"), ("nae", "newton")) if a in per}
    return out, times


def test_interval_table_rows_hold_each_mean_its_interval_the_paper_and_the_pairs():
    summary, times = _summary(np.random.default_rng())
    lines = report.interval_table(summary, ["Banana", "Gourd"]).splitlines()
    assert lines[0] == ("| object | throws | newton | paper Newton | nae | paper NAE | nae_df | paper NAE-DF "
                        "| nae_df − nae | nae − newton |")
    banana = lines[2].split(" | ")
    lo, hi = summary["leading_time_ci95_s"]["Banana"]["nae_df"]
    assert banana[1] == "20" and banana[6] == f"{times['Banana']['nae_df'].mean():.3f} [{lo:.3f}, {hi:.3f}]"
    assert banana[5] == "0.25" and banana[7] == "0.30"  # the paper's NAE and NAE-DF on Banana
    d = summary["leading_time_paired_s"]["Banana"]["nae_df-nae"]
    assert banana[8] == (f"{d['mean']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]; "
                         f"{d['better']} / {d['worse']} / {d['equal']}, p {d['sign_test_p']:.2g}")
    gourd = lines[3].split(" | ")
    assert gourd[1] == "9" and gourd[6] == "–" and gourd[8] == "–" and gourd[9].startswith(
        f"{times['Gourd']['nae'].mean() - times['Gourd']['newton'].mean():+.3f} [")
