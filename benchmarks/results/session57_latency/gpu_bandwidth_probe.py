"""Probe: the GPU bandwidth of benchmarks.latency's old copy timing against the donated one, side by side."""
import os, time
import jax, jax.numpy as jnp, numpy as np
print("PREALLOCATE", os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE"), jax.devices())
dev = jax.devices("gpu")[0]
x = jax.device_put(jnp.ones(256 * 2**20, jnp.float32), dev)
copy = jax.jit(lambda a: a + 1.0)
copy(x).block_until_ready()
for rep in range(3):
    t0 = time.perf_counter()
    for _ in range(10):
        y = copy(x)
    y.block_until_ready()
    print("old", 2 * x.nbytes * 10 / (time.perf_counter() - t0) / 1e9, "GB/s")
del y
add = jax.jit(lambda a: a + 1.0, donate_argnums=0)
x = add(x); x.block_until_ready()
for rep in range(3):
    t0 = time.perf_counter()
    for _ in range(10):
        x = add(x)
    x.block_until_ready()
    print("donated", 2 * x.nbytes * 10 / (time.perf_counter() - t0) / 1e9, "GB/s")
# one call alone, synchronised, several times
for rep in range(3):
    t0 = time.perf_counter(); x = add(x); x.block_until_ready()
    print("single donated", 2 * x.nbytes / (time.perf_counter() - t0) / 1e9, "GB/s")
import subprocess
print(subprocess.run(["nvidia-smi", "--query-gpu=name,clocks.sm,clocks.mem,clocks.max.mem,memory.total", "--format=csv"], capture_output=True, text=True).stdout)
