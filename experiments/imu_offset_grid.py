"""Skippy hop: the foot placement's aim against the IMU's constant offset (issue 11).

    python -m experiments.imu_offset_grid [AIMS] [OFFSETS] [OBSERVER_DELAYS] [T_TOTAL]

AIMS (m), OFFSETS (rad) and OBSERVER_DELAYS (s) comma-separated (defaults: the shipped aim; -17.5..
+17.5 mrad; the model's hop.observer_delay; T_TOTAL s, default hop.t_total). For each aim and delay, the shipped profile's rigid
hop (6 s, float64, 5 ms IMU latency, the model's landing and flight gain, the settled start of
``HopConfig.settled_start``) under each IMU offset (skippy_jax.signals.faults), one vmapped call
per delay: which hops re-balance, the CoM's offset from the toe at the touchdown (mm), the final
q10 (mm) and the observer's estimate at the start and the end (mm).
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.hop_model_sweep import setup
from skippy_jax.app import skippy_run as K
from skippy_jax.signals import faults as FL
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import hop as H

OFFSETS = (-0.0175, -0.012, -0.006, 0.0, 0.006, 0.012, 0.0175)


def main(aims=None, offsets=OFFSETS, delays=None, t_total=None):
    p, plant, tree, cfg0 = setup(main_springs=False)
    aims = aims or (float(np.asarray(p.hop.flight_cx)),)
    delays = delays or (cfg0.balance.observer_delay,)
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    N = int(round((t_total or cfg0.t_total) / cfg0.balance.control_dt))
    prof = jnp.asarray(K.default_profile(p))
    grid = np.array([(c, o) for c in aims for o in offsets])
    for od in delays:
        cfg = H.HopConfig.from_params(p, balance=SC.BalanceConfig.from_params(p, observer_delay=od),
                                      t_total=t_total or cfg0.t_total)

        def one(aim, off, cfg=cfg):
            tr, _ = H.skippy_loop(plant, tree.obj, p, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg,
                                  faults=FL.Faults(imu_offset=off), flight=(cfg.flight_gain, aim))
            m = H.hop_metrics(tr, p, q_ref, cfg)
            return m.rebalanced, m.fell, m.cx_touchdown, m.final_q10, tr.cxo[0], tr.cxo[-1]

        r = [np.asarray(x) for x in jax.jit(jax.vmap(one))(jnp.asarray(grid[:, 0]), jnp.asarray(grid[:, 1]))]
        ok, fell, cxt, q10, c0, c1 = r
        print(f"observer delay {od} s; IMU offsets (mrad) {np.round(1e3 * np.asarray(offsets), 1)}")
        for c in aims:
            s = grid[:, 0] == c
            print(f"  aim {1e3 * c:6.1f} mm: re-balanced {''.join('1' if o else ('F' if f else '.') for o, f in zip(ok[s], fell[s]))}"
                  f" ({int(ok[s].sum())}/{int(s.sum())}); cx touchdown {np.round(1e3 * cxt[s], 1)} mm; "
                  f"final q10 {np.round(1e3 * q10[s], 1)} mm; estimate start {np.round(1e3 * c0[s], 2)} end "
                  f"{np.round(1e3 * c1[s], 2)} mm", flush=True)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    a = sys.argv[1:]
    fl = lambda i: tuple(float(x) for x in a[i].split(",")) if len(a) > i and a[i] else None  # noqa: E731
    main(aims=fl(0), offsets=fl(1) or OFFSETS, delays=fl(2), t_total=(fl(3) or (None,))[0])
