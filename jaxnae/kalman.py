"""Linear-Gaussian Kalman filter pieces for the NAE-DF differentiable filter.

The state is 9-d, ``x = [p (3), v (3), a (3)]`` in metres, m/s and m/s².
Every function works on a single (unbatched) belief and is pure, jittable,
vmappable and differentiable; batch with ``jax.vmap``.  Covariances are
symmetrised after each step so rounding cannot make them drift apart from
their transpose, and every inverse is a Cholesky solve.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxnae import linalg

Array = jax.Array

STATE_DIM = 9


class Gaussian(NamedTuple):
    """A multivariate normal.

    mean: [n]
    cov: [n, n], symmetric positive definite.
    """

    mean: Array
    cov: Array


def _sym(m: Array) -> Array:
    return 0.5 * (m + jnp.swapaxes(m, -1, -2))


def _default_float(x: Array) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    return x


def constant_acceleration_transition(dt: Array) -> Array:
    """The paper's transition matrix ``A(dt)``, [9, 9].

    ``p += v dt + a dt²/2``, ``v += a dt``, ``a`` unchanged, per axis.
    ``dt`` is a scalar in seconds (may be traced); the dtype follows ``dt``
    (integers become the default float).  ``A`` is ``expm(N dt)`` for the
    nilpotent block shift ``N``, so ``A(s) @ A(t) == A(s + t)``.
    """
    dt = _default_float(dt)
    eye3 = jnp.eye(3, dtype=dt.dtype)
    zero3 = jnp.zeros((3, 3), dtype=dt.dtype)
    return jnp.block(
        [
            [eye3, dt * eye3, 0.5 * dt**2 * eye3],
            [zero3, eye3, dt * eye3],
            [zero3, zero3, eye3],
        ]
    )


def acceleration_observation_matrix(dtype=None) -> Array:
    """The paper's observation matrix ``C = [0 0 I]``, [3, 9]: picks the
    acceleration block out of the state."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    return jnp.eye(3, STATE_DIM, k=6, dtype=dtype)


@linalg.full_precision
def predict(belief: Gaussian, A: Array, Q: Array) -> Gaussian:
    """Prediction step: ``mean = A m``, ``cov = A P Aᵀ + Q`` (symmetrised).

    belief: Gaussian with mean [n], cov [n, n].
    A: [n, n] transition.  Q: [n, n] process noise covariance.
    """
    mean = A @ belief.mean
    cov = _sym(A @ belief.cov @ A.T + Q)
    return Gaussian(mean, cov)


@linalg.full_precision
def update(
    belief: Gaussian, z: Array, C: Array, R: Array
) -> tuple[Gaussian, Gaussian]:
    """Measurement step for ``z = C x + r``, ``r ~ N(0, R)``.

    belief: prior Gaussian, mean [n], cov [n, n].
    z: [k] measurement.  C: [k, n] observation matrix.  R: [k, k] SPD.
    Returns ``(posterior, innovation)``: the posterior over the state, with
    the Joseph-form covariance ``(I-KC) P (I-KC)ᵀ + K R Kᵀ`` (symmetrised),
    and the innovation Gaussian with mean ``z - C m`` and cov
    ``S = C P Cᵀ + R``.  The gain ``K = P Cᵀ S⁻¹`` comes from a Cholesky
    solve with ``S``.
    """
    m, P = belief
    residual = z - C @ m
    S = _sym(C @ P @ C.T + R)
    # S symmetric => Kᵀ = S⁻¹ C P.
    K = linalg.cho_solve(linalg.cholesky(S), C @ P).T
    mean = m + K @ residual
    IKC = jnp.eye(P.shape[-1], dtype=P.dtype) - K @ C
    cov = _sym(IKC @ P @ IKC.T + K @ R @ K.T)
    return Gaussian(mean, cov), Gaussian(residual, S)


def _whiten(x: Array, belief: Gaussian) -> tuple[Array, Array]:
    """Return ``(L⁻¹ (x - m), L)`` with ``P = L Lᵀ``."""
    L = linalg.cholesky(belief.cov)
    w = linalg.solve_lower(L, x - belief.mean)
    return w, L


def mahalanobis_sq(x: Array, belief: Gaussian) -> Array:
    """Squared Mahalanobis distance ``(x-m)ᵀ P⁻¹ (x-m)``, a scalar.
    x: [n]; belief: mean [n], cov [n, n]."""
    w, _ = _whiten(x, belief)
    return jnp.sum(jnp.square(w))


def gaussian_nll(x: Array, belief: Gaussian) -> Array:
    """Exact negative log density ``-log N(x; m, P)``, a scalar (nats):
    ``0.5 (x-m)ᵀ P⁻¹ (x-m) + 0.5 log det P + 0.5 n log 2π``."""
    w, L = _whiten(x, belief)
    n = belief.mean.shape[-1]
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(L)))
    return 0.5 * (jnp.sum(jnp.square(w)) + logdet + n * jnp.log(2.0 * jnp.pi))


