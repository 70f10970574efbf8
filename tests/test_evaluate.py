import json
import os
import shutil

import numpy as np

from jaxnae import evaluate, train


def test_evaluate_writes_the_contracted_outputs(synthetic_root, tmp_path):
    ckpts = tmp_path / "checkpoints"
    for model in ("nae", "nae_df"):
        config = train.Config(data=synthetic_root, object="Banana", model=model, out=str(tmp_path / model), epochs=2,
                              width=8, layers=1, splits=1, batch_size=4, eval_every=1000)
        train.run(config, progress=False)
        os.makedirs(ckpts / model, exist_ok=True)
        shutil.copy(tmp_path / model / "best.npz", ckpts / model / "Banana.npz")
    out = tmp_path / "eval"
    summary = evaluate.run(synthetic_root, str(out), evaluate.METHODS, str(ckpts), progress=False)
    on_disk = json.load(open(out / "metrics.json"))
    assert on_disk == summary
    assert set(on_disk) == {"leading_time_s", "leading_time_stay_s"}
    # auto split: only the throw the checkpoints did not train on (the validation split of 12 files)
    for key in on_disk:
        for method in evaluate.METHODS:
            cell = on_disk[key]["Banana"][method]
            assert set(cell) == {"mean", "std", "n"} and cell["n"] == 1
    # Newton on these drag-free-enough synthetic throws is well defined and positive
    assert on_disk["leading_time_s"]["Banana"]["newton"]["mean"] > 0
    files = os.listdir(out / "predictions" / "nae_df" / "Banana")
    assert len(files) == 1
    arrays = np.load(out / "predictions" / "nae_df" / "Banana" / files[0])
    pred = arrays["goal_pred"]
    assert pred.ndim == 2 and pred.shape[1] == 3
    assert np.isnan(pred[:9]).all() and np.isfinite(pred[9:-1]).all()
    assert arrays["goal_cov"].shape == pred.shape + (3,)
    report = (out / "report.md").read_text()
    assert "paper NAE-DF" in report and "jaxnae nae_df" in report
    assert (out / "error_vs_frames_to_goal.png").stat().st_size > 1000
