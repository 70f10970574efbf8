"""Training speed: throws per second through a training step, and time to reach a validation Leading Time.

    python -m benchmarks.train_throughput --data DIR --object Banana --json OUT.json [--torch] [--stacked 1 4 8]
        [--unroll 1 8]
        [--time-to-lt 0.25 [--max-epochs 200] [--fine-tune-epochs 40]]

Rows of OUT.json (``{"machine": …, "date": …, "rows": [...]}``):
- ``{"impl": "jaxnae", "model": "nae"|"nae_df", "device", "batch", "seeds", "throws_per_s", "epoch_s",
  "compile_s"}``: median over ``--epochs`` timed epochs after one warm-up epoch (which includes compilation);
  ``seeds`` runs stacked in one program (``--stacked``, the trainer's ``--seeds``), ``throws_per_s`` counting
  every seed's throws; ``unroll``, the trainer's ``--unroll`` (frames per scan iteration), one row per value of
  ``--unroll`` (and per count of ``--stacked``), side by side in the run;
- ``{"impl": "torch", …}`` with ``--torch`` where PyTorch is installed: the same architecture (FC+tanh encoder,
  2 × 128 LSTM, FC decoder), the same teacher-forced pass plus ``splits`` free-running rollouts to the end of
  each throw, MSE, Adam, run eagerly the way a PyTorch training loop runs;
- with ``--time-to-lt T``: ``{"impl": "jaxnae", "kind": "time_to_lt", "target_s": T, "reached_s": wall seconds
  or null, "wall_s", "epochs", "stage_epochs", "val_leading_time_s" (the last evaluation),
  "best_val_leading_time_s", "best_val_leading_time_stay_s", "best_epoch"}`` from a full training run
  (``--max-epochs``, evaluated every ``train.Config.eval_every`` epochs; then, with ``--fine-tune-epochs F`` and
  the target not reached, a fine-tune of its best checkpoint, see :func:`time_to_lt`) that stops once
  validation Leading Time ≥ T.
A markdown table is written next to the JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import tempfile
import time

import jax
import numpy as np

from jaxnae import atomic, checkpoint, data, train


def _machine() -> dict:
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)), "cpus": os.cpu_count(),
            "host": platform.processor() or platform.machine(), "jax": jax.__version__}


def jax_rows(config: train.Config, epochs: int, seeds: int = 1) -> list:
    train_ds, _, _ = train.load_training_data(config)
    prepared = train.prepare(train_ds.trajectories)
    n = int(prepared.inputs.shape[0])
    init, epoch = train.make_train(config, prepared, stacked=seeds > 1)
    state = (train.stack_states([init(jax.random.PRNGKey(s)) for s in range(seeds)]) if seeds > 1
             else init(jax.random.PRNGKey(0)))
    start = time.perf_counter()
    state, _ = epoch(state)
    jax.block_until_ready(state.params)
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(epochs):
        start = time.perf_counter()
        state, _ = epoch(state)
        jax.block_until_ready(state.params)
        times.append(time.perf_counter() - start)
    per_epoch = statistics.median(times)
    used = train.steps_per_epoch(config, n) * min(config.batch_size, n)
    return [{"impl": "jaxnae", "model": config.model, "device": jax.devices()[0].platform, "batch": config.batch_size,
             "seeds": seeds, "unroll": config.unroll, "throws_per_s": seeds * used / per_epoch, "epoch_s": per_epoch,
             "compile_s": compile_s, "n_train": n}]


def torch_rows(config: train.Config, epochs: int) -> list:
    import torch

    train_ds, _, _ = train.load_training_data(config)
    prepared = train.prepare(train_ds.trajectories)
    inputs = torch.tensor(np.asarray(prepared.inputs))
    targets = torch.tensor(np.asarray(prepared.targets))
    dts = torch.tensor(np.asarray(prepared.dts))
    length = np.asarray(prepared.length)
    n, steps, _ = inputs.shape
    width = config.width

    class NAE(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.enc = torch.nn.Linear(9, width)
            self.lstm = torch.nn.LSTM(width, width, config.layers, batch_first=True)
            self.dec = torch.nn.Linear(width, 9)

        def step(self, emb, hc, state, dt):
            out, hc = self.lstm(emb[:, None], hc)
            h = out[:, 0]
            acc = self.dec(h)[:, 6:9]
            p, v = state[:, :3], state[:, 3:6]
            nxt = torch.cat([p + v * dt[:, None] + 0.5 * acc * dt[:, None] ** 2, v + acc * dt[:, None], acc], 1)
            return h, hc, nxt

    model = NAE()
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    rng = np.random.default_rng(0)
    batch = min(config.batch_size, n)

    def one_epoch():
        order = rng.permutation(n)
        for b in range(n // batch):
            idx = order[b * batch:(b + 1) * batch]
            x, y, dt = inputs[idx], targets[idx], dts[idx]
            emb = torch.tanh(model.enc(x))
            hc, carries, forced = None, [], []
            for t in range(steps - 1):  # teacher forcing, keeping every carry to start rollouts from
                h, hc, nxt = model.step(emb[:, t], hc, x[:, t], dt[:, t])
                carries.append((h, hc, nxt))
                forced.append(nxt)
            loss = ((torch.stack(forced, 1) - y[:, 1:]) ** 2).mean()
            for _ in range(config.splits):
                k = int(rng.integers(9, max(10, int(length[idx].min()) - 2)))
                h, hc, state = carries[k]
                rollout = []
                for t in range(k + 1, steps - 1):  # free running: the LSTM's own output is its next input
                    h, hc, state = model.step(h, hc, state, dt[:, t])
                    rollout.append(state)
                loss = loss + ((torch.stack(rollout, 1) - y[:, k + 2:]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

    start = time.perf_counter()
    one_epoch()
    warm = time.perf_counter() - start
    times = []
    for _ in range(epochs):
        start = time.perf_counter()
        one_epoch()
        times.append(time.perf_counter() - start)
    per_epoch = statistics.median(times)
    used = (n // batch) * batch
    return [{"impl": "torch", "model": "nae", "device": "cpu", "batch": batch, "throws_per_s": used / per_epoch,
             "epoch_s": per_epoch, "compile_s": warm, "n_train": n, "torch_threads": torch.get_num_threads()}]


FINE_TUNE = {"lr": 3e-4, "warmup_epochs": 2, "eval_every": 5}  # how the shipped files were fine-tuned


def time_to_lt(config: train.Config, target: float, fine_tune_epochs: int = 0) -> dict:
    """Train from scratch, evaluating every ``eval_every`` epochs, until validation Leading Time ≥ ``target``.

    With ``fine_tune_epochs`` > 0, a run that ends short of the target is followed by a fine-tune from its best
    checkpoint for that many epochs (``FINE_TUNE``: the second stage of the shipped files' recipe), which stops
    at the target too. The wall time counts everything a user waits for: loading, compiling, training and the
    evaluations, of both stages. ``epochs`` and ``best_epoch`` count the epochs of both stages.
    """
    with tempfile.TemporaryDirectory() as out:
        stages = [config._replace(out=os.path.join(out, "scratch"))]
        if fine_tune_epochs > 0:
            stages.append(config._replace(out=os.path.join(out, "fine_tune"), epochs=fine_tune_epochs,
                                          init_from=os.path.join(stages[0].out, "best.npz"), **FINE_TUNE))
        start = time.perf_counter()
        best, stage_epochs = {"val_leading_time_s": -1.0}, []
        for stage in stages:
            row = train.run(stage, progress=False, target_lt_s=target)
            found = checkpoint.read_meta(os.path.join(stage.out, "best.npz"))["validation"]
            if found["val_leading_time_s"] > best["val_leading_time_s"]:
                best = {**found, "epoch": sum(stage_epochs) + found["epoch"]}
            stage_epochs.append(row.get("epoch", 0))
            if row.get("val_leading_time_s", -1.0) >= target:
                break
        elapsed = time.perf_counter() - start
    reached = row.get("val_leading_time_s", -1.0) >= target
    return {"impl": "jaxnae", "kind": "time_to_lt", "model": config.model, "device": jax.devices()[0].platform,
            "target_s": target, "reached_s": elapsed if reached else None, "wall_s": elapsed,
            "epochs": sum(stage_epochs), "stage_epochs": stage_epochs, "val_leading_time_s": row.get("val_leading_time_s"),
            "best_val_leading_time_s": best["val_leading_time_s"],
            "best_val_leading_time_stay_s": best["val_leading_time_stay_s"], "best_epoch": best["epoch"]}


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [f"Machine: {m['device']} ({m['platform']}, {m['cpus']} CPUs, jax {m['jax']}), {result['date']}.", "",
             "| impl | model | device | batch | seeds stacked | unroll | throws/s | epoch (s) | first epoch incl. compile (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if r.get("kind") == "time_to_lt":
            continue
        lines.append(f"| {r['impl']} | {r['model']} | {r['device']} | {r['batch']} | {r.get('seeds', 1)} | "
                     f"{r.get('unroll', '-')} | "
                     f"{r['throws_per_s']:.1f} | "
                     f"{r['epoch_s']:.2f} | {r['compile_s']:.1f} |")
    for r in result["rows"]:
        if r.get("kind") == "time_to_lt":
            reached = "not reached" if r["reached_s"] is None else f"{r['reached_s']:.0f} s"
            parts = r.get("stage_epochs", [])
            stages = f" ({parts[0]} from scratch + {parts[1]} fine-tuning)" if len(parts) > 1 else ""
            best = (f"; best {r['best_val_leading_time_s']:.3f} s (stay {r['best_val_leading_time_stay_s']:.3f} s) "
                    f"at epoch {r['best_epoch']}, {r['wall_s']:.0f} s in all" if "best_epoch" in r else "")
            lines.append(f"\nTime to validation Leading Time >= {r['target_s']} s ({r['model']}, {r['device']}): "
                         f"{reached} after {r['epochs']} epochs{stages} (last {r['val_leading_time_s']:.3f} s{best}).")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_throughput", description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset root (trimmed_<Object>_<N> folders)")
    p.add_argument("--object", default="Banana", choices=data.OBJECTS)
    p.add_argument("--json", required=True)
    p.add_argument("--models", nargs="+", default=["nae", "nae_df"])
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--epochs", type=int, default=3, help="timed epochs per model")
    p.add_argument("--torch", action="store_true", help="also time the PyTorch version (needs torch)")
    p.add_argument("--stacked", type=int, nargs="+", default=[1],
                   help="time each model with this many seeds stacked in one program (the trainer's --seeds)")
    p.add_argument("--unroll", type=int, nargs="+", default=[1],
                   help="the trainer's --unroll (frames per scan iteration): one row per value")
    p.add_argument("--time-to-lt", type=float, default=0.0, help="also train NAE until this validation LT (s)")
    p.add_argument("--max-epochs", type=int, default=200, help="epoch budget (schedule length) for --time-to-lt")
    p.add_argument("--fine-tune-epochs", type=int, default=0,
                   help="--time-to-lt: if the target is not reached, fine-tune the best checkpoint this many epochs")
    args = p.parse_args(argv)
    if min(args.stacked) < 1:
        p.error(f"--stacked {args.stacked}: every count must be at least 1")
    if min(args.unroll) < 1:
        p.error(f"--unroll {args.unroll}: every value must be at least 1")
    base = train.Config(data=args.data, object=args.object, batch_size=args.batch_size)
    rows = []
    for model in args.models:
        for seeds in args.stacked:
            for unroll in args.unroll:
                rows += jax_rows(base._replace(model=model, w_filter=0.05 if model == "nae_df" else 0.0,
                                               unroll=unroll), args.epochs, seeds)
                print(rows[-1], flush=True)
    if args.torch:
        try:
            rows += torch_rows(base._replace(model="nae"), args.epochs)
            print(rows[-1], flush=True)
        except ImportError:
            print("torch is not installed: PyTorch row skipped")
    if args.time_to_lt > 0:
        rows.append(time_to_lt(base._replace(model="nae", epochs=args.max_epochs), args.time_to_lt,
                               args.fine_tune_epochs))
        print(rows[-1], flush=True)
    result = {"machine": _machine(), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "rows": rows}
    print(atomic.write_json_and_table(args.json, result, markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
