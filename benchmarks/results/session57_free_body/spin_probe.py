"""catch.physics_frame on the object alone (MJX implicitfast, our fluid, the gyroscopic correction on/off) against
MuJoCo C: implicitfast with its own ellipsoid fluid, and RK4 at dt/10 (reference). |w| spin rad/s, 1.5 s."""
import sys
import numpy as np, mujoco, jax, jax.numpy as jnp
from mujoco import mjx
from sims import catch, aero, free_body
jax.config.update("jax_default_matmul_precision", "highest")
name = sys.argv[1]; w0 = float(sys.argv[2]); fluid = sys.argv[3] == "1"
arm = catch.scene_arm()
xml = catch.scene_mjcf(name, arm, with_arm=False)
wdir = np.random.default_rng(int(sys.argv[4]) if len(sys.argv) > 4 else 0).normal(size=3); wdir /= np.linalg.norm(wdir)
def qm(q):
    r = np.zeros(9); mujoco.mju_quat2Mat(r, np.asarray(q, np.float64)); return r.reshape(3, 3)
m0 = mujoco.MjModel.from_xml_string(xml)
def stats(qpos, qvel):
    Ri = qm(m0.body_iquat[1]); wi = Ri.T @ qvel[3:6]; I = m0.body_inertia[1]
    return 0.5 * np.sum(I * wi**2), np.linalg.norm(qm(qpos[3:7]) @ Ri @ (I * wi))
def start(m):
    d = mujoco.MjData(m); d.qpos[:3] = (0, 0, 2.0); d.qvel[:3] = (5, 0, 3); d.qvel[3:6] = w0 * wdir
    return d
rows = {}
for integ, sub in (("RK4", 10), ("implicitfast", 1)):
    m = mujoco.MjModel.from_xml_string(xml.replace('integrator="implicitfast"', f'integrator="{integ}"'))
    m.opt.timestep /= sub
    if fluid:
        m.opt.density = 1.2; m.opt.viscosity = 1.8e-5
    d = start(m); tr = [(d.qpos.copy(), d.qvel.copy())]
    for k in range(900 * sub):
        mujoco.mj_step(m, d)
        if (k + 1) % (5 * sub) == 0:
            tr.append((d.qpos.copy(), d.qvel.copy()))
    rows[f"C {integ} dt/{sub}"] = tr
params = aero.params_from_model(m0, 1, density=1.2 if fluid else 0.0, viscosity=1.8e-5 if fluid else 0.0, wind=np.zeros(3))
mx = mjx.put_model(m0)
orig = free_body.implicit_gyroscopic_torque
for corr in (False, True):
    free_body.implicit_gyroscopic_torque = orig if corr else (lambda *a: jnp.zeros(3))
    dx = mjx.put_data(m0, start(m0))
    f = jax.jit(lambda dx: jax.lax.scan(lambda c, _: (catch.physics_frame(mx, params, c),) * 2, dx, None, length=180)[1])
    out = f(dx)
    qp = np.concatenate([np.asarray(dx.qpos)[None], np.asarray(out.qpos)]).astype(np.float64)
    qv = np.concatenate([np.asarray(dx.qvel)[None], np.asarray(out.qvel)]).astype(np.float64)
    rows[f"MJX physics_frame corr={corr}"] = list(zip(qp, qv))
ref = rows["C RK4 dt/10"]
e0, l0 = stats(*ref[0])
print(f"{name} w0={w0} fluid={fluid}: E/E0, L/L0 at 0.5/1.0/1.5 s; pos err vs ref at 1.5 s (m); max |w| err (rad/s)")
for k, tr in rows.items():
    cells = []
    for f_ in (60, 120, 180):
        e, l = stats(*tr[f_]); cells.append(f"{e/e0:7.3f} {l/l0:6.3f}")
    perr = np.linalg.norm(tr[180][0][:3] - ref[180][0][:3])
    werr = max(np.linalg.norm(tr[i][1][3:6] - ref[i][1][3:6]) for i in range(181))
    print(f"  {k:28s}", " | ".join(cells), f"| {perr:.2e} | {werr:.3g}")
