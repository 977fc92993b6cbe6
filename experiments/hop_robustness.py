"""How robust is a hop's landing? Perturb the profile and the landing gains, run them as one
vmapped batch, count the hops that re-balance.

``python -m experiments.hop_robustness [--main-springs] [--n 12] [--dv 0.2] [--dg 0.2] [--seed 0]``:
the model's default profile and landing gains (``app.skippy_run.default_profile``,
``app.skippy_run.default_landing``); hop 0 unperturbed, the others with N(0, ``dv``) V added to every
profile sample and each gain scaled by U(1 -+ ``dg``). 6 s hops, float64, the MJX plant, 5 ms IMU
latency. Prints one line per hop and the count. Measured (2-core CPU, ~70 s each): rigid 9 of 12,
main springs 5 of 12 re-balanced (seed 0).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(prog="hop_robustness")
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--dv", type=float, default=0.2, help="std of the profile perturbation, V")
    ap.add_argument("--dg", type=float, default=0.2, help="relative gain perturbation (uniform)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import plant as SP
    from skippy_jax.app import skippy_run as K

    p = skippy_jax.load("models/skippy2d.toml", **({"springs.main_enabled": True} if a.main_springs else {}))
    ky, kd, t_land = K.default_landing(p)
    prof = K.default_profile(p)
    bc = SC.BalanceConfig.from_params(p, imu_latency=5e-3, observer_delay=float(np.asarray(p.hop.observer_delay)))
    cfg = H.HopConfig.from_params(p, balance=bc)  # the model's [hop]: t_total, t_land, gains
    plant, tree = SP.build_skippy_plant(p), SC.build_controller_tree(p)
    rng = np.random.default_rng(a.seed)
    k = prof.size
    X = np.tile(np.concatenate([prof, [ky, kd]]), (a.n, 1))
    X[1:, :k] += a.dv * rng.standard_normal((a.n - 1, k))
    X[1:, k:] *= 1.0 + a.dg * rng.uniform(-1.0, 1.0, (a.n - 1, 2))
    f = jax.jit(jax.vmap(lambda x: H.hop_rollout(plant, tree, p, x[:k], config=cfg, yield_gain=x[k],
                                                 yield_damping=x[k + 1])[1]))
    t0 = time.time()
    m = jax.tree_util.tree_map(np.asarray, f(jnp.asarray(X)))
    print(f"# main_springs={a.main_springs} n={a.n} dv={a.dv} V dg={a.dg} t_land={t_land} s "
          f"({time.time() - t0:.0f} s, {jax.devices()[0].device_kind})")
    for i in range(a.n):
        print(f"{i:3d} yield_gain {X[i, k]:.4f} damping {X[i, k + 1]:.4f}: v_takeoff {m.v_takeoff[i]:.3f} "
              f"lift-off {m.vz_liftoff[i]:.3f} m/s, rebalanced {bool(m.rebalanced[i])}, fell {bool(m.fell[i])}, "
              f"bounce {m.max_toe_after_landing[i] * 100:.2f} cm, max |V| cmd {m.max_abs_voltage_cmd[i]:.1f} V")
    print(f"rebalanced {int(m.rebalanced.sum())} of {a.n}")


if __name__ == "__main__":
    main()
