"""What the failures of ``optimise.hop.verify_robust`` have in common: the re-balance rate by where
the CoM was at the touchdown, and by each perturbation.

``verify_robust`` (issue 14's `--robust` goal: >= 95 % of 200 perturbed hops re-balance) draws the
IMU latency, the CoM-estimate offset, N(0, 0.2 V) on every profile sample and the landing gains'
scale. This reruns the same 200 hops (the same draws, ``trials=True``) and prints:

* the rate in bins of the CoM's offset from the toe at the touchdown (``cx_touchdown``, the
  whole hop's event): the window inside which the landing re-balances;
* each perturbation's correlation with success, and each profile sample's;
* the lift-off velocity and the bounce of the successes and the failures.

    python -m experiments.robust_window OUT.json [--main-springs] [--n 200] [--set KEY=VALUE]...

2-core CPU, float64: the rigid or the main-springs design, ~5-6 min (three latencies, three compiles).
"""

import argparse
import json
import time

import numpy as np

BINS_MM = (-60.0, -30.0, -20.0, -15.0, -10.0, -5.0, 0.0, 10.0, 60.0)


def window_table(cx_td, ok, bins_mm=BINS_MM):
    """[(lo_mm, hi_mm, re-balanced, hops)] for the bins of ``cx_td`` (m); hops without a
    touchdown (nan) are a row of their own, (nan, nan, ...)."""
    cx = np.asarray(cx_td, float) * 1e3
    ok = np.asarray(ok, bool)
    rows = []
    for lo, hi in zip(bins_mm[:-1], bins_mm[1:]):
        s = (cx >= lo) & (cx < hi)
        if s.any():
            rows.append((lo, hi, int(ok[s].sum()), int(s.sum())))
    s = ~np.isfinite(cx)
    if s.any():
        rows.append((float("nan"), float("nan"), int(ok[s].sum()), int(s.sum())))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.optimise import hop as OH

    over = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    if a.main_springs:
        over["springs.main_enabled"] = True
    p = skippy_jax.load("models/skippy2d.toml", **over)
    t0 = time.time()
    r = OH.verify_robust(p, n=a.n, trials=True)
    secs = time.time() - t0
    tr = r.pop("trials")
    ok = tr["rebalanced"]
    print(f"{r['rebalanced']}/{r['n']} re-balanced ({100 * r['rebalance_rate']:.1f} %), {r['fell']} fell; {secs:.0f} s")
    table = window_table(tr["cx_touchdown"], ok)
    print("CoM offset from the toe at the touchdown (mm) | re-balanced")
    for lo, hi, k, m in table:
        print(f"  {lo:+6.1f} .. {hi:+6.1f} | {k}/{m}")
    corr = {}
    for k in ("offset", "gain", "latency"):
        corr[k] = float(np.corrcoef(tr[k], ok)[0, 1])
    dv = tr["dv"]
    corr["dv_samples"] = [float(np.corrcoef(dv[:, i], ok)[0, 1]) for i in range(dv.shape[1])]
    print("correlation with success: " + ", ".join(f"{k} {corr[k]:+.2f}" for k in ("offset", "gain", "latency"))
          + "; per profile sample " + " ".join(f"{c:+.2f}" for c in corr["dv_samples"]))
    summary = {}
    for k in ("cx_touchdown", "vx_liftoff", "vz_liftoff", "max_toe_after_landing"):
        x = tr[k]
        summary[k] = {"ok_mean": float(np.nanmean(x[ok])), "ok_std": float(np.nanstd(x[ok])),
                      "fail_mean": float(np.nanmean(x[~ok])) if (~ok).any() else None,
                      "fail_std": float(np.nanstd(x[~ok])) if (~ok).any() else None}
        print(f"  {k}: re-balanced {summary[k]['ok_mean']:.4g} +- {summary[k]['ok_std']:.3g}"
              + (f", failed {summary[k]['fail_mean']:.4g} +- {summary[k]['fail_std']:.3g}" if (~ok).any() else ""))
    with open(a.out, "w") as f:
        json.dump({"result": r, "seconds": secs, "window": table, "correlation": corr, "summary": summary,
                   "design": {"main_springs": a.main_springs, "set": over},
                   "cx_touchdown": tr["cx_touchdown"].tolist(), "rebalanced": ok.tolist()}, f, indent=1)


if __name__ == "__main__":
    main()
