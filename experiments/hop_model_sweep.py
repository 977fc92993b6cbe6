"""Skippy hop: which plant values re-balance (README "Which fault fells it").

The ankle spring F25 x0.90..1.10 and the torso mass x0.95..1.05 on the plant AND in the controller
(the true model: p_ctrl = the perturbed plant), the shipped profile and landing, one vmapped call of
19 hops (float64, 6 s). Prints, per variant, the CoM offset from the toe at the touchdown and at the
re-engagement, the CoM speed then, vx/vz at the end of the push and whether it re-balanced.

    python -m experiments.hop_model_sweep
"""
import sys, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.app import skippy_run as K
from skippy_jax.skippy import hop as H, control as SC
p = skippy_jax.load("skippy2d")
plant, tree = K._models(p)
bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
cfg = H.HopConfig.from_params(p, balance=bc)
prof = jnp.asarray(K.default_profile(p)); q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
N = int(round(cfg.t_total / 1e-3))
f25 = float(np.asarray(p.springs.ankle_F25)); tm = float(np.asarray(p.dyn.torso_m))
def one(a, b):
    pp = p.set("springs.ankle_F25", f25 * a).set("dyn.torso_m", tm * b)
    tr, ref = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg, p_ctrl=pp)
    m = H.hop_metrics(tr, pp, q_ref, cfg)
    ph = tr.phase
    i_l = jnp.argmax(ph == 4); i_r = jnp.argmax(ph == 3)
    cx = tr.com[:, 0] - tr.x_toe
    i_lo = 200 + 240 + 5
    return jnp.stack([cx[i_l], cx[i_r], tr.vcom[i_r, 0], m.rebalanced.astype(float), tr.vcom[i_lo, 0], tr.vcom[i_lo, 1], tr.q4[200]])
a = np.r_[np.linspace(0.9, 1.1, 11), np.ones(8)]
b = np.r_[np.ones(11), np.linspace(0.95, 1.05, 8)]
r = np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(a), jnp.asarray(b)))
for ai, bi, ri in zip(a, b, r):
    print(f"F25 x{ai:.3f} torso_m x{bi:.3f}: cx land {1e3*ri[0]:7.2f} mm, reb {1e3*ri[1]:7.2f} mm, vx reb {ri[2]:6.3f}, vx/vz push end {ri[4]:6.3f}/{ri[5]:5.3f}  ok {ri[3]:.0f}")
