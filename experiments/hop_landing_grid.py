"""Skippy hop: the landing phase's length and gains against plant errors (README "Which fault fells it").

For each t_land (s, comma-separated; static, one compile each) and each yield gain pair (k_y, k_d),
11 plant variants (ankle F25 x0.92..1.06, torso mass x0.95..1.05, the controller given the true
model), one vmapped call per t_land. Prints Y/. (re-balanced) and the highest toe point after the
re-engagement (mm) per variant.

    python -m experiments.hop_landing_grid 0.2,0.35[,0.5] [ms]
"""
import sys, itertools, dataclasses, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.app import skippy_run as K
from skippy_jax.skippy import hop as H, control as SC
ms = len(sys.argv) > 2 and sys.argv[2] == "ms"
p = skippy_jax.load("skippy2d", **({"springs.main_enabled": True} if ms else {}))
plant, tree = K._models(p)
bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
prof = jnp.asarray(K.default_profile(p)); q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
f25 = float(np.asarray(p.springs.ankle_F25)); tm = float(np.asarray(p.dyn.torso_m))
variants = [(a, 1.0) for a in (0.92, 0.94, 0.96, 0.98, 1.0, 1.02, 1.04, 1.06)] + [(1.0, 0.95), (1.0, 0.97), (1.0, 1.05)]
gains = [(0.1, 0.01), (0.1, 0.03), (0.2, 0.03), (0.05, 0.05), (0.2, 0.08)]
for t_land in [float(x) for x in sys.argv[1].split(",")]:
    cfg = H.HopConfig.from_params(p, balance=bc, t_land=t_land)
    N = int(round(cfg.t_total / 1e-3))
    def one(a, b, ky, kd):
        pp = p.set("springs.ankle_F25", f25 * a).set("dyn.torso_m", tm * b)
        tr, ref = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg, p_ctrl=pp,
                                yield_gain=ky, yield_damping=kd)
        m = H.hop_metrics(tr, pp, q_ref, cfg)
        after = tr.phase == 3
        return m.rebalanced, jnp.max(jnp.where(after, tr.toe_z, -1.0))
    rows = [(a, b, ky, kd) for (ky, kd) in gains for (a, b) in variants]
    A = [jnp.asarray([r[i] for r in rows]) for i in range(4)]
    ok, toe = (np.asarray(x) for x in jax.jit(jax.vmap(one))(*A))
    for gi, (ky, kd) in enumerate(gains):
        sl = slice(gi * len(variants), (gi + 1) * len(variants))
        print(f"t_land {t_land} ky {ky} kd {kd}: ok {ok[sl].sum()}/{len(variants)} " +
              " ".join(f"{'Y' if o else '.'}{1e3*t:.0f}" for o, t in zip(ok[sl], toe[sl])), flush=True)
