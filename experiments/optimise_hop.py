"""The ``hop`` objective over a range of take-off targets, and the CEM on the same target.

``python -m experiments.optimise_hop [--main-springs] [--targets 0.6,0.8,1.0,1.2,1.4] [--steps 25]
[--cem] [--cem-samples 64] [--cem-iters 4] [--landing-search] [--out DIR]``: for each target, L-BFGS (optax, forward-mode
gradients through the push: :mod:`skippy_jax.optimise.hop`) from the model's profile scaled by
target / 1 m/s, one compile for every target (the target is traced), then the whole hop at full
fidelity (:func:`skippy_jax.optimise.hop.verify_hop`; with ``--landing-search``, where it does not
re-balance, :func:`skippy_jax.optimise.hop.search_landing` and the verify again); ``--cem``: the cross-entropy search
(:func:`skippy_jax.optimise.cem.search_profile`, whole hops scored by ``hop_score``) from the same
start on each target. Prints and writes ``DIR/results.json``: per target the steps, objective
evaluations (each a push and its forward-mode Jacobian), seconds, the take-off, the verified hop,
and the CEM's hop evaluations and seconds. On a GPU: the same command (the device is recorded).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _search_landing(r: dict, pd, verify) -> None:
    """--landing-search: optimise.hop.search_landing for design ``pd``, its result into
    ``r["landing_search"]`` and, if it found one, ``verify`` of the design with that landing into
    ``r["verified_after_search"]``."""
    from skippy_jax.optimise import hop as OH

    s = OH.search_landing(pd, log=print)
    r["landing_search"] = s
    if s["found"]:
        for k, v in s["values"].items():
            pd = pd.set(k, v)
        r["verified_after_search"] = verify(pd)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="optimise_hop")
    ap.add_argument("--main-springs", action="store_true")
    ap.add_argument("--targets", default="0.6,0.8,1.0,1.2,1.4")
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--no-scale", action="store_true", help="start every target from the model's profile")
    ap.add_argument("--cem", action="store_true")
    ap.add_argument("--cem-samples", type=int, default=64)
    ap.add_argument("--cem-elite", type=int, default=8)
    ap.add_argument("--cem-iters", type=int, default=4)
    ap.add_argument("--cem-std", type=float, default=2.0)
    ap.add_argument("--cem-only", action="store_true", help="the CEM alone, no gradient (implies --cem)")
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--landing-search", action="store_true",
                    help="where the verified hop does not re-balance: optimise.hop.search_landing, then verify again")
    ap.add_argument("--weights", default="", help="the hop terms' multipliers, e.g. capture=4,L=0.5 (traced: no recompile)")
    ap.add_argument("--start", default="", help="comma-separated start profile (V), default the model's (scaled)")
    ap.add_argument("--height", action="store_true",
                    help="the hop_height objective instead (profile + springs + ankle mounts; use --main-springs)")
    ap.add_argument("--robust", type=int, default=0, help="with --height/--targets: the robust modifier's N")
    ap.add_argument("--robust-verify", type=int, default=200, help="perturbed whole hops in the robust verify")
    ap.add_argument("--pareto", type=int, default=0,
                    help="the hop_height / balance_margin front with this many weights (optimise.hop.pareto)")
    ap.add_argument("--out", default="out/optimise_hop")
    a = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import skippy_jax
    from skippy_jax.optimise import core, cem
    from skippy_jax.optimise import hop as OH
    from skippy_jax.skippy import hop as H
    from skippy_jax.app import skippy_run as K

    p = skippy_jax.load("models/skippy2d.toml", **({"springs.main_enabled": True} if a.main_springs else {}))
    if a.height:
        return height(a, p)
    if a.pareto:
        return front(a, p)
    prob = OH.build_hop(p, OH.make_variables(p, ["hop.profile"]), {"v_takeoff": 1.0}, {})
    ev = OH.hop_evaluate(p, prob.variables, {})
    wnames = ("v", "vx", "L", "cx", "capture", "pen", "smooth", "prox")
    nw = len(wnames)

    def ev_a(x, a):  # a = [target, weights..., anchor profile...]: all traced, one compile
        return ev(x, a[0], dict(zip(wnames, a[1:1 + nw])), a[1 + nw:])

    step = OH.lbfgs_step(prob, evaluate=ev_a)
    value = jax.jit(ev_a)
    wx = dict(kv.split("=") for kv in a.weights.split(",")) if a.weights else {}
    wvec = [float(wx.get(n, 0.0 if n == "prox" else 1.0)) for n in wnames]
    x_model = np.array([v.init for v in prob.variables])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    device = str(jax.devices()[0].device_kind)
    results = []
    for vt in (float(v) for v in a.targets.split(",")):
        xs = np.array([float(v) for v in a.start.split(",")]) if a.start else x_model
        x0 = xs if a.no_scale else np.clip(xs * vt, -23.5, 23.5)
        t0 = time.time()

        def log(k, val, x):
            print(f"  v={vt} step {k}: objective {val:.4g} ({time.time() - t0:.0f} s)", flush=True)

        if a.cem_only:  # the CEM alone (its GPU timing without the gradient's in the same call)
            r = {"target": vt, "main_springs": a.main_springs, "device": device}
        else:
            arg = jnp.asarray([vt] + wvec + list(x0))  # the proximity term's anchor: the start
            x, hist = OH.minimise(prob, x0, steps=a.steps, step=step, log=log, arg=arg)
            t_opt = time.time() - t0
            x = np.round(x, 3)
            e = value(jnp.asarray(x), arg)
            r = {"target": vt, "weights": dict(zip(wnames, wvec)), "main_springs": a.main_springs, "steps": len(hist), "seconds": t_opt,
                 "objective": [hist[0], hist[-1]], "x": x.tolist(),
                 "metrics": {k: float(v) for k, v in e.metrics.items()},
                 "constraints": {k: float(v) for k, v in e.constraints.items()}, "device": device}
            if not a.no_verify:
                t1 = time.time()
                pd = core.with_values(p, prob.variables, x)
                r["verified"] = OH.verify_hop(pd, vt)
                r["verify_seconds"] = time.time() - t1
                if a.landing_search and not r["verified"]["ok"]:
                    _search_landing(r, pd, lambda q: OH.verify_hop(q, vt))
        if a.cem or a.cem_only:
            bc = H.HopConfig.from_params(p).balance
            cfg = H.HopConfig.from_params(p, balance=bc)
            plant, tree = K._models(p)
            t2 = time.time()
            best, m, chist = cem.search_profile(plant, tree.obj, p, x0, np.full(x0.size, a.cem_std),
                                                n_samples=a.cem_samples, n_elite=a.cem_elite,
                                                iters=a.cem_iters, seed=0, config=cfg, v_target=vt)
            r["cem"] = {"hops": a.cem_samples * a.cem_iters, "seconds": time.time() - t2, "best_cost": chist,
                        "v_takeoff": float(m.v_takeoff), "vz_liftoff": float(m.vz_liftoff),
                        "rebalanced": bool(m.rebalanced), "x": np.asarray(best).tolist()}
        print(json.dumps({k: v for k, v in r.items() if k != "x"}), flush=True)
        results.append(r)
        (out / "results.json").write_text(json.dumps(results, indent=1))


def height(a, p):
    """The hop_height objective from the model's design; the whole hop verified (and, with
    --robust, the re-balance rate of --robust-verify perturbed hops)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.optimise import core
    from skippy_jax.optimise import hop as OH

    keys = [OH.profile_key(p)] + list(OH.HEIGHT_KEYS)
    opts = {"robust": a.robust, "robust_verify": a.robust_verify}
    prob = OH.build_hop_height(p, OH.make_variables(p, keys, OH.height_bounds(p)), {}, opts)
    t0 = time.time()
    x, hist = OH.minimise(prob, steps=a.steps, log=lambda k, v, x: print(
        f"  step {k}: objective {v:.4g} ({time.time() - t0:.0f} s)", flush=True))
    t_opt = time.time() - t0
    e = jax.jit(prob.evaluate)(jnp.asarray(x))
    r = {"objective": "hop_height", "steps": len(hist), "seconds": t_opt, "history": hist,
         "values": core.values_dict(prob.variables, x), "metrics": {k: float(v) for k, v in e.metrics.items()},
         "constraints": {k: float(v) for k, v in e.constraints.items()}, "device": str(jax.devices()[0].device_kind)}
    if not a.no_verify:
        pd = core.with_values(p, prob.variables, x)
        r["verified"] = prob.verify(pd)
        if a.landing_search and not r["verified"]["ok"]:
            _search_landing(r, pd, prob.verify)
    print(json.dumps(r, indent=1), flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "height.json").write_text(json.dumps(r, indent=1))


