"""A stacked LSTM as plain functions over NamedTuples (the only LSTM in jaxnae).

One cell follows Hochreiter & Schmidhuber with a forget gate (the form PyTorch's ``nn.LSTM`` computes):

    i, f, g, o = split(W [x; h] + b)
    c' = σ(f) ⊙ c + σ(i) ⊙ tanh(g)
    h' = σ(o) ⊙ tanh(c')
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class CellParams(NamedTuple):
    weight: jax.Array  # [in + hidden, 4 * hidden], gate blocks in the order i, f, g, o
    bias: jax.Array  # [4 * hidden]


class LSTMParams(NamedTuple):
    layers: tuple  # of CellParams, bottom layer first


class LSTMCarry(NamedTuple):
    h: jax.Array  # [layers, hidden]
    c: jax.Array  # [layers, hidden]


def init_cell(key, in_size: int, hidden: int) -> CellParams:
    """Uniform(±1/√hidden) weights as PyTorch does; forget-gate bias 1 so memory is kept early on."""
    bound = 1.0 / jnp.sqrt(hidden)
    weight = jax.random.uniform(key, (in_size + hidden, 4 * hidden), minval=-bound, maxval=bound)
    bias = jnp.zeros(4 * hidden).at[hidden:2 * hidden].set(1.0)
    return CellParams(weight, bias)


def init(key, in_size: int, hidden: int, num_layers: int) -> LSTMParams:
    keys = jax.random.split(key, num_layers)
    sizes = [in_size] + [hidden] * (num_layers - 1)
    return LSTMParams(tuple(init_cell(k, s, hidden) for k, s in zip(keys, sizes)))


def zero_carry(params: LSTMParams) -> LSTMCarry:
    hidden = params.layers[0].bias.shape[0] // 4
    zeros = jnp.zeros((len(params.layers), hidden), params.layers[0].weight.dtype)
    return LSTMCarry(zeros, zeros)


def cell(params: CellParams, h, c, x):
    """One LSTM cell. h, c: [hidden]; x: [in]. Returns (h', c')."""
    z = jnp.concatenate([x, h]) @ params.weight + params.bias
    i, f, g, o = jnp.split(z, 4)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return h, c


def step(params: LSTMParams, carry: LSTMCarry, x):
    """Advance every layer by one time step. x: [in]. Returns (carry', top-layer output [hidden])."""
    hs, cs = [], []
    for layer, cell_params in enumerate(params.layers):
        h, c = cell(cell_params, carry.h[layer], carry.c[layer], x)
        hs.append(h)
        cs.append(c)
        x = h
    return LSTMCarry(jnp.stack(hs), jnp.stack(cs)), x
