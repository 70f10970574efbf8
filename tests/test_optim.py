"""jaxnae.optim against an independent float64 numpy implementation of the
published update equations (Kingma & Ba 2015; Loshchilov & Hutter 2019)."""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnae import optim

pytestmark = pytest.mark.usefixtures("x64")  # float64 throughout this file

N_STEPS = 200


class Layer(NamedTuple):
    w: object
    b: object


def random_tree(rng, lead=()):
    """Nested dict/tuple/NamedTuple pytree with leaves of several shapes."""
    f = lambda *s: rng.normal(size=lead + s)
    return {
        "enc": Layer(w=f(4, 3), b=f(3)),
        "dec": (f(2, 3, 2), Layer(w=f(5), b=f())),
        "scale": f(1),
    }


def to_jax(tree):
    return jax.tree_util.tree_map(jnp.asarray, tree)


def leaves(tree):
    return [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(tree)]


def grad_sequence(rng, n=N_STEPS):
    """Grads stacked along a leading time axis, with per-step scales spread
    over orders of magnitude so clipping is active on some steps only."""
    g = random_tree(rng, lead=(n,))
    scales = 10.0 ** rng.uniform(-2, 1.5, size=n)
    return jax.tree_util.tree_map(
        lambda x: x * scales.reshape((n,) + (1,) * (x.ndim - 1)), g
    )


# --------------------------------------------------------------------------
# numpy reference, written from the papers' equations
# --------------------------------------------------------------------------


def ref_run(params, grads, lr, b1=0.9, b2=0.999, eps=1e-8, wd=0.0, clip=None,
            bias_correction=True, coupled_l2=False, lr_factors=None):
    """Run T steps on flat leaf lists; lr(t) for the t-th update, t = 0..T-1, times lr_factors[i] for leaf i."""
    p = [x.copy() for x in leaves(params)]
    gs = leaves(grads)
    m = [np.zeros_like(x) for x in p]
    v = [np.zeros_like(x) for x in p]
    T = gs[0].shape[0]
    for t in range(1, T + 1):
        g = [x[t - 1] for x in gs]
        if coupled_l2:
            g = [gi + wd * pi for gi, pi in zip(g, p)]
        if clip is not None:
            norm = math.sqrt(sum(float(np.sum(gi * gi)) for gi in g))
            if norm > clip:
                g = [gi * (clip / norm) for gi in g]
        a = lr(t - 1)
        for i in range(len(p)):
            m[i] = b1 * m[i] + (1 - b1) * g[i]
            v[i] = b2 * v[i] + (1 - b2) * g[i] ** 2
            if bias_correction:
                mhat = m[i] / (1 - b1**t)
                vhat = v[i] / (1 - b2**t)
            else:
                mhat, vhat = m[i], v[i]
            step = mhat / (np.sqrt(vhat) + eps)
            if not coupled_l2:
                step = step + wd * p[i]
            p[i] = p[i] - a * (1.0 if lr_factors is None else lr_factors[i]) * step
    return p


def ref_schedule(s, peak, W, D, end, init):
    s = max(s, 0)
    if s <= W:
        return peak if W == 0 else init + (peak - init) * s / W
    if s >= W + D:
        return end
    return end + (peak - end) * 0.5 * (1 + math.cos(math.pi * (s - W) / D))


def run_scan(opt, params, grads):
    """All updates of ``grads`` (stacked on a leading axis) inside one jitted lax.scan: (params, state)."""

    @jax.jit
    def go(params, grads):
        def body(carry, g):
            p, s = carry
            u, s = opt.update(g, s, p)
            return (optim.apply_updates(p, u), s), None

        (p, s), _ = jax.lax.scan(body, (params, opt.init(params)), grads)
        return p, s

    return go(params, grads)


def assert_leaves_close(a, b, rtol=1e-9, atol=1e-12):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)


def leaves_close(a, b, rtol=1e-6, atol=1e-9):
    return all(np.allclose(x, y, rtol=rtol, atol=atol) for x, y in zip(a, b))


