"""Rigid Pareto front hop_height / balance_margin with the landing's-start terms off; each point
verified as a whole hop and, where it fails, the landing search."""
import json, sys, time, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.optimise import hop as OH, core
steps = int(sys.argv[1]) if len(sys.argv) > 1 else 8
p = skippy_jax.load("models/skippy2d.toml")
t0 = time.time()
pts = OH.pareto(p, options={"weights": {"vx": 0, "L": 0, "cx": 0, "capture": 0}}, steps=steps)
print("pareto s", time.time() - t0, flush=True)
variables = OH.make_variables(p, [OH.profile_key(p)] + list(OH.HEIGHT_KEYS), OH.height_bounds(p))
out = []
for k, (w, x, m) in enumerate(pts):
    print(k, w, {q: round(m[q], 5) for q in ("hop_height", "balance_margin", "v_takeoff", "landing_and_limits")},
          np.round(x, 4).tolist(), flush=True)
    pd = core.with_values(p, variables, jnp.asarray(x))
    t = time.time()
    v = OH.verify_hop(pd, None)
    rec = {"w": w, "x": np.asarray(x).tolist(), "m": m, "verified": {q: (float(v[q]) if isinstance(v[q], (float, int, np.floating, np.ndarray)) else v[q]) for q in v if not isinstance(v[q], dict)}}
    print("  verify", round(time.time() - t), "s ok", v.get("ok"), "v", v.get("v_takeoff"), flush=True)
    if not v.get("ok"):
        t = time.time()
        r = OH.search_landing(pd)
        print("  search", round(time.time() - t), "s", {q: r[q] for q in ("found", "succeeded", "candidates", "values") if q in r}, flush=True)
        rec["search"] = {q: r[q] for q in ("found", "succeeded", "candidates", "values") if q in r}
    out.append(rec)
json.dump(out, open(sys.argv[2] if len(sys.argv) > 2 else "pareto_landing_search.json", "w"), default=float, indent=1)
print("total s", time.time() - t0)
