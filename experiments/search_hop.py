"""Search a hop profile over whole hops (landing included) with the cross-entropy method.

``python -m experiments.search_hop [--main-springs] [--samples N] [--iters K] [--start CSV]
[--std V] [--seed S] [--out DIR]``: runs :func:`skippy_jax.optimise.cem.search_profile` on
models/skippy2d.toml (float64, the MJX plant, touchdown re-engagement, 5 ms IMU latency) and writes
``DIR/profile.csv`` (header ``V``: ``skippy simulate ... --command hop --profile``) and
``DIR/search.json`` (the best cost per iteration, the best hop's metrics, the device). Batched:
meant for the GPU (each iteration is one vmapped call of ``--samples`` hops).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(prog="search_hop")
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--elite", type=int, default=16)
    ap.add_argument("--iters", type=int, default=8)
    ap.add_argument("--start", help="CSV profile (header V) or comma-separated samples (V) for the mean; "
                                    "default the model's default profile")
    ap.add_argument("--std", type=float, default=3.0, help="initial std of every sample, V")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--score", choices=("hop", "landing"), default="hop",
                    help="hop.hop_score (default) or hop.landing_score (take-off held, touchdown posture guided)")
    ap.add_argument("--landing", choices=("none", "yield"), default="none",
                    help="the landing phase after the touchdown (hop.HopConfig.landing)")
    ap.add_argument("--t-land", type=float, default=0.2, help="its duration, s")
    ap.add_argument("--gains", default=None,
                    help="yield_gain,yield_damping ((m/s)/rad, (m/s)/(rad/s)): searched with the profile "
                         "from this start (std --gain-std); needs --landing")
    ap.add_argument("--gain-std", default="0.05,0.01")
    ap.add_argument("--t-total", type=float, default=4.0)
    ap.add_argument("--perturb", type=int, default=0,
                    help="robust search: each candidate also run this many times perturbed (cost: the mean)")
    ap.add_argument("--perturb-v", type=float, default=0.2, help="perturbation std of every sample, V")
    ap.add_argument("--perturb-gain", type=float, default=0.2, help="relative perturbation of the gains (uniform)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.skippy import hop as H
    from skippy_jax.optimise import cem
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import plant as SP
    from skippy_jax.app import skippy_run as K

    over = dict(kv.split("=", 1) for kv in a.set)
    over = {k: (v.lower() == "true" if v.lower() in ("true", "false") else float(v)) for k, v in over.items()}
    if a.main_springs:
        over["springs.main_enabled"] = True
    p = skippy_jax.load("models/skippy2d.toml", **over)
    if a.start and not Path(a.start).exists():  # comma-separated samples
        mean = np.array([float(v) for v in a.start.split(",")])
    else:
        mean = K.load_profile(a.start) if a.start else K.default_profile(p)
    plant = SP.build_skippy_plant(p)
    tree = SC.build_controller_tree(p)
    bc = SC.BalanceConfig.from_params(p, imu_latency=0.005,
                                      observer_delay=float(np.asarray(p.hop.observer_delay)))
    fc = H.HopConfig.from_params(p)  # the model's foot placement and flight brake (its *_main_springs with them)
    cfg = H.HopConfig(balance=bc, landing=a.landing, t_land=a.t_land, t_total=a.t_total,
                      flight_gain=fc.flight_gain, flight_cx=fc.flight_cx,
                      flight_brake_current=fc.flight_brake_current)
    std = np.full(mean.shape, a.std)
    if a.gains:
        mean = np.concatenate([mean, [float(v) for v in a.gains.split(",")]])
        std = np.concatenate([std, [float(v) for v in a.gain_std.split(",")]])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()

    def log(i, c, m, x):
        print(f"iter {i}: best cost {c:.4f}  vz_liftoff {float(m.vz_liftoff):.3f} v_takeoff "
              f"{float(m.v_takeoff):.3f} rebalanced {bool(m.rebalanced)} fell {bool(m.fell)} "
              f"bounce {float(m.max_toe_after_landing) * 1e2:.2f} cm final_cx {float(m.final_cx) * 1e3:.2f} mm cx_touchdown {float(m.cx_touchdown) * 1e3:.1f} mm  "
              f"({time.time() - t0:.0f} s)\n  best {np.round(x, 4).tolist()}", flush=True)

    x, m, hist = cem.search_profile(plant, tree, p, mean, std, n_samples=a.samples,
                                    n_elite=a.elite, iters=a.iters, seed=a.seed, config=cfg, log=log,
                                    score=cem.landing_score if a.score == "landing" else cem.hop_score,
                                    landing_gains=bool(a.gains), perturb=a.perturb, perturb_V=a.perturb_v,
                                    perturb_gain=a.perturb_gain)
    gains = x[-2:].tolist() if a.gains else None
    x = x[:-2] if a.gains else x
    np.savetxt(out / "profile.csv", x, header="V", comments="", fmt="%.2f")
    json.dump({"profile_V": x.tolist(), "landing": a.landing, "t_land": a.t_land, "gains": gains, "best_cost": hist, "metrics": {k: float(v) for k, v in m._asdict().items()},
               "overrides": over, "score": a.score, "perturb": a.perturb, "perturb_V": a.perturb_v,
               "perturb_gain": a.perturb_gain, "samples": a.samples, "iters": a.iters, "seed": a.seed, "std": a.std,
               "device": str(jax.devices()[0].device_kind), "seconds": time.time() - t0},
              open(out / "search.json", "w"), indent=1)
    print("profile", x.tolist(), "gains", gains)


if __name__ == "__main__":
    main()