# --------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_adam_matches_reference(seed):
    rng = np.random.default_rng(seed)
    params, grads = random_tree(rng), grad_sequence(rng)
    b1, b2, eps, lr = 0.8, 0.995, 1e-7, 3e-3
    p, state = run_scan(optim.adam(lr, b1, b2, eps), to_jax(params), to_jax(grads))
    assert_leaves_close(leaves(p), ref_run(params, grads, lambda t: lr, b1, b2, eps))
    assert state.count.dtype == jnp.int32 and int(state.count) == N_STEPS
    assert jax.tree_util.tree_structure(p) == jax.tree_util.tree_structure(params)
    # Wrong answers must not match: other b2, no bias correction.
    assert not leaves_close(leaves(p), ref_run(params, grads, lambda t: lr, b1, 0.99, eps))
    assert not leaves_close(
        leaves(p), ref_run(params, grads, lambda t: lr, b1, b2, eps, bias_correction=False)
    )


def test_adam_with_schedule_matches_reference():
    rng = np.random.default_rng(2)
    params, grads = random_tree(rng), grad_sequence(rng)
    args = (1e-2, 30, 120, 1e-4, 1e-5)
    sched = optim.warmup_cosine_schedule(*args)
    p, _ = run_scan(optim.adam(sched), to_jax(params), to_jax(grads))
    assert_leaves_close(leaves(p), ref_run(params, grads, lambda t: ref_schedule(t, *args)))
    # Off-by-one in the schedule step is detectable.
    off = ref_run(params, grads, lambda t: ref_schedule(t + 1, *args))
    assert not leaves_close(leaves(p), off)


@pytest.mark.parametrize("seed", [3, 4])
def test_adamw_matches_reference(seed):
    rng = np.random.default_rng(seed)
    params, grads = random_tree(rng), grad_sequence(rng)
    lr, wd = 5e-3, 0.3
    p, _ = run_scan(optim.adamw(lr, weight_decay=wd), to_jax(params), to_jax(grads))
    assert_leaves_close(leaves(p), ref_run(params, grads, lambda t: lr, wd=wd))
    # Decoupled decay differs from an L2 term added to the gradient, and from no decay.
    assert not leaves_close(leaves(p), ref_run(params, grads, lambda t: lr, wd=wd, coupled_l2=True))
    assert not leaves_close(leaves(p), ref_run(params, grads, lambda t: lr))


def test_clip_adamw_chain_with_schedule_matches_reference():
    rng = np.random.default_rng(5)
    params, grads = random_tree(rng), grad_sequence(rng)
    norms = np.sqrt(sum(np.sum(x**2, axis=tuple(range(1, x.ndim))) for x in leaves(grads)))
    clip = float(np.median(norms))
    args = (2e-2, 20, 150, 0.0, 0.0)
    opt = optim.chain(
        optim.clip_by_global_norm(clip),
        optim.adamw(optim.warmup_cosine_schedule(*args), b1=0.85, weight_decay=1e-2),
    )
    p, state = run_scan(opt, to_jax(params), to_jax(grads))
    lr = lambda t: ref_schedule(t, *args)
    want = ref_run(params, grads, lr, b1=0.85, wd=1e-2, clip=clip)
    assert_leaves_close(leaves(p), want)
    assert isinstance(state, tuple) and len(state) == 2
    unclipped = ref_run(params, grads, lr, b1=0.85, wd=1e-2)
    assert not leaves_close(leaves(p), unclipped)


def test_scale_by_tree_gives_per_leaf_learning_rates():
    """chain(clip, adamw, scale_by_tree) == AdamW with each leaf's rate (decay included) times its factor."""
    rng = np.random.default_rng(8)
    params, grads = random_tree(rng), grad_sequence(rng)
    factors = lambda t: {"enc": Layer(w=10.0, b=1.0), "dec": (1.0, Layer(w=1.0, b=0.5)), "scale": 100.0}
    opt = optim.chain(optim.clip_by_global_norm(1.0), optim.adamw(1e-3, weight_decay=0.1),
                      optim.scale_by_tree(factors))
    p, _ = run_scan(opt, to_jax(params), to_jax(grads))
    flat = jax.tree_util.tree_leaves(factors(None))
    want = ref_run(params, grads, lambda t: 1e-3, wd=0.1, clip=1.0, lr_factors=flat)
    assert_leaves_close(leaves(p), want)
    assert not leaves_close(leaves(p), ref_run(params, grads, lambda t: 1e-3, wd=0.1, clip=1.0))


