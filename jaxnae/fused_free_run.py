"""NAE's free run (the look-ahead) as one GPU kernel: all of its steps for a block of throws in one program.

:func:`jaxnae.nae.free_run` is a ``lax.scan`` whose every step (the LSTM's layers, the decoder's acceleration,
the constant-acceleration physics step) is 11–13 XLA kernels; on a GPU those launches bound the look-ahead
(README, "Online prediction", the latency goal). Here a Pallas (Triton) program takes ``block_rows`` throws
through all ``H`` steps without leaving the kernel: the LSTM and physics state stay in registers, the weights
are read from the GPU's caches each step, and only the predicted states (and, if asked, the top-layer outputs)
are written out. The same computation as :func:`jaxnae.nae.free_run` step for step, to float32 rounding (tested
in Pallas's interpreter on the CPU, where it runs interpreted and slowly).

Measured, it loses: on one H100 21.8 ms for one throw against the scan's 2.8 ms, 23.0 against 9.6 ms for 4,096
(``benchmarks/results/session51_fused_free_run_gpu/``), since every program streams all the weights every step.
Nothing in jaxnae calls it; it is kept as the tested starting point and benchmark
(``python -m benchmarks.free_run_kernel``) for a design that splits the weights over the GPU.

Shapes: the batch is explicit, ``[B, ...]``; :func:`single` is the single-throw form, whose vmap calls the
batch kernel once (``jax.custom_batching.custom_vmap``). The LSTM width must be a power of two of at least 16
(Triton's block shapes); p, v and a travel as 16-wide rows (columns past 3 are zero).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from jaxnae import lstm

LANES = 16  # p, v, a each padded to Triton's smallest dot width; columns 3.. stay zero


def _check_width(width: int):
    if width < 16 or width & (width - 1):
        raise ValueError(f"fused free run: LSTM width {width} must be a power of two >= 16 (Triton block shapes)")


def block_rows_for(batch: int, block_rows: int) -> int:
    """Throws per program :func:`free_run_batch` uses for ``batch`` throws and ``block_rows`` asked: at least
    16 (Triton's smallest dot), at most the batch rounded up to a power of two."""
    return max(16, min(block_rows, 1 << (batch - 1).bit_length()))


def _sigmoid(x):
    return 1.0 / (1.0 + jnp.exp(-x))


def _kernel(num_layers: int, width: int, steps: int, precision, with_hidden: bool, *refs):
    w_refs, b_refs = refs[:num_layers], refs[num_layers:2 * num_layers]
    wa_ref, ba_ref, h0_ref, c0_ref, x0_ref, p0_ref, v0_ref, dt_ref = refs[2 * num_layers:2 * num_layers + 8]
    p_out, v_out, a_out, *hid_out = refs[2 * num_layers + 8:]
    dot = functools.partial(jnp.dot, precision=precision, preferred_element_type=jnp.float32)

    def cell(layer, x, h, c):
        w, b = w_refs[layer], b_refs[layer]
        z = [dot(x, w[pl.ds(0, width), pl.ds(g * width, width)])
             + dot(h, w[pl.ds(width, width), pl.ds(g * width, width)])
             + b[:, pl.ds(g * width, width)] for g in range(4)]  # gate blocks i, f, g, o (lstm.cell)
        c = _sigmoid(z[1]) * c + _sigmoid(z[0]) * jnp.tanh(z[2])
        return _sigmoid(z[3]) * jnp.tanh(c), c

    def body(j, carry):
        hs, cs, x, p, v = carry
        new_h, new_c = [], []
        for layer in range(num_layers):
            h, c = cell(layer, x, hs[layer], cs[layer])
            new_h.append(h)
            new_c.append(c)
            x = h
        a = dot(x, wa_ref[...]) + ba_ref[...]  # the decoder's acceleration rows, SI (normaliser folded in)
        dt = dt_ref[:, pl.ds(j, 1)]  # [rows, 1] s
        p = p + v * dt + 0.5 * a * dt * dt  # nae.propagate
        v = v + a * dt
        p_out[j] = p
        v_out[j] = v
        a_out[j] = a
        if with_hidden:
            hid_out[0][j] = x
        return tuple(new_h), tuple(new_c), x, p, v

    start = (tuple(h0_ref[layer] for layer in range(num_layers)),
             tuple(c0_ref[layer] for layer in range(num_layers)), x0_ref[...], p0_ref[...], v0_ref[...])
    jax.lax.fori_loop(0, steps, body, start)


def _pad_rows(x, rows: int, axis: int = 0):
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, rows - x.shape[axis])
    return jnp.pad(x, pad)


def _lanes(x):
    """[..., 3] -> [..., LANES], zeros past 3."""
    return jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, LANES - x.shape[-1])])


