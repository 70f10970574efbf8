"""Scaling with the device count: simulated throws/s (MJX, ``sims.throws``) and training samples/s (NAE-DF).

    python -m benchmarks.scaling --json OUT.json [--quick] [--cpu-devices 4] [--max-devices N]

For d = 1, 2, 4, ... devices (up to all that JAX sees; ``jaxnae.sharding.make_mesh(d)``):

- ``throws_per_s``: ``sims.throws.simulate_on_mesh`` of ``d x worlds_per_device`` randomised banana throws
  (``--seconds`` of flight each, RK4 at 600 Hz, the worlds split over the d devices), best of ``--reps``
  after an untimed call that compiles;
- ``train_samples_per_s``: training throws per second through ``jaxnae.train.make_train``'s epoch on the d
  devices (data parallel: minibatch ``d x batch_per_device`` split over the devices, parameters replicated),
  median of ``--reps`` epochs of ``steps`` minibatches after an untimed one that compiles. The throws are the
  simulated ones of the largest d (the same data for every d; reused where fewer than an epoch needs). One
  sample = one throw with ``splits`` free-running starts.

Weak scaling: the work per device is fixed, so ideal scaling multiplies both rates by d.

On a CPU-only machine the process forces ``--cpu-devices`` host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count``, set before JAX starts); they share the machine's
cores, so more of them cannot add compute (at best they keep more cores busy than one device's program does).

OUT.json: ``{"rows": [{"devices", "platform", "throws_per_s", "train_samples_per_s"}], "machine", "date",
"settings", "complete"}``; a markdown table is written next to it (OUT.md). Both are rewritten (atomically) after
every measurement, ``complete`` false until the last, so a run stopped by a time box keeps what it measured.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time

from jaxnae import atomic  # no jax: the host device count must be forced before jax is imported

# quick: tiny model, short flights, 1 and all devices only (each count compiles two programs)
QUICK = dict(worlds_per_device=4, seconds=0.25, model="nae", width=16, layers=1, splits=1, batch_per_device=4,
             reps=2, steps=2)
# CPU: NAE rather than NAE-DF, whose compilation alone takes about a minute per device count on 2 cores
FULL_CPU = dict(worlds_per_device=32, seconds=1.0, model="nae", width=128, layers=2, splits=4,
                batch_per_device=8, reps=2, steps=4)
FULL_GPU = dict(worlds_per_device=4096, seconds=1.0, model="nae_df", width=128, layers=2, splits=4,
                batch_per_device=32, reps=3, steps=8)


def force_cpu_devices(n: int) -> None:
    """Ask XLA for ``n`` host devices (only before JAX initialises; a flag already in XLA_FLAGS wins)."""
    if "jax" in sys.modules:
        raise RuntimeError("force_cpu_devices must run before jax is imported")
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def device_counts(available: int, limit: int | None = None, ends_only: bool = False) -> list:
    """1, 2, 4, ... up to ``available`` (capped by ``limit``), and that top count itself; only 1 and the top
    count with ``ends_only``."""
    top = available if limit is None else min(limit, available)
    counts = [d for d in (2 ** i for i in range(16)) if d <= top]
    counts = counts if counts[-1] == top else counts + [top]
    return sorted({1, top}) if ends_only else counts


def time_simulation(sim, mesh, worlds: int, frames: int, seed: int, reps: int) -> tuple:
    """(throws/s, the last Batch as numpy) for ``worlds`` throws split over ``mesh``."""
    import jax
    import numpy as np

    from sims import throws

    keys = throws.world_keys(seed, 0, worlds)
    jax.block_until_ready(throws.simulate_on_mesh(sim, keys, frames, mesh))
    best = float("inf")
    for _ in range(reps):
        start = time.perf_counter()
        out = jax.block_until_ready(throws.simulate_on_mesh(sim, keys, frames, mesh))
        best = min(best, time.perf_counter() - start)
    return worlds / best, throws.Batch(*(np.asarray(x) for x in out))


def training_data(batch):
    """``jaxnae.train.TrainData`` from a simulated ``sims.throws.Batch`` (its good worlds, dataset frame)."""
    from jaxnae import data, train
    from sims import throws

    good, _ = throws.trajectories(batch)
    raws = [data.RawTrajectory(f"world_{i}", f["time_step"].astype(float), f["position"].astype(float),
                               f["quaternion"].astype(float)) for i, f in good]
    return train.prepare(data.pad(raws))


def time_training(config, prepared, mesh, reps: int) -> float:
    """Training throws per second through the jitted epoch on ``mesh``."""
    import jax

    from jaxnae import train

    init, epoch = train.make_train(config, prepared, mesh)
    state = init(jax.random.PRNGKey(0))
    state, _ = epoch(state)
    jax.block_until_ready(state)
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        state, _ = epoch(state)
        jax.block_until_ready(state)
        times.append(time.perf_counter() - start)
    n = int(prepared.inputs.shape[0])
    return train.steps_per_epoch(config, n) * min(config.batch_size, n) / statistics.median(times)


def run(settings: dict, counts: list, log=print, save=lambda rows: None) -> list:
    """The rows for ``counts`` devices; ``save(rows)`` is called after every measurement (a row's
    ``train_samples_per_s`` appears once its training is timed)."""
    import jax
    import numpy as np

    from jaxnae import sharding, train
    from sims import throws

    sim = throws.build("banana")
    frames = int(round(settings["seconds"] * throws.FRAME_HZ)) + 1
    rows, last = [], None
    for d in counts:
        rate, last = time_simulation(sim, sharding.make_mesh(d), d * settings["worlds_per_device"], frames, 0,
                                     settings["reps"])
        rows.append({"devices": d, "platform": jax.devices()[0].platform, "throws_per_s": rate})
        log(f"{d} device(s): {rate:.1f} simulated throws/s")
        save(rows)
    prepared = training_data(last)
    n = int(prepared.inputs.shape[0])
    for row in rows:
        d = row["devices"]
        batch = d * settings["batch_per_device"]
        config = train.Config(model=settings["model"], width=settings["width"], layers=settings["layers"],
                              splits=settings["splits"], batch_size=batch, epochs=100)
        repeat = np.arange(settings["steps"] * batch) % n  # `steps` minibatches per epoch, throws reused if few
        used = jax.tree.map(lambda x: x[repeat], prepared)
        row["train_samples_per_s"] = time_training(config, used, sharding.make_mesh(d), settings["reps"])
        log(f"{d} device(s): {row['train_samples_per_s']:.1f} training samples/s")
        save(rows)
    return rows


def machine() -> dict:
    import jax

    dev = jax.devices()[0]
    return {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)), "devices": len(jax.devices()),
            "cpus": os.cpu_count(), "host": platform.node(), "processor": platform.processor() or platform.machine(),
            "jax": jax.__version__}


def markdown(result: dict) -> str:
    m, s = result["machine"], result["settings"]
    lines = [f"Scaling, {result['date']}: {m['devices']} x {m['device']} ({m['platform']}), {m['cpus']} CPUs, "
             f"jax {m['jax']}, host {m['host']}. Simulation: {s['worlds_per_device']} banana throws of "
             f"{s['seconds']} s per device; training: {s['model']} (width {s['width']}, {s['layers']} layer(s), "
             f"{s['splits']} free-running starts), {s['batch_per_device']} throws per device per step.", ""]
    if "load_average_1min" in m:
        lines[0] += (" Load average (1 min) at start and end: "
                     f"{m['load_average_1min'][0]:.1f}, {m['load_average_1min'][1]:.1f}.")
    if m["platform"] == "cpu":
        lines += ["Forced host devices (`--xla_force_host_platform_device_count`) share the same "
                  f"{m['cpus']} cores: more devices cannot add compute.", ""]
    base = result["rows"][0]
    lines += ["| devices | platform | simulated throws/s | x1 device | training samples/s | x1 device |",
              "|---|---|---|---|---|---|"]
    train_base = base.get("train_samples_per_s")
    for r in result["rows"]:
        train = r.get("train_samples_per_s")  # missing in a run stopped before its training rows
        train_cells = "– | –" if train is None else f"{train:.1f} | {train / train_base:.2f}"
        lines.append(f"| {r['devices']} | {r['platform']} | {r['throws_per_s']:.1f} | "
                     f"{r['throws_per_s'] / base['throws_per_s']:.2f} | {train_cells} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.scaling", description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True, help="output JSON (a markdown table is written beside it)")
    p.add_argument("--quick", action="store_true",
                   help="tiny model, short flights, 1 and all devices (about a minute on 2 CPU cores)")
    p.add_argument("--cpu-devices", type=int, default=4, help="host devices to force when there is no accelerator")
    p.add_argument("--max-devices", type=int, default=None, help="largest device count to run")
    for key, value in FULL_GPU.items():
        p.add_argument("--" + key.replace("_", "-"), type=type(value), default=None,
                       help=f"override (quick: {QUICK[key]}, CPU: {FULL_CPU[key]}, GPU: {value})")
    args = p.parse_args(argv)
    force_cpu_devices(args.cpu_devices)
    import jax

    on_cpu = jax.devices()[0].platform == "cpu"
    settings = dict(QUICK if args.quick else FULL_CPU if on_cpu else FULL_GPU)
    settings.update({k: getattr(args, k) for k in settings if getattr(args, k) is not None})
    counts = device_counts(len(jax.devices()), args.max_devices, ends_only=args.quick)
    began, load_before = time.perf_counter(), os.getloadavg()
    command = "python -m benchmarks.scaling " + " ".join(sys.argv[1:] if argv is None else argv)

    def save(rows, complete=False) -> str:
        """JSON + table of the rows so far, rewritten after every measurement (a time box keeps its part)."""
        result = {"rows": rows, "machine": {**machine(), "load_average_1min": [load_before[0], os.getloadavg()[0]]},
                  "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "settings": {**settings, "seconds_total": round(time.perf_counter() - began, 1)},
                  "command": command, "complete": complete}
        return atomic.write_json_and_table(args.json, result, markdown)

    md = save(run(settings, counts, save=save), complete=True)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