def ref_average(params, grads, lr, decay, **kw):
    """The EMA of the parameter sequence of :func:`ref_run`, started at the initial parameters."""
    avg = [x.copy() for x in leaves(params)]
    T = leaves(grads)[0].shape[0]
    for t in range(1, T + 1):
        head = jax.tree_util.tree_map(lambda g: g[:t], grads)
        p = ref_run(params, head, lr, **kw)
        avg = [decay * a + (1 - decay) * x for a, x in zip(avg, p)]
    return avg


def test_track_average_is_the_ema_of_the_iterates_and_leaves_the_updates_alone():
    rng = np.random.default_rng(11)
    params, grads = random_tree(rng), grad_sequence(rng, n=40)
    base = [optim.clip_by_global_norm(1.0), optim.adamw(1e-2, weight_decay=0.1)]
    opt = optim.chain(*base, optim.track_average(0.9))
    p, state = run_scan(opt, to_jax(params), to_jax(grads))
    plain, _ = run_scan(optim.chain(*base), to_jax(params), to_jax(grads))
    for a, b in zip(leaves(p), leaves(plain)):
        assert np.array_equal(a, b)  # the updates pass unchanged
    want = ref_average(params, grads, lambda t: 1e-2, 0.9, wd=0.1, clip=1.0)
    assert_leaves_close(leaves(optim.average_of(state)), want)
    assert not leaves_close(leaves(optim.average_of(state)), leaves(p))  # an average, not the last iterate
    assert not leaves_close(leaves(optim.average_of(state)),
                            ref_average(params, grads, lambda t: 1e-2, 0.8, wd=0.1, clip=1.0))
    with pytest.raises(ValueError, match="no parameter average"):
        optim.average_of(optim.chain(*base).init(to_jax(params)))
    with pytest.raises(ValueError, match="decay"):
        optim.track_average(1.0)


def test_jit_matches_eager_and_python_loop_matches_scan():
    rng = np.random.default_rng(6)
    params, grads = to_jax(random_tree(rng)), to_jax(grad_sequence(rng, n=5))
    opt = optim.chain(optim.clip_by_global_norm(1.0), optim.adamw(1e-2))
    update = jax.jit(opt.update)
    p_eager = p_jit = params
    s_eager = s_jit = opt.init(params)
    for t in range(5):
        g = jax.tree_util.tree_map(lambda x: x[t], grads)
        u, s_eager = opt.update(g, s_eager, p_eager)
        p_eager = optim.apply_updates(p_eager, u)
        u, s_jit = update(g, s_jit, p_jit)
        p_jit = optim.apply_updates(p_jit, u)
    p_scan, _ = run_scan(opt, params, grads)
    assert_leaves_close(leaves(p_eager), leaves(p_jit), rtol=1e-13, atol=1e-15)
    assert_leaves_close(leaves(p_eager), leaves(p_scan), rtol=1e-13, atol=1e-15)


def test_clip_leaves_small_untouched_and_scales_large_to_max_norm():
    rng = np.random.default_rng(7)
    tree = to_jax(random_tree(rng))
    norm = float(optim.global_norm(tree))
    np.testing.assert_allclose(
        norm, math.sqrt(sum(float(np.sum(x**2)) for x in leaves(tree))), rtol=1e-14
    )
    clip = optim.clip_by_global_norm(norm * 1.5)
    out, _ = clip.update(tree, clip.init(tree))
    for a, b in zip(leaves(out), leaves(tree)):
        assert np.array_equal(a, b)  # bit-exact
    max_norm = norm / 7.0
    clip = optim.clip_by_global_norm(max_norm)
    out, _ = jax.jit(clip.update)(tree, clip.init(tree))
    np.testing.assert_allclose(float(optim.global_norm(out)), max_norm, rtol=1e-14)
    for a, b in zip(leaves(out), leaves(tree)):
        np.testing.assert_allclose(a, b * (max_norm / norm), rtol=1e-14)
    zeros = jax.tree_util.tree_map(jnp.zeros_like, tree)
    out, _ = clip.update(zeros, clip.init(zeros))
    assert all(np.array_equal(x, np.zeros_like(x)) for x in leaves(out))