def front(a, p):
    """optimise.hop.pareto with --pareto weights from (1, 0) to (0, 1); writes DIR/front.csv and
    DIR/front.png (one design.toml per point is the runner's --pareto: core.with_values on x)."""
    import jax

    from skippy_jax.optimise import hop as OH

    W = [(1 - t, t) for t in np.linspace(0.0, 1.0, a.pareto)]
    t0 = time.time()
    pts = OH.pareto(p, weights=W, steps=a.steps)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = sorted(pts[0][2])
    rows = ["w_hop_height,w_balance_margin," + ",".join(keys)]
    for w, x, m in pts:
        rows.append(",".join(f"{v:.6g}" for v in list(w) + [m[k] for k in keys]))
    (out / "front.csv").write_text("\n".join(rows) + "\n")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.5), dpi=110)
    ax = fig.subplots()
    ax.plot([m["hop_height"] * 100 for _, _, m in pts], [m["balance_margin"] * 1e3 for _, _, m in pts], "o-")
    for w, _, m in pts:
        ax.annotate(f"w={w[0]:.2f}", (m["hop_height"] * 100, m["balance_margin"] * 1e3), fontsize=7)
    ax.set_xlabel("predicted CoM apex above standing [cm]")
    ax.set_ylabel("balance margin |Gv| [mm/m]")
    ax.set_title(f"hop_height vs balance_margin ({time.time() - t0:.0f} s, {jax.devices()[0].device_kind})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "front.png")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
