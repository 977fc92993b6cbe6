"""Which faults fell the all-faults hops: the failing trials of an all-faults run
(``experiments.robustness_all_only``'s OUT/trials.csv) rerun with one fault removed at a time, the
same trial keys (so the other faults' draws are unchanged), in one vmapped call.

    python -m experiments.robustness_attribution T_TOTAL TRIALS_CSV [--imu-calibration] [KEY=VALUE]...

T_TOTAL: the hop's run (s, where "re-balanced" is judged); KEY=VALUE: model values as the run had
them (e.g. hop.t_land=0.1 hop.yield_gain=0.2); ``--imu-calibration``: HopConfig.imu_calibration on.
Prints per variant (all faults; all but one; all but the model errors; all but the IMU's three;
the IMU offset with the model errors) how many of the failures succeed.
"""
import csv
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import skippy_jax  # noqa: E402
from skippy_jax.app import robustness as R  # noqa: E402


def main():
    args = [a for a in sys.argv[1:] if a != "--imu-calibration"]
    cal = "--imu-calibration" in sys.argv[1:]
    t_total, src = float(args[0]), args[1]
    extra = {k: float(v) for k, v in (kv.split("=", 1) for kv in args[2:])}
    p = skippy_jax.load("models/skippy2d.toml", **{"hop.t_total": t_total, **extra})
    faults = R.parse_faults(None, p.kind)
    rows = list(csv.DictReader(open(src)))
    fail = np.array([int(r["element"]) for r in rows if r["group"] == "all" and r["success"] == "False"])
    print(len(fail), "failures", flush=True)
    one = ("imu_offset", "spring_f25", "mass", "com", "imu_latency", "friction", "encoder_noise")
    variants = [("all", dict(faults))] + [(f"-{n}", {k: v for k, v in faults.items() if k != n}) for n in one] + [
        ("-model", {k: v for k, v in faults.items() if k not in ("mass", "com", "spring_f25")}),
        ("-imu", {k: v for k, v in faults.items() if k not in ("imu_offset", "imu_drift", "imu_latency")}),
        ("offset+model", {k: v for k, v in faults.items() if k in ("imu_offset", "mass", "com", "spring_f25")})]
    element, _ = R._skippy_element(p, "hop", None, {"imu_calibration": cal})
    base = jax.random.PRNGKey(0)  # the seed of the run
    keys = jnp.concatenate([jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(fail))] * len(variants))
    vals = {n: jnp.asarray(np.concatenate([np.full(len(fail), g.get(n, 0.0)) for _, g in variants]), float)
            for n in R.FAULTS}
    t = time.time()
    (flags, _, _), _ = R._batched(element, keys, vals)
    print(f"{time.time() - t:.0f} s")
    for j, (name, _) in enumerate(variants):
        sl = slice(j * len(fail), (j + 1) * len(fail))
        print(f"{name:16s} success {int(flags['success'][sl].sum()):3d}/{len(fail)}  fell {int(flags['fell'][sl].sum()):3d} "
              f"limit {int(flags['limit_broken'][sl].sum()):3d} not re-balanced {int(flags['not_rebalanced'][sl].sum()):3d}")


if __name__ == "__main__":
    main()