def paper_l4(x: Array, belief: Gaussian, gamma: float) -> Array:
    """One timestep of the paper's L4 loss, a scalar:
    ``(x-m)ᵀ P⁻¹ (x-m) + gamma * det(P)``.

    Taken literally from the paper: no 0.5 factors and ``det`` rather than
    ``log det``.  The paper's ``1/k Σ`` over the last ``k`` steps is left to
    the caller (vmap over steps and average).
    """
    w, L = _whiten(x, belief)
    det = jnp.prod(jnp.diagonal(L)) ** 2
    return jnp.sum(jnp.square(w)) + gamma * det


class _FilterElement(NamedTuple):
    """One step of a linear-Gaussian filter as an element of an associative scan (Särkkä and García-Fernández,
    "Temporal parallelization of Bayesian smoothers", 2021): ``x_t | x_{t-1} ~ N(A x_{t-1} + b, C)`` with the
    step's measurement folded in, and the measurement's information about ``x_{t-1}`` as ``(eta, J)``.

    A, C, J: [n, n]; b, eta: [n].
    """

    A: Array
    b: Array
    C: Array
    eta: Array
    J: Array


def _element(A: Array, Q: Array, z: Array, H: Array, R: Array) -> _FilterElement:
    """The element of a step predicted by ``A`` with noise ``Q`` and measured ``z = H x + r``, ``r ~ N(0, R)``."""
    S = _sym(H @ Q @ H.T + R)
    L = linalg.cholesky(S)
    K = linalg.cho_solve(L, H @ Q).T  # Q Hᵀ S⁻¹
    IKH = jnp.eye(Q.shape[-1], dtype=Q.dtype) - K @ H
    HA = H @ A
    return _FilterElement(IKH @ A, K @ z, _sym(IKH @ Q), HA.T @ linalg.cho_solve(L, z),
                          _sym(HA.T @ linalg.cho_solve(L, HA)))


def _combine(first: _FilterElement, then: _FilterElement) -> _FilterElement:
    """``first`` followed by ``then`` as one element (the scan's associative operator)."""
    n = first.A.shape[-1]
    eye = jnp.eye(n, dtype=first.A.dtype)
    # W = (I + C_1 J_2)⁻¹ (and (I + J_2 C_1)⁻¹ = Wᵀ) by Woodbury with C_1 = L Lᵀ: I - L (I + Lᵀ J_2 L)⁻¹ Lᵀ J_2,
    # an SPD solve (C_1 is a covariance, J_2 an information matrix), unrolled like every solve here
    L = linalg.cholesky(first.C)
    LtJ = L.T @ then.J
    W = eye - L @ linalg.spd_solve(_sym(eye + LtJ @ L), LtJ)
    AW = then.A @ W
    AtWt = first.A.T @ W.T
    return _FilterElement(AW @ first.A, AW @ (first.b + first.C @ then.eta) + then.b,
                          _sym(AW @ first.C @ then.A.T + then.C),
                          AtWt @ (then.eta - then.J @ first.b) + first.eta,
                          _sym(AtWt @ then.J @ first.A + first.J))


@linalg.full_precision
def parallel_filter(first: Gaussian, A: Array, Q: Array, z: Array, H: Array, R: Array) -> Gaussian:
    """The beliefs of a filter that, from ``first``, predicts by ``A[t]`` and then fuses ``z[t]``, for every t,
    computed by ``jax.lax.associative_scan`` in about 2 log2(T) sequential stages instead of T.

    The same beliefs as a ``lax.scan`` of :func:`predict` then :func:`update` up to rounding: the covariance
    comes from the scan's combination, not Joseph's form, and is symmetrised. For a device where a step's
    kernel launches, not its arithmetic, bound a long sequential filter.

    first: mean [n], cov [n, n] (the belief before step 0). A: [T, n, n]. Q: [n, n] process noise of every
    step. z: [T, k] measurements. H: [k, n]. R: [T, k, k] SPD. Returns mean [T, n], cov [T, n, n].
    """
    H = jnp.asarray(H, A.dtype)
    elements = jax.vmap(_element, in_axes=(0, None, 0, None, 0))(A, Q, z, H, R)
    prior = predict(first, A[0], Q)  # step 0 conditions on the known belief instead of on x_{-1}
    posterior, _ = update(prior, z[0], H, R[0])
    zero = jnp.zeros_like(first.cov)
    start = _FilterElement(zero, posterior.mean, posterior.cov, jnp.zeros_like(first.mean), zero)
    elements = jax.tree.map(lambda e, s: e.at[0].set(s), elements, start)
    out = jax.lax.associative_scan(jax.vmap(_combine), elements)
    return Gaussian(out.b, out.C)
