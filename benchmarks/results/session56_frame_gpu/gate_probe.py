"""Session 56's probe: do models in the throw's frame lose catches because they say nothing before the 9th frame?

    python benchmarks/results/session56_frame_gpu/gate_probe.py OBJECT WORLDS PREDICTOR CHECKPOINT GATE
    e.g. ... banana 4,30 nae OLD_nae_Banana.npz 9

Runs the loop (the defaults, seed 0) on the listed worlds with the predictor's estimates hidden (``valid``
False) for its first GATE frames, and prints each world's outcome.
"""
import sys, numpy as np, jax, jax.numpy as jnp
from sims import catch, throws
obj, idx = sys.argv[1], [int(x) for x in sys.argv[2].split(',')]
name, ck = sys.argv[3], sys.argv[4]
gate = int(sys.argv[5])
scene = catch.build(obj, catch.CatchConfig())
base = catch.predictor(name, catch.CatchConfig().horizon, checkpoint=ck)
def init(p, w):
    return (base.init(p, w), jnp.zeros((), jnp.int32))
def step(p, s, t, pos, rot):
    inner, n = s
    inner, times, pts, valid = base.step(p, inner, t, pos, rot)
    return (inner, n + 1), times, pts, valid & (n + 1 >= gate)
pred = catch.Predictor(name, base.params, init, step)
runner = catch.make_runner(scene, pred)
keys = throws.world_keys(0, 0, max(idx) + 1)[np.array(idx)]
rec, worlds = runner(keys)
got = catch.classify(rec, worlds, scene.config, scene.arm)
print(obj, name, ck, 'gate', gate, dict(zip(idx, catch.outcome_names(got))))
