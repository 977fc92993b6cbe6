"""The all-faults hops of ``experiments.robustness_all_only`` rerun with other balance-loop
constants: the poles (traced: one vmapped call for every pair) or a BalanceConfig field (one
compile per value). The same trial keys as the run (seed 0), so the faults' draws are unchanged.

    python -m experiments.robustness_constants T_TOTAL TRIALS_CSV [--failures] [--poles=L23,L4]...
        [--balance FIELD=VALUE]...

TRIALS_CSV: the run's ``OUT/trials.csv``; ``--failures``: only its failing "all" trials (else all
of them). ``--poles=L23,L4`` (the ``=`` form: the values are negative; repeatable):
(control.lambda23, control.lambda4) pairs (1/s), the controller's and the
firmware's model both (the plant is the perturbed one). ``--balance``: e.g. ``observer_T=0.5``.
Prints per variant the successes (the hop's success of ``skippy robustness``: re-balanced, within
the battery, the driver's current and the hip stops) and the falls.
"""
import argparse
import csv
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import skippy_jax  # noqa: E402
from skippy_jax.app import robustness as R  # noqa: E402
from skippy_jax.app import skippy_run as K  # noqa: E402
from skippy_jax.signals import faults as F  # noqa: E402
from skippy_jax.skippy import control as SC  # noqa: E402
from skippy_jax.skippy import hop as H  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("t_total", type=float)
    ap.add_argument("trials_csv")
    ap.add_argument("--failures", action="store_true")
    ap.add_argument("--poles", action="append", default=[], metavar="L23,L4")
    ap.add_argument("--balance", action="append", default=[], metavar="FIELD=VALUE")
    a = ap.parse_args()
    p = skippy_jax.load("models/skippy2d.toml", **{"hop.t_total": a.t_total})
    faults = R.parse_faults(None, p.kind)
    rows = [r for r in csv.DictReader(open(a.trials_csv)) if r["group"] == "all"]
    sel = np.array([int(r["element"]) for r in rows if not a.failures or r["success"] == "False"])
    plant, tree = K._models(p)
    prof = jnp.asarray(K.default_profile(p))
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    base = jax.random.PRNGKey(0)  # the run's seed
    k1 = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(sel))
    vals = {n: jnp.asarray(faults.get(n, 0.0), float) for n in R.FAULTS}

    def run(cfg, keys, l23, l4):
        h = cfg.balance.control_dt
        N = int(round(cfg.t_total / h))

        def element(key, l23, l4):
            pc = p.set("control.lambda23", l23).set("control.lambda4", l4)
            fz, _ = R._element_faults(jax, jnp, F, key, vals, cfg.t_total, h)
            pp = F.perturb_params(pc, fz)
            tr, _ = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg,
                                  faults=fz, p_ctrl=pc)
            m = H.hop_metrics(tr, pp, q_ref, cfg)
            return m.rebalanced & m.within_limits & m.current_within_limit & m.q10_within_stops, m.fell

        t = time.time()
        ok, fell = (np.asarray(x) for x in jax.jit(jax.vmap(element))(keys, l23, l4))
        return ok, fell, time.time() - t

    bc0 = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
    l23_0, l4_0 = float(np.asarray(p.control.lambda23)), float(np.asarray(p.control.lambda4))
    print(f"{len(sel)} trials ({'failures' if a.failures else 'all'}), judged at {a.t_total} s", flush=True)
    if a.poles:
        pairs = [tuple(float(x) for x in s.split(",")) for s in a.poles]
        n = len(sel)
        ok, fell, sec = run(H.HopConfig.from_params(p, balance=bc0), jnp.concatenate([k1] * len(pairs)),
                            jnp.asarray(np.repeat([q[0] for q in pairs], n), float),
                            jnp.asarray(np.repeat([q[1] for q in pairs], n), float))
        print(f"poles: one call, {sec:.0f} s", flush=True)
        for j, q in enumerate(pairs):
            sl = slice(j * n, (j + 1) * n)
            print(f"  lambda23, lambda4 = {q}: success {int(ok[sl].sum())}/{n}, fell {int(fell[sl].sum())}", flush=True)
    for spec in a.balance:
        k, v = spec.split("=", 1)
        bc = dataclasses.replace(bc0, **{k: float(v)})
        ok, fell, sec = run(H.HopConfig.from_params(p, balance=bc), k1, jnp.full(len(sel), l23_0),
                            jnp.full(len(sel), l4_0))
        print(f"  {spec}: success {int(ok.sum())}/{len(sel)}, fell {int(fell.sum())} ({sec:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
