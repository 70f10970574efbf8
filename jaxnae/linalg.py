"""Small dense linear algebra (n ≤ 9) unrolled into plain array operations.

LAPACK's potrf/trsm/getrf on CPU (what ``jnp.linalg`` calls) deadlocked in training here when XLA ran several
of them at once on OpenBLAS threads, and on a GPU each is a separate solver launch; these unrolled forms
fuse into the surrounding jitted step. All functions take unbatched matrices (vmap for batches).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

Array = jnp.ndarray


def full_precision(fn):
    """``fn`` with every float32 matrix product it traces computed at full float32 precision.

    By default a GPU computes float32 dot products in TensorFloat32 (a 10-bit mantissa on the H100), which is
    fine for a network's layers but not for a covariance whose entries span ten orders of magnitude (learned
    position noise of 1e-9 m² a step beside acceleration noise of 1 (m/s²)²): with the filter's products
    rounded that coarsely, NAE-DF training on an H100 stopped on non-finite gradients, which the same states
    never gave on the CPU. A CPU computes float32 products in full either way, so there the pin changes nothing.
    """

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapped


@full_precision
def cholesky(a: Array) -> Array:
    """Lower Cholesky factor L of a symmetric positive definite [n, n] matrix (a = L Lᵀ)."""
    n = a.shape[-1]
    L = jnp.zeros_like(a)
    for j in range(n):
        d = jnp.sqrt(a[j, j] - jnp.sum(L[j, :j] ** 2))
        L = L.at[j, j].set(d)
        if j + 1 < n:
            L = L.at[j + 1:, j].set((a[j + 1:, j] - L[j + 1:, :j] @ L[j, :j]) / d)
    return L


@full_precision
def solve_lower(L: Array, b: Array) -> Array:
    """L⁻¹ b by forward substitution; L [n, n] lower triangular, b [n] or [n, k]."""
    rows = []
    for i in range(L.shape[-1]):
        acc = b[i] - (L[i, :i] @ jnp.stack(rows) if i else 0.0)
        rows.append(acc / L[i, i])
    return jnp.stack(rows)


@full_precision
def cho_solve(L: Array, b: Array) -> Array:
    """(L Lᵀ)⁻¹ b for a lower Cholesky factor L [n, n]; b [n] or [n, k]."""
    y = solve_lower(L, b)
    n = L.shape[-1]
    rows = [None] * n
    for i in reversed(range(n)):
        later = jnp.stack(rows[i + 1:]) if i + 1 < n else None
        acc = y[i] - (L[i + 1:, i] @ later if later is not None else 0.0)
        rows[i] = acc / L[i, i]
    return jnp.stack(rows)


def spd_solve(a: Array, b: Array) -> Array:
    """a⁻¹ b for a symmetric positive definite a [n, n]; b [n] or [n, k]."""
    return cho_solve(cholesky(a), b)