def free_run_batch(params, carry: lstm.LSTMCarry, hidden, state, dts, with_hidden: bool = False,
                   block_rows: int = 64, num_warps: int = 4, num_stages: int = 1,
                   interpret: bool | None = None):
    """:func:`jaxnae.nae.free_run` for a batch of B throws in one kernel.

    params: NAEParams (one model for every throw). carry: h, c [B, layers, width]. hidden: [B, width] the LSTM's
    last top output. state: [B, 9] the last predicted state (SI). dts: [B, H] s. Returns the predicted states
    [B, H, 9] (row j: j + 1 steps after ``state``) and, with ``with_hidden``, the top-layer outputs [B, H, width]
    (else None). ``interpret``: run Pallas's interpreter (default: wherever the backend is not a GPU).
    ``block_rows`` throws share one program (at least 16, a power of two; fewer throws use a smaller block);
    ``num_warps``, ``num_stages``: Triton's settings of the program.
    """
    layers = params.lstm.layers
    num_layers, width = len(layers), layers[0].bias.shape[0] // 4
    _check_width(width)
    if layers[0].weight.shape[0] != 2 * width:
        raise ValueError(f"fused free run: the bottom layer reads {layers[0].weight.shape[0] - width} inputs, "
                         f"not its width {width} (free running feeds it the top layer's output)")
    b, steps = state.shape[0], dts.shape[-1]
    rows = block_rows_for(b, block_rows)
    padded = -(-b // rows) * rows
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    dtype = jnp.float32
    norm = jax.lax.stop_gradient(params.norm)
    wa = _lanes(params.decoder.weight[:, 6:9] * norm.std[6:9]).astype(dtype)  # [width, LANES]
    ba = _lanes(params.decoder.bias[6:9] * norm.std[6:9] + norm.mean[6:9])[None].astype(dtype)  # [1, LANES]
    weights = [cp.weight.astype(dtype) for cp in layers]
    biases = [cp.bias[None].astype(dtype) for cp in layers]
    h0 = _pad_rows(jnp.swapaxes(carry.h, 0, 1), padded, 1).astype(dtype)  # [layers, padded, width]
    c0 = _pad_rows(jnp.swapaxes(carry.c, 0, 1), padded, 1).astype(dtype)
    x0 = _pad_rows(hidden, padded).astype(dtype)
    p0, v0 = (_pad_rows(_lanes(state[:, k:k + 3]), padded).astype(dtype) for k in (0, 3))
    dt = _pad_rows(jnp.broadcast_to(dts, (b, steps)), padded).astype(dtype)

    whole = lambda shape: pl.BlockSpec(shape, lambda i: (0,) * len(shape))
    by_rows = lambda shape, axis: pl.BlockSpec(shape, lambda i: tuple(i if k == axis else 0
                                                                      for k in range(len(shape))))
    in_specs = ([whole(w.shape) for w in weights] + [whole(bb.shape) for bb in biases]
                + [whole(wa.shape), whole(ba.shape), by_rows((num_layers, rows, width), 1),
                   by_rows((num_layers, rows, width), 1), by_rows((rows, width), 0), by_rows((rows, LANES), 0),
                   by_rows((rows, LANES), 0), by_rows((rows, steps), 0)])
    out_shape = [jax.ShapeDtypeStruct((steps, padded, LANES), dtype)] * 3
    out_specs = [by_rows((steps, rows, LANES), 1)] * 3
    if with_hidden:
        out_shape.append(jax.ShapeDtypeStruct((steps, padded, width), dtype))
        out_specs.append(by_rows((steps, rows, width), 1))
    precision = jax.lax.Precision.HIGHEST if jax.config.jax_default_matmul_precision in ("highest", "float32") \
        else None
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as pl_triton

        compiler_params = pl_triton.CompilerParams(num_warps=num_warps, num_stages=num_stages)
    outs = pl.pallas_call(
        functools.partial(_kernel, num_layers, width, steps, precision, with_hidden),
        out_shape=out_shape, grid=(padded // rows,), in_specs=in_specs, out_specs=out_specs,
        interpret=interpret, compiler_params=compiler_params, name="nae_free_run",
    )(*weights, *biases, wa, ba, h0, c0, x0, p0, v0, dt)
    p, v, a = (jnp.swapaxes(o[:, :b, :3], 0, 1) for o in outs[:3])
    states = jnp.concatenate([p, v, a], axis=-1).astype(state.dtype)
    hid = jnp.swapaxes(outs[3][:, :b], 0, 1).astype(hidden.dtype) if with_hidden else None
    return states, hid


@functools.cache
def single(with_hidden: bool = False):
    """The single-throw free run: (params, carry h, c [layers, width], hidden [width], state [9], dts [H]) ->
    (states [H, 9], top outputs [H, width] or None); under ``jax.vmap`` it calls :func:`free_run_batch` once for
    the whole batch (nested vmaps: Pallas's own batching, a grid axis per vmap)."""

    @jax.custom_batching.custom_vmap
    def free_run(params, carry: lstm.LSTMCarry, hidden, state, dts):
        states, hid = free_run_batch(params, jax.tree.map(lambda x: x[None], carry), hidden[None], state[None],
                                     dts[None], with_hidden)
        return states[0], None if hid is None else hid[0]

    @free_run.def_vmap
    def _batched(axis_size, in_batched, params, carry, hidden, state, dts):
        if any(jax.tree.leaves(in_batched[0])):
            raise NotImplementedError("fused free run: one model for every throw (the parameters are not batched)")
        grow = lambda x, batched: x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)
        carry, hidden, state, dts = jax.tree.map(grow, (carry, hidden, state, dts), tuple(in_batched[1:]))
        out = free_run_batch(params, carry, hidden, state, dts, with_hidden)
        return out, (True, True if with_hidden else None)

    return free_run