@pytest.mark.parametrize(
    "peak,W,D,end,init",
    [(1e-3, 100, 900, 1e-5, 0.0), (0.5, 0, 10, 0.1, 0.0), (2.0, 7, 0, 0.3, 1.0),
     (1.0, 13, 37, 0.0, 0.25), (1.0, 0, 0, 0.2, 0.0)],
)
def test_schedule_closed_form(peak, W, D, end, init):
    sched = optim.warmup_cosine_schedule(peak, W, D, end, init)
    steps = np.concatenate([np.arange(-2, W + D + 20), [10_000, 2**31 - 1]]).astype(np.int32)
    want = np.array([ref_schedule(int(s), peak, W, D, end, init) for s in steps])
    got = np.asarray(jax.jit(sched)(jnp.asarray(steps)))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert float(sched(jnp.int32(W))) == pytest.approx(peak, rel=1e-15)
    assert float(sched(jnp.int32(W + D + 1))) == end  # exactly constant afterwards
    # Scalars traced inside scan, and a plain Python int, give the same values.
    _, scanned = jax.lax.scan(lambda c, s: (c, sched(s)), 0, jnp.asarray(steps))
    np.testing.assert_allclose(np.asarray(scanned), want, rtol=1e-12, atol=1e-15)
    assert float(sched(W + 1)) == pytest.approx(ref_schedule(W + 1, peak, W, D, end, init), rel=1e-12)
    # Its numbers as jit arguments (traced: one program for every value) give the same schedule.
    traced = jax.jit(lambda s, *a: optim.warmup_cosine_schedule(*a)(s))
    got = traced(jnp.asarray(steps), peak, jnp.int32(W), jnp.int32(D), end, init)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(
    peak=st.floats(1e-6, 10.0), end=st.floats(0.0, 1.0), init=st.floats(0.0, 1.0),
    W=st.integers(0, 50), D=st.integers(0, 50), s=st.integers(-5, 200),
)
def test_schedule_closed_form_hypothesis(peak, end, init, W, D, s):
    got = float(optim.warmup_cosine_schedule(peak, W, D, end, init)(jnp.int32(s)))
    assert got == pytest.approx(ref_schedule(s, peak, W, D, end, init), rel=1e-12, abs=1e-15)


def test_schedule_wrong_answer_fails():
    sched = optim.warmup_cosine_schedule(1.0, 10, 40, 0.0)
    steps = np.arange(0, 60)
    got = np.asarray(sched(jnp.asarray(steps)))
    # Treating decay_steps as the total length (warmup included) is a different schedule.
    wrong = np.array([ref_schedule(int(s), 1.0, 10, 30, 0.0, 0.0) for s in steps])
    assert not np.allclose(got, wrong)


def test_adamw_requires_params():
    opt = optim.adamw(1e-3)
    p = {"a": jnp.ones(3)}
    with pytest.raises(ValueError):
        opt.update(p, opt.init(p), None)


def test_float32_params_keep_dtype():
    with jax.enable_x64(False):
        p = {"a": jnp.ones((2, 3), jnp.float32), "b": jnp.zeros((), jnp.float32)}
        opt = optim.chain(optim.clip_by_global_norm(0.1),
                          optim.adamw(optim.warmup_cosine_schedule(1e-2, 2, 5)))
        s = opt.init(p)
        u, s = jax.jit(opt.update)(p, s, p)
        new = optim.apply_updates(p, u)
        assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves((u, new, s[1].mu)))
        assert s[1].count.dtype == jnp.int32
