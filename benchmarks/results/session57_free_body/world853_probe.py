"""Replay banana world 853 (seed 0) with a checkpoint on this CPU: where does it go non-finite?"""
import sys
import jax, numpy as np
jax.config.update("jax_default_matmul_precision", "highest")
from sims import catch, throws
ck = sys.argv[1]
world = int(sys.argv[2]) if len(sys.argv) > 2 else 853
scene = catch.build("banana")
pred = catch.predictor("nae", scene.config.horizon, checkpoint=ck)
run = catch.make_runner(scene, pred, final_state=True)
keys = throws.world_keys(0, world, 1)
rec, worlds, st = run(keys)
out = catch.classify(rec, worlds, scene.config, scene.arm)
print("outcome", out, catch.CAUSES[out[0]] if out[0] >= 0 else "caught")
for name in rec._fields:
    x = np.asarray(getattr(rec, name))[0]
    bad = ~np.isfinite(x.reshape(x.shape[0], -1)).all(1) if x.dtype.kind == "f" else np.zeros(len(x), bool)
    print(name, "first non-finite frame", np.flatnonzero(bad)[:3])
tgt = np.asarray(rec.target)[0]; have = np.asarray(rec.have)[0]
print("have frames", np.flatnonzero(have)[:3], "target range", np.nanmin(tgt, 0), np.nanmax(tgt, 0))
np.set_printoptions(precision=3, suppress=True, linewidth=200)
q = np.asarray(rec.qpos)[0]; v = np.asarray(rec.obj_vel)[0]; p = np.asarray(rec.obj_pos)[0]; c = np.asarray(rec.centre)[0]
lat = np.asarray(rec.latched)[0]
for f in range(136, 149):
    print(f, "obj", p[f], "|v|", np.linalg.norm(v[f]), "centre", c[f], "latched", lat[f], "arm q", q[f, 7:])
qq = q[:, 3:7]
for f in range(0, 148, 4):
    a, b = qq[f], qq[f + 1]
    dot = abs(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    print(f, "rotation per frame deg", np.degrees(2 * np.arccos(min(1, dot))), "obj", p[f], "|v|", np.linalg.norm(v[f]))
d = np.linalg.norm(p - c, axis=1)
print("closest to basket centre: frame", d.argmin(), d.min())
