"""Re-optimise a hop profile with its predicted touchdown moved inside the landing's window, then
check it as a whole hop and on ``verify_robust``'s 200 perturbed hops.

The main-springs hop has no foot placement, so where the CoM lands relative to the toe is the
push's alone; ``experiments.robust_window`` measures the window of touchdown offsets inside which
the landing re-balances. This runs ``skippy optimise``'s ``hop`` objective (L-BFGS, optax,
forward-mode gradients through the push) with the landing's-start terms held at the model's own
hop (``build_hop``'s default with the main springs) except the predicted touchdown offset, aimed
``--dcx`` metres further forward (``options["aims"]``); then ``verify_hop`` and ``verify_robust``
(with ``trials``: the window table) of the design with the landing phase ``--t-land``.

    python -m experiments.aim_touchdown OUT.json --dcx 0.005 [--steps 15] [--t-land 0.1] [--target 1.0]
        [--rigid]

2-core CPU, float64, main springs: ~12 min of L-BFGS (its compile included), ~2 min for the
verify, ~6 min for the 200 perturbed hops.
"""

import argparse
import json
import sys
import time

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--dcx", type=float, required=True, help="m, added to the model's predicted touchdown offset")
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--t-land", type=float, default=0.1, help="s, the landing phase of the checked design")
    ap.add_argument("--target", type=float, default=1.0, help="m/s, the lift-off (main springs) or take-off target")
    ap.add_argument("--rigid", action="store_true", help="rigid links (default: the main springs)")
    a = ap.parse_args()
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.optimise import core
    from skippy_jax.optimise import hop as OH
    from skippy_jax.optimise import run as R

    from experiments.robust_window import window_table

    ms = not a.rigid
    base = {"springs.main_enabled": ms}
    p = skippy_jax.load("models/skippy2d.toml", **base)
    aims = OH.landing_aims(p, {})
    metric = "v_liftoff" if ms else "v_takeoff"
    prob = OH.build_hop(p, OH.make_variables(p, ["hop.profile"]), {metric: a.target},
                        {"hold_landing": True, "aims": {"cx": aims["cx"] + a.dcx}, "landing_search": False})
    print(f"the model's push: {aims}; the touchdown aimed at {aims['cx'] + a.dcx:.4f} m (predicted)", flush=True)
    t0 = time.time()
    res = R.optimise(prob, optimizer="lbfgs", steps=a.steps, progress="log")
    t_opt = time.time() - t0
    pd = core.with_values(p, prob.variables, jnp.asarray(res.x))
    key = "hop.profile_main_springs" if ms else "hop.profile"
    prof = np.round(np.asarray(getattr(pd.hop, key.split(".")[1])), 3).tolist()
    land = "hop.t_land_main_springs" if ms else "hop.t_land"
    pd = skippy_jax.load("models/skippy2d.toml", **{**base, key: prof, land: a.t_land})
    print(f"L-BFGS {res.steps} steps, {t_opt:.0f} s: objective {res.objective_initial:.4g} -> {res.objective:.4g}; "
          f"predicted touchdown {float(res.metrics['cx_touchdown_pred']):.4f} m; profile {prof}", flush=True)
    t1 = time.time()
    v = OH.verify_hop(pd, a.target, target=metric)
    print(f"whole hop ({time.time() - t1:.0f} s): lift-off vz {v['vz_liftoff']:.4f} m/s, vz at the push's end "
          f"{v['v_takeoff']:.4f} m/s, re-balanced {v['rebalanced']}, touchdown "
          f"{v['cx_touchdown'] * 1e3:.2f} mm, bounce {v['max_toe_after_landing'] * 1e3:.2f} mm, "
          f"{v['max_abs_current']:.1f} A, ok {v['ok']} {v.get('failed', [])}", flush=True)
    t2 = time.time()
    r = OH.verify_robust(pd, n=200, trials=True)
    tr = r.pop("trials")
    table = window_table(tr["cx_touchdown"], tr["rebalanced"])
    print(f"verify_robust ({time.time() - t2:.0f} s): {r['rebalanced']}/{r['n']} re-balanced, {r['fell']} fell; "
          f"by the touchdown's offset (mm): {table}", flush=True)
    json.dump({"dcx": a.dcx, "t_land": a.t_land, "main_springs": ms, "target": {metric: a.target},
               "aims": aims, "steps": res.steps, "seconds": t_opt, "objective": [res.objective_initial, res.objective],
               "metrics": {k: float(x) for k, x in res.metrics.items()}, "profile": prof,
               "verified": {k: (x if isinstance(x, (bool, str, list)) else float(x)) for k, x in v.items()},
               "robust": r, "window": table}, open(a.out, "w"), indent=1)
    return 0 if v["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
