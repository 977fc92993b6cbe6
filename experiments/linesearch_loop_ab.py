"""The planar step's line search written out (physics.mjx_planar.LINESEARCH_LOOP = False, the default)
against one fori_loop copy (True): the 1 s planar hop (batch 2, every metric) compiled twice each, alternated
in one process, and the two hops' CoM trajectories compared. ``python -m experiments.linesearch_loop_ab``."""
import time, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import skippy_jax as sj
import skippy_jax.physics.mjx_planar as MP
from skippy_jax.skippy import control as SC, hop as H, plant as SP
p = sj.load("models/skippy2d.toml"); plant = SP.build_skippy_plant(p, step="planar"); tree = SC.build_controller_tree(p)
ref = SC.reference_state(plant, p, SC.REFERENCE_Q10); prof = jnp.asarray(H.DEFAULT_PROFILE); cfg = H.HopConfig(t_total=1.0)
res = {}
for rep in range(2):
    for flag in (False, True):
        MP.LINESEARCH_LOOP = flag
        f = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref))
        t0 = time.perf_counter(); lo = jax.jit(f).trace(jnp.ones(2)).lower(); t1 = time.perf_counter(); c = lo.compile(); t2 = time.perf_counter()
        tr, m = c(jnp.ones(2)); t3 = time.perf_counter()
        res[flag] = (np.asarray(tr.com), float(m.v_takeoff[0]))
        print("loop" if flag else "unrolled", f"trace+lower {t1-t0:.2f} xla {t2-t1:.2f} run {t3-t2:.2f} v_takeoff {res[flag][1]:.15f}", flush=True)
print("max |com difference| over the 1 s hop (m):", float(np.max(np.abs(res[True][0] - res[False][0]))))
