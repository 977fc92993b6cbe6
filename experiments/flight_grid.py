"""Skippy hop: the foot placement's gain and aim against plant errors (skippy.hop module doc).

    python -m experiments.flight_grid [rigid|ms] [GAINS] [AIMS]

GAINS (1/s) and AIMS (m) comma-separated (default 0,40 and -0.0145). For each pair, the shipped
profile's hop (6 s, float64, 5 ms IMU latency, the model's landing) on plants whose ankle spring
F25 is x0.90..1.10 (the controller given the same, true, model), one vmapped call: which hops
re-balance, the CoM's offset from the toe at the touchdown and at the re-engagement (mm) and the
CoM's speed at the re-engagement (m/s). ``ms``: the main springs.
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.hop_model_sweep import setup
from skippy_jax.app import skippy_run as K
from skippy_jax.skippy import hop as H

F25 = np.array([0.9, 0.94, 0.96, 0.98, 1.0, 1.02, 1.04, 1.06, 1.1])


def main(main_springs=False, gains=(0.0, 40.0), aims=(-0.0145,)):
    p, plant, tree, cfg = setup(main_springs=main_springs)
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    N = int(round(cfg.t_total / cfg.balance.control_dt))
    prof = jnp.asarray(K.default_profile(p))

    def one(a, k, aim):
        pp = p.set("springs.ankle_F25", p.springs.ankle_F25 * a)
        tr, _ = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg,
                              p_ctrl=pp, flight=(k, aim))
        m = H.hop_metrics(tr, pp, q_ref, cfg)
        i_l, i_r = jnp.argmax(tr.phase == 4), jnp.argmax(tr.phase == 3)  # touchdown, re-engagement
        cx = tr.com[:, 0] - tr.x_toe
        return m.rebalanced, cx[i_l], cx[i_r], tr.vcom[i_r, 0]

    grid = np.array([(f, k, c) for k in gains for c in aims for f in F25])
    r = jax.jit(jax.vmap(one))(*(jnp.asarray(grid[:, i]) for i in range(3)))
    ok, c_l, c_r, v_r = (np.asarray(x) for x in r)
    print("F25 x", " ".join(f"{f:.2f}" for f in F25))
    for k in gains:
        for c in aims:
            s = (grid[:, 1] == k) & (grid[:, 2] == c)
            print(f"gain {k:5.1f} 1/s aim {1e3 * c:6.1f} mm: re-balanced {''.join('1' if o else '.' for o in ok[s])}"
                  f" ({int(ok[s].sum())}/{int(s.sum())}); cx touchdown {np.round(1e3 * c_l[s], 1)} mm, "
                  f"re-engagement {np.round(1e3 * c_r[s], 1)} mm, vx there {np.round(v_r[s], 3)} m/s")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    a = sys.argv[1:]
    main(main_springs=bool(a) and a[0] == "ms",
         gains=tuple(float(x) for x in a[1].split(",")) if len(a) > 1 else (0.0, 40.0),
         aims=tuple(float(x) for x in a[2].split(",")) if len(a) > 2 else (-0.0145,))
