"""The landing's constants scored under all of the thesis's faults together: a robust landing search.

The rigid hop's all-faults failures (README, Robustness) are landings: the hop takes off, the toe
lands, and the balance's recovery after the landing runs the hip into a stop or the driver into
its 30 A. ``optimise.hop.search_landing`` picks the landing on the nominal plant; this scores each
candidate landing (t_land, yield_gain, yield_damping, flight_gain, flight_cx; all traced: one
compile) by its success over the same fault trials (common random numbers: every candidate meets
the same draws), exactly as ``skippy robustness`` judges a hop (landed, re-balanced, within the
limits, not diverged), so candidates are compared pairwise on the same trials.

    python -m experiments.robust_landing OUT.json [--trials 100] [--seed 1] [--main-springs]
        [--cand t_land,yield_gain,yield_damping,flight_gain,flight_cx]...   (default: a one-at-a-time set)
        [--fault NAME=VALUE]...   (default: the thesis's set, as `skippy robustness`; given: only these)

The trial keys are ``fold_in(PRNGKey(seed), 1 + i)``: with seed 0 the "all" group of
``experiments.robustness_all_only`` (element 0 is its nominal trial), so a seed other than 0
gives draws the README's 200 did not see (a training set; check the winner on seed 0 with
``robustness_all_only --set hop.flight_cx=...``).
"""

import argparse
import json
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--cand", action="append", default=[],
                    help="t_land,yield_gain,yield_damping,flight_gain,flight_cx (repeatable)")
    ap.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE",
                    help="only these faults, e.g. mass=0.01 (repeatable; default: the thesis's set)")
    a = ap.parse_args()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.app import robustness as R
    from skippy_jax.app import skippy_run as K
    from skippy_jax.signals import faults as F
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H

    p = skippy_jax.load("models/skippy2d.toml", **({"springs.main_enabled": True} if a.main_springs else {}))
    faults = R.parse_faults(a.fault or None, p.kind)
    bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
    cfg = H.HopConfig.from_params(p, balance=bc)
    ship = (cfg.t_land, cfg.yield_gain, cfg.yield_damping, cfg.flight_gain, cfg.flight_cx)
    if a.cand:
        cands = [tuple(float(x) for x in c.split(",")) for c in a.cand]
    else:
        t, g, d, fg, fc = ship
        cands = [ship, (t, g, d, fg, fc - 0.005), (t, g, d, fg, fc - 0.010), (t, g, d, fg, fc + 0.005),
                 (0.15, g, d, fg, fc), (t, 0.3, d, fg, fc), (t, 0.1, d, fg, fc), (t, g, d, 60.0, fc)]
    C, T = len(cands), a.trials
    plant, tree = K._models(p)
    prof = jnp.asarray(K.default_profile(p))
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    h = cfg.balance.control_dt
    N = int(round(cfg.t_total / h))
    batt = p.motor.battery

    def element(key, lv, values):
        fz, _ = R._element_faults(jax, jnp, F, key, values, cfg.t_total, h)
        pp = F.perturb_params(p, fz)
        tr, _ = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg,
                              faults=fz, p_ctrl=p, yield_gain=lv[1], yield_damping=lv[2],
                              flight=(lv[3], lv[4]), t_land=lv[0])
        m = H.hop_metrics(tr, pp, q_ref, cfg)
        fl = R.hop_flags(jnp, tr, m, cfg, batt)  # as skippy robustness judges a hop
        return fl["success"], fl["fell"], fl["limit_broken"], m.cx_touchdown, m.max_toe_after_landing

    base = jax.random.PRNGKey(a.seed)
    tk = jax.vmap(lambda i: jax.random.fold_in(base, i))(1 + jnp.arange(T))
    keys = jnp.tile(tk, (C, 1))
    lv = jnp.repeat(jnp.asarray(cands, float), T, axis=0)
    vals = {n: jnp.full((C * T,), faults.get(n, 0.0), float) for n in R.FAULTS}
    t0 = time.perf_counter()
    ok, fell, lim, cxtd, bounce = (np.asarray(x).reshape(C, T) for x in jax.jit(jax.vmap(element))(keys, lv, vals))
    sec = time.perf_counter() - t0
    rows = []
    for c in range(C):
        rows.append({"landing": dict(zip(("t_land", "yield_gain", "yield_damping", "flight_gain", "flight_cx"), cands[c])),
                     "successes": int(ok[c].sum()), "n": T, "fell": int(fell[c].sum()), "limit_broken": int(lim[c].sum()),
                     "failed_trials": [int(i) + 1 for i in np.nonzero(~ok[c])[0]],
                     "cx_touchdown_mm": [float(np.nanmean(cxtd[c]) * 1e3), float(np.nanstd(cxtd[c]) * 1e3)],
                     "bounce_median_mm": float(np.nanmedian(bounce[c]) * 1e3)})
        print(json.dumps({k: rows[-1][k] for k in ("landing", "successes", "fell", "limit_broken", "cx_touchdown_mm", "bounce_median_mm")}), flush=True)
    doc = {"seed": a.seed, "trials": T, "main_springs": a.main_springs, "faults": faults, "seconds": sec,
           "shipped": dict(zip(("t_land", "yield_gain", "yield_damping", "flight_gain", "flight_cx"), ship)),
           "candidates": rows}
    with open(a.out, "w") as fh:
        json.dump(doc, fh, indent=1)
    print(f"{C} x {T} hops in {sec:.0f} s -> {a.out}")


if __name__ == "__main__":
    main()
