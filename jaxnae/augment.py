"""Augmentation by translation and rotation about the vertical (y) axis, as the paper trains.

Applied on the fly inside the jitted training step, to the states, the measured positions and (for a model
that reads it) the measured orientation together.
Since the states are linear fits of the positions (:mod:`jaxnae.states`), rotating and translating the
states equals recomputing them from rotated, translated positions: positions are rotated about a vertical
axis through ``pivot`` and shifted; velocities and accelerations are only rotated. Gravity stays along -y and
speeds are unchanged.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class AugmentConfig(NamedTuple):
    max_angle: float = jnp.pi  # rad, rotation about y drawn from U(-max_angle, max_angle)
    max_shift_xz: float = 0.5  # m, horizontal shift drawn from U(-s, s) per axis
    max_shift_y: float = 0.1  # m, vertical shift


def rotation_about_y(angle):
    """[3, 3] rotation about the vertical (y) axis by ``angle`` radians."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, zero, s]), jnp.stack([zero, one, zero]), jnp.stack([-s, zero, c])])


def transform_states(states, rotation, pivot, shift):
    """Rotate and shift [..., 9] states (p, v, a)."""
    p, v, a = states[..., :3], states[..., 3:6], states[..., 6:9]
    p = (p - pivot) @ rotation.T + pivot + shift
    return jnp.concatenate([p, v @ rotation.T, a @ rotation.T], axis=-1)


def transform_positions(positions, rotation, pivot, shift):
    return (positions - pivot) @ rotation.T + pivot + shift


def transform_orientations(orientations, rotation):
    """Rotate world-from-body orientations [..., 3, 3] with the world: ``rotation`` @ R (the body axes turn
    with the positions, so a body-fixed point p + R r goes to rotation (p + R r) + shift)."""
    return jnp.einsum("ij,...jk->...ik", rotation, orientations)


def sample(key, config: AugmentConfig):
    """One random (rotation [3, 3], shift [3])."""
    k_angle, k_shift = jax.random.split(key)
    angle = jax.random.uniform(k_angle, (), minval=-config.max_angle, maxval=config.max_angle)
    bound = jnp.array([config.max_shift_xz, config.max_shift_y, config.max_shift_xz])
    shift = jax.random.uniform(k_shift, (3,), minval=-bound, maxval=bound)
    return rotation_about_y(angle), shift
