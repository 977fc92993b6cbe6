"""A robust cross-entropy search of a hop profile: every candidate run as a whole hop under the
same perturbed copies (common random numbers), scored by its mean ``hop_score``, then checked on
``verify_robust``'s 200 perturbed hops (independent draws) with the window table.

Issue 14's ``--robust`` goal for the main springs: the re-aimed profile
(``experiments.aim_touchdown``) re-balances 184/200; the profile noise (N(0, 0.2 V) on every sample)
spreads the touchdown over about the landing's window. The gradient's ``--robust`` averages only
the push (the closed loop is not on its path); this searches on the whole hop, landing included,
under the same profile noise and landing-gain scaling as ``verify_robust`` (the IMU latency at 5 ms:
it is static, one compile per value).

    python3 -m experiments.robust_cem OUT.json [--rigid] [--start V,V,...] [--t-land 0.1]
        [--samples 32] [--copies 32] [--elite 6] [--iters 6] [--std 0.25] [--seed 3] [--gains]

Meant for the GPU (each iteration is one vmapped call of samples x copies 6 s hops). The product's
path to the same search is ``skippy optimise skippy2d --objective hop --optimizer cem --robust N``
(``optimise.run.cem_optimise``: the target's own metric in the score, std 0.3 V); this script is the
recorded provenance of the shipped main-springs profile (``hop_score``, std 0.25 V) and adds the
window table of its ``verify_robust``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

# experiments.aim_touchdown --dcx 0.0075 --t-land 0.1 (README, Co-design): 184/200
AIMED_MAIN_SPRINGS = [5.753, -7.389, 11.806, 10.135, 14.047, 14.228, 10.507, 2.464, -1.232, 15.473, 22.178]


def main(argv=None):
    ap = argparse.ArgumentParser(prog="robust_cem")
    ap.add_argument("out")
    ap.add_argument("--rigid", action="store_true", help="rigid links (default: the main springs)")
    ap.add_argument("--start", help="comma-separated samples (V); default the re-aimed main-springs profile "
                                    "(rigid: the model's)")
    ap.add_argument("--t-land", type=float, default=0.1, help="s, the landing phase (searched and checked)")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--copies", type=int, default=32, help="hops per candidate: the nominal and copies - 1 perturbed")
    ap.add_argument("--elite", type=int, default=6)
    ap.add_argument("--iters", type=int, default=6)
    ap.add_argument("--std", type=float, default=0.25, help="V, the search's initial std of every sample")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--gains", action="store_true", help="search the landing gains too (std 10 %%)")
    ap.add_argument("--verify", type=int, default=200, help="verify_robust's hops (0: none)")
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.app import skippy_run as K
    from skippy_jax.optimise import cem
    from skippy_jax.optimise import hop as OH
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    from experiments.robust_window import window_table

    ms = not a.rigid
    key = "hop.profile_main_springs" if ms else "hop.profile"
    land = "hop.t_land_main_springs" if ms else "hop.t_land"
    base = {"springs.main_enabled": ms, land: a.t_land}
    p = skippy_jax.load("models/skippy2d.toml", **base)
    start = (np.array([float(v) for v in a.start.split(",")]) if a.start else
             np.array(AIMED_MAIN_SPRINGS) if ms else np.asarray(K.default_profile(p)))
    p = skippy_jax.load("models/skippy2d.toml", **base, **{key: start.tolist()})
    plant, tree = SP.build_skippy_plant(p), SC.build_controller_tree(p)
    bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
    cfg = H.HopConfig.from_params(p, balance=bc)  # the model's landing, flight and braking current
    ky, kd, _ = K.default_landing(p)
    mean = np.concatenate([start, [ky, kd]]) if a.gains else start
    std = np.concatenate([np.full(start.shape, a.std), [0.1 * ky, 0.1 * kd]]) if a.gains else np.full(start.shape, a.std)
    t0 = time.time()
    hist = []

    def log(i, c, m, x):
        hist.append({"iter": i, "best_cost": float(c), "seconds": time.time() - t0, "x": np.round(x, 4).tolist()})
        print(f"iter {i}: best mean cost {c:.4f} (nominal: lift-off {float(m.vz_liftoff):.4f} m/s, re-balanced "
              f"{bool(m.rebalanced)}, touchdown {float(m.cx_touchdown) * 1e3:.1f} mm) {time.time() - t0:.0f} s\n"
              f"  best {np.round(x, 3).tolist()}", flush=True)

    x, m, costs = cem.search_profile(plant, tree, p, mean, std, n_samples=a.samples, n_elite=a.elite,
                                     iters=a.iters, seed=a.seed, config=cfg, log=log, score=cem.hop_score,
                                     landing_gains=a.gains, perturb=a.copies - 1, perturb_V=0.2,
                                     perturb_gain=0.2, common=True, keep_start=True)
    t_search = time.time() - t0
    prof = np.round(x[:start.size], 3).tolist()
    over = {**base, key: prof}
    if a.gains:
        over.update({("hop.yield_gain_main_springs" if ms else "hop.yield_gain"): float(x[-2]),
                     ("hop.yield_damping_main_springs" if ms else "hop.yield_damping"): float(x[-1])})
    pd = skippy_jax.load("models/skippy2d.toml", **over)
    out = {"main_springs": ms, "t_land": a.t_land, "start": start.tolist(), "profile": prof, "overrides": over,
           "search": {"samples": a.samples, "copies": a.copies, "elite": a.elite, "iters": a.iters, "std": a.std,
                      "seed": a.seed, "gains": a.gains, "seconds": t_search, "best_cost": costs, "history": hist},
           "device": str(jax.devices()[0].device_kind)}
    json.dump(out, open(a.out, "w"), indent=1)  # written after each stage: a cut run keeps what it did
    t1 = time.time()
    v = OH.verify_hop(pd, 1.0, target="v_liftoff" if ms else "v_takeoff")
    out["verified"] = {k: (x if isinstance(x, (bool, str, list)) else float(x)) for k, x in v.items()}
    print(f"whole hop ({time.time() - t1:.0f} s): lift-off vz {v['vz_liftoff']:.4f} m/s, re-balanced {v['rebalanced']}, "
          f"touchdown {v['cx_touchdown'] * 1e3:.2f} mm, ok {v['ok']} {v.get('failed', [])}", flush=True)
    json.dump(out, open(a.out, "w"), indent=1)
    if a.verify:
        t2 = time.time()
        r = OH.verify_robust(pd, n=a.verify, trials=True)
        tr = r.pop("trials")
        out["robust"], out["window"] = r, window_table(tr["cx_touchdown"], tr["rebalanced"])
        out["robust_seconds"] = time.time() - t2
        print(f"verify_robust ({time.time() - t2:.0f} s): {r['rebalanced']}/{r['n']} re-balanced, {r['fell']} fell; "
              f"window {out['window']}", flush=True)
    json.dump(out, open(a.out, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
