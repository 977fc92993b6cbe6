"""Skippy hop: which plant values re-balance (README "Which fault fells it").

The ankle spring F25 x0.90..1.10 and the torso mass x0.95..1.05 on the plant AND in the controller
(the true model: p_ctrl = the perturbed plant), the shipped profile and landing, one vmapped call of
19 hops (float64, 6 s). Prints, per variant, the CoM offset from the toe at the touchdown and at the
re-engagement, the CoM speed then, vx/vz at the end of the push and whether it re-balanced.

    python -m experiments.hop_model_sweep

:func:`variant_hop` is the one hop of a plant variant, shared with experiments.hop_landing_grid.
"""
import numpy as np
import jax
import jax.numpy as jnp

import skippy_jax
from skippy_jax.app import skippy_run as K
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import hop as H


def setup(main_springs=False, **hop):
    """(p, plant, tree, cfg): the shipped skippy2d, its hop config with ``hop`` fields overridden."""
    p = skippy_jax.load("skippy2d", **({"springs.main_enabled": True} if main_springs else {}))
    plant, tree = K._models(p)
    bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
    return p, plant, tree, H.HopConfig.from_params(p, balance=bc, **hop)


def variant_hop(p, plant, tree, cfg, f25_scale, torso_m_scale, yield_gain=None, yield_damping=None):
    """(trajectory, metrics) of the shipped profile's hop on ``p`` with the ankle F25 and the torso
    mass scaled, the controller given the same (true) model. Traceable in the scales and gains."""
    pp = p.set("springs.ankle_F25", p.springs.ankle_F25 * f25_scale).set("dyn.torso_m", p.dyn.torso_m * torso_m_scale)
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    N = int(round(cfg.t_total / cfg.balance.control_dt))
    tr, _ = H.skippy_loop(plant, tree.obj, pp, jnp.asarray(K.default_profile(p)), u=jnp.full((N,), q_ref),
                          q_ref=q_ref, config=cfg, p_ctrl=pp, yield_gain=yield_gain, yield_damping=yield_damping)
    return tr, H.hop_metrics(tr, pp, q_ref, cfg)


def main():
    p, plant, tree, cfg = setup()
    i_end = int(round((cfg.t_balance + cfg.t_push) / cfg.balance.control_dt)) + 5  # 5 ms after the push

    def one(a, b):
        tr, m = variant_hop(p, plant, tree, cfg, a, b)
        i_l, i_r = jnp.argmax(tr.phase == 4), jnp.argmax(tr.phase == 3)  # touchdown, re-engagement
        cx = tr.com[:, 0] - tr.x_toe
        return jnp.stack([cx[i_l], cx[i_r], tr.vcom[i_r, 0], m.rebalanced.astype(float), tr.vcom[i_end, 0],
                          tr.vcom[i_end, 1]])

    a = np.r_[np.linspace(0.9, 1.1, 11), np.ones(8)]
    b = np.r_[np.ones(11), np.linspace(0.95, 1.05, 8)]
    r = np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(a), jnp.asarray(b)))
    for ai, bi, ri in zip(a, b, r):
        print(f"F25 x{ai:.3f} torso_m x{bi:.3f}: cx land {1e3*ri[0]:7.2f} mm, reb {1e3*ri[1]:7.2f} mm, "
              f"vx reb {ri[2]:6.3f}, vx/vz push end {ri[4]:6.3f}/{ri[5]:5.3f}  ok {ri[3]:.0f}")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
