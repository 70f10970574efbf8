"""GPU: non-finite gradients and non-PD covariances at saved NAE-DF training states, old vs this tree's code."""
import sys, json, time
import jax, jax.numpy as jnp, numpy as np
from jaxnae import train, losses, augment, nae_df, linalg
print("linalg has full_precision:", hasattr(linalg, "full_precision"), flush=True)
for run_dir in sys.argv[1:]:
    t0 = time.time()
    cfg = train.Config(**json.load(open(f"{run_dir}/config.json")))._replace(data=".gpu/data/origin")
    params, mconf, meta = train.load_params(f"{run_dir}/last.f16.npz")
    tr, val, _ = train.load_training_data(cfg)
    td = train.prepare(tr.trajectories, cfg.causal_window, cfg.orientation_input)
    lconf, aconf, pivot, n = train.loss_config(cfg), train.augment_config(cfg), train.pivot_of(td), int(td.inputs.shape[0])

    def throw_of(idx, key):
        rot, shift = augment.sample(key, aconf)
        return losses.Throw(inputs=augment.transform_states(td.inputs[idx], rot, pivot, shift),
                            targets=augment.transform_states(td.targets[idx], rot, pivot, shift),
                            position=augment.transform_positions(td.position[idx], rot, pivot, shift),
                            dts=td.dts[idx], mask=td.mask[idx], length=td.length[idx], rotation=None)

    def one(p, idx, key):
        k_aug, k_split = jax.random.split(key)
        throw = throw_of(idx, k_aug)
        f = lambda p: losses.total(lconf, losses.nae_df_terms(p, lconf, mconf.filter, throw, k_split, mconf))
        l, g = jax.value_and_grad(f)(p)
        gfin = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(g)]))
        _, forced, _ = losses.nae_terms(p.nae, lconf, throw, k_split, mconf)
        filt = nae_df.filter_observed(p, mconf.filter, throw.inputs, throw.position, throw.dts, forced)
        chol_nan = jnp.sum(jnp.isnan(jax.vmap(linalg.cholesky)(filt.cov)).any(axis=(1, 2)) * throw.mask)
        return jnp.isfinite(l), gfin, chol_nan

    f = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))
    tot = np.zeros(3)
    for rep in range(8):
        keys = jax.random.split(jax.random.PRNGKey(rep), n)
        lf, gf, cn = map(np.asarray, f(params, jnp.arange(n), keys))
        tot += [(~lf).sum(), (~gf).sum(), (cn > 0).sum()]
    print(run_dir, "epoch", meta.get("epoch"), f"throws x 8 keys = {8 * n}: loss non-finite {int(tot[0])}, grad "
          f"non-finite {int(tot[1])}, throws with a non-PD filtered covariance {int(tot[2])} ({time.time() - t0:.0f} s)",
          flush=True)
