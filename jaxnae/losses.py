"""The paper's training losses for one throw (vmapped over a batch by the trainer).

- L1, one-step teacher forcing (eq. 1): given frames 0..i, predict frame i + 1, for every i ≥ 2 (before that
  the causal state has no velocity yet, and its error would swamp the rest).
- L2, multi-step free running (eq. 2): given frames 0..k, predict every later frame to the end of the throw
  (about 1.2 s, which is what goal prediction needs), for ``splits`` random k per throw.
- L3, reconstruction (eq. 3): D(E(x)) = x on the input states from frame ``recon_first_frame`` on, in the
  normaliser's units (frames the normaliser's statistics left out would swamp it).
- L4, NAE-DF (eq. 10): over the filtered beliefs of frames 1..k and the predicted beliefs of frames
  k+1..T-1, either the paper's (x - μ)ᵀ Σ⁻¹ (x - μ) + γ det Σ or the exact Gaussian negative log-likelihood.

Squared errors in L1 and L2 are taken per component in units of ``scale`` (m, m/s, m/s²), so that position,
velocity and acceleration are weighed on purpose rather than by their units. With ``horizon_s`` > 0 the L2
scale of position (velocity) grows with the time τ predicted ahead as 1 + (τ/horizon_s)² (1 + τ/horizon_s), the
way errors from an acceleration error grow; otherwise the last, least predictable frames of a 1.2 s rollout
outweigh the first few hundred milliseconds that Leading Time and catching depend on. Targets are the centred
smoothed states; inputs are causal (see :mod:`jaxnae.states`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxnae import kalman, nae, nae_df, predictors
from jaxnae.metrics import FIRST_SPLIT

FIRST_FIT = 2  # first frame whose causal state is a full quadratic fit (3 frames)


class Throw(NamedTuple):
    """One (augmented) training throw."""

    inputs: jax.Array  # [T, 9] causal states
    targets: jax.Array  # [T, 9] centred states
    position: jax.Array  # [T, 3] measured positions, m
    dts: jax.Array  # [T] t_{i+1} - t_i (padded with one frame)
    mask: jax.Array  # [T]
    length: jax.Array  # [] int
    rotation: jax.Array | None = None  # [T, 3, 3] measured orientation, for a model that reads it


class LossConfig(NamedTuple):
    w_teacher: float = 1.0  # L1
    w_free: float = 1.0  # L2
    w_recon: float = 0.1  # L3
    w_filter: float = 0.0  # L4
    scale: tuple = (0.02, 0.2, 2.0)  # m, m/s, m/s²
    splits: int = 4  # free-running starts per throw
    horizon_s: float = 0.0  # > 0: in L2, position scale × (1 + (τ/horizon_s)²), velocity × (1 + τ/horizon_s)
    l4: str = "nll"  # "nll" (exact Gaussian NLL) or "paper" (Mahalanobis + gamma det)
    gamma: float = 1.0
    recon_first_frame: int = 0  # L3 counts frames from this one on
    unroll: int = 1  # frames per iteration of every scan over a throw (speed only: the same losses)


def _scaled_sq(config: LossConfig, err, ahead=None):
    """Σ (err / scale)² over the 9 components; ``ahead`` [..] seconds predicted ahead widens the scale."""
    scale = jnp.repeat(jnp.asarray(config.scale, err.dtype), 3)
    if ahead is not None and config.horizon_s > 0:
        r = ahead[..., None] / config.horizon_s
        grow = jnp.concatenate([jnp.broadcast_to(1 + r**2, r.shape[:-1] + (3,)),
                                jnp.broadcast_to(1 + r, r.shape[:-1] + (3,)), jnp.ones(r.shape[:-1] + (3,))], -1)
        scale = scale * grow
    return jnp.sum((err / scale) ** 2, axis=-1)


def _masked_mean(values, weights):
    return jnp.sum(values * weights) / jnp.maximum(jnp.sum(weights), 1.0)


def split_points(key, length, splits: int):
    """``splits`` random frames k in [FIRST_SPLIT, length - 2]."""
    return jax.random.randint(key, (splits,), FIRST_SPLIT, jnp.maximum(length - 1, FIRST_SPLIT + 1))


def nae_terms(params: nae.NAEParams, config: LossConfig, throw: Throw, key,
              model: predictors.ModelConfig = predictors.ModelConfig()) -> dict:
    """L1, L2, L3 of one throw (and the NAE rollouts they came from).

    model: where the physics steps start (``measured_start``, ``start_window``), as the predictor will run.
    """
    n = throw.mask.shape[0]
    forced = predictors.forced_rollout(params, model, throw.inputs, throw.position, throw.dts, throw.rotation,
                                       config.unroll)
    next_valid = jnp.concatenate([throw.mask[1:], jnp.zeros(1, throw.mask.dtype)])
    # a causal state from fewer than 3 frames has no velocity or acceleration yet: nothing to learn from
    next_valid = next_valid * (jnp.arange(n) >= FIRST_FIT).astype(next_valid.dtype)
    l1 = _masked_mean(_scaled_sq(config, forced.state - jnp.roll(throw.targets, -1, axis=0)), next_valid)
    std = jax.lax.stop_gradient(params.norm.std)
    features = predictors.encoder_features(model, throw.rotation)
    recon_valid = throw.mask * (jnp.arange(n) >= config.recon_first_frame).astype(throw.mask.dtype)
    l3 = _masked_mean(jnp.sum(((nae.reconstruct(params, throw.inputs, features) - throw.inputs) / std) ** 2, -1),
                      recon_valid)

    def free(k):
        run = nae.rollout_from(params, forced, k, throw.dts, unroll=config.unroll)
        frames = k + 1 + jnp.arange(n - 1)
        target = jnp.take(throw.targets, jnp.clip(frames, 0, n - 1), axis=0)
        valid = (frames < throw.length).astype(throw.mask.dtype)
        ahead = jnp.cumsum(jnp.take(throw.dts, jnp.clip(frames - 1, 0, n - 1)))
        return _masked_mean(_scaled_sq(config, run.state - target, ahead), valid)

    ks = split_points(key, throw.length, config.splits)
    l2 = jnp.mean(jax.vmap(free)(ks))
    return {"L1": l1, "L2": l2, "L3": l3}, forced, ks


def _belief_loss(config: LossConfig, x, belief: kalman.Gaussian):
    if config.l4 == "nll":
        return kalman.gaussian_nll(x, belief)
    return kalman.paper_l4(x, belief, config.gamma)


def nae_df_terms(params: nae_df.NAEDFParams, loss_config: LossConfig, filter_config: nae_df.FilterConfig,
                 throw: Throw, key, model: predictors.ModelConfig = predictors.ModelConfig()) -> dict:
    """L1-L3 of the inner NAE and L4 of the filter for one throw."""
    terms, forced, ks = nae_terms(params.nae, loss_config, throw, key, model)
    if loss_config.w_filter == 0.0:
        return terms
    n = throw.mask.shape[0]
    filtered = nae_df.filter_observed(params, filter_config, throw.inputs, throw.position, throw.dts, forced,
                                      loss_config.unroll)
    per_frame_filtered = jax.vmap(lambda x, b: _belief_loss(loss_config, x, b))(throw.targets, filtered)

    def one(k):
        predicted = nae_df.predict_from(params, filter_config, filtered, forced, k, throw.dts, unroll=loss_config.unroll)
        frames = k + 1 + jnp.arange(n - 1)
        target = jnp.take(throw.targets, jnp.clip(frames, 0, n - 1), axis=0)
        per_frame = jax.vmap(lambda x, b: _belief_loss(loss_config, x, b))(target, predicted)
        valid_pred = (frames < throw.length).astype(throw.mask.dtype)
        idx = jnp.arange(n)
        valid_filt = ((idx >= 1) & (idx <= k)).astype(throw.mask.dtype)
        total = jnp.sum(per_frame * valid_pred) + jnp.sum(per_frame_filtered * valid_filt)
        return total / jnp.maximum(jnp.sum(valid_pred) + jnp.sum(valid_filt), 1.0)

    terms["L4"] = jnp.mean(jax.vmap(one)(ks))
    return terms


def total(config: LossConfig, terms: dict):
    weights = {"L1": config.w_teacher, "L2": config.w_free, "L3": config.w_recon, "L4": config.w_filter}
    return sum(weights[name] * value for name, value in terms.items())
