"""Skippy's hop under all of the thesis's faults together, 200 trials, without the each-alone
groups (``skippy robustness`` runs those too: 10x the rollouts, a GPU job). The same
``app.robustness.run_robustness`` (one vmapped call, the same draws per trial for the faults
present), with ``each=False``: the nominal trial and "all" only. Writes OUT/{metrics.json,trials.csv,
outcomes.png}.

    python -m experiments.robustness_all_only OUT [--main-springs] [--trials 200] [--seed 0] [--t-total S] [--set KEY=VALUE]... [--hop FIELD=VALUE]... [--fault NAME=VALUE]...

``--fault``: one fault's bound instead of the thesis's (e.g. ``com=0.004``; the other faults keep
theirs; the same keys, so the same trials' draws scaled).
``--t-total``: the hop's run (hop.t_total, default the model's 6 s), where "re-balanced" is judged.
``--hop``: a :class:`skippy_jax.skippy.hop.HopConfig` field (e.g. ``imu_calibration=true``).
"""

import argparse
import json

import skippy_jax
from skippy_jax.app import robustness as R
from skippy_jax.params import parse_value


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-total", type=float, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a model value, e.g. hop.t_land=0.1 (repeatable)")
    ap.add_argument("--hop", action="append", default=[], metavar="FIELD=VALUE",
                    help="a HopConfig field, e.g. imu_calibration=true (repeatable)")
    ap.add_argument("--fault", action="append", default=[], metavar="NAME=VALUE",
                    help="one fault's bound instead of the thesis's, e.g. com=0.004 (repeatable)")
    a = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)  # as skippy robustness does for skippy2d
    kw = {"springs.main_enabled": True} if a.main_springs else {}
    if a.t_total is not None:
        kw["hop.t_total"] = a.t_total
    for kv in a.set:
        k, v = kv.split("=", 1)
        kw[k] = parse_value(v)  # the CLI's --set parser (bools, numbers, lists)
    p = skippy_jax.load("models/skippy2d.toml", **kw)
    faults = R.parse_faults(None, p.kind)  # the thesis's set for skippy2d (the CLI's default)
    if a.fault:
        faults = {**faults, **R.parse_faults(a.fault, p.kind)}
    hop = {}
    for kv in a.hop:
        k, v = kv.split("=", 1)
        hop[k] = {"true": True, "false": False}.get(v.lower(), None)
        if hop[k] is None:
            hop[k] = float(v)
    doc = R.run_robustness(p, "hop", a.trials, faults, a.out, seed=a.seed, plant="mjx", each=False, hop=hop or None)
    print(json.dumps({k: doc[k] for k in ("success_rate", "ci95")}), json.dumps(doc["groups"]["all"]))


if __name__ == "__main__":
    main()
