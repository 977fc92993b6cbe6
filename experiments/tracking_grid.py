"""The tracking objective's gradient optimum against a fine grid of the same objective.

    python -m skippy_jax.experiments.tracking_grid --out out/tracking_grid [--n 41] [--steps 40] [--starts 2]

(``COMMAND`` below is ``skippy_jax.optimise.tracking.DEMO_COMMAND``.)

rolling_dp (Sec. 6.1) tracks a 0.3 rad minimum-jerk step (0.8 s, ``smooth_step`` with t_step = 0.35 s,
rise = 0.2 s) in torque mode on the ideal plant under a 0.5 N m torque limit; the variables are
``control.lambda4`` in [-60, -4] 1/s and ``contact.radius`` in [0, 0.08] m (the objective's sane
bounds). The grid is one call of :func:`skippy_jax.optimise.run.grid` (an n x n vmapped rollout of
the same ``evaluate``); the gradient run is :func:`skippy_jax.optimise.run.optimise` (Adam, the
given starts as one vmapped call per step). Writes ``metrics.json`` (both optima, rollouts,
seconds, device) and ``grid.png`` (the grid's contours, its optimum, each start's path).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

MAX_TORQUE = 0.5  # N m


def main(argv=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    from skippy_jax.optimise import run as R
    from skippy_jax.optimise.tracking import DEMO_COMMAND as COMMAND

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=41)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    prep = R.prepare("rolling_dp", "tracking", options={"command": COMMAND, "max_torque": MAX_TORQUE})
    prob = prep.spec.build(prep.p, prep.variables, prep.targets, {**prep.options, "seed": a.seed})

    t0 = time.perf_counter()
    res = R.optimise(prob, optimizer="adam", steps=a.steps, n_starts=a.starts, seed=a.seed)
    t_grad = time.perf_counter() - t0
    t0 = time.perf_counter()
    axes, X, ev = R.grid(prob, a.n)
    f = np.asarray(ev.objective)
    t_grid = time.perf_counter() - t0
    i = int(np.argmin(f))
    cell = [float(ax[1] - ax[0]) for ax in axes]
    keys = [v.key for v in prob.variables]
    md = {
        "problem": prob.notes, "command": COMMAND, "max_torque": MAX_TORQUE, "device": R.device_name(),
        "grid": {"n": a.n, "rollouts": int(X.shape[0]), "seconds": t_grid, "objective": float(f[i]),
                 "values": dict(zip(keys, map(float, X[i]))), "cell": dict(zip(keys, cell)),
                 "max_abs_torque": float(np.asarray(ev.metrics["max_abs_torque"])[i])},
        "gradient": {"optimizer": "adam", "starts": a.starts, "steps": res.steps, "stopped": res.stopped,
                     "rollouts": res.evaluations, "seconds": t_grad, "objective": res.objective,
                     "objective_initial": res.objective_initial, "values": dict(zip(keys, map(float, res.x))),
                     "max_abs_torque": res.metrics.get("max_abs_torque"), "best_start": res.best_start},
        "note": "seconds include each call's XLA compilation (the gradient's forward-mode rollout, the grid's "
                "vmapped forward rollout); a gradient rollout costs about two forward ones (two tangents)",
    }
    md["gradient_minus_grid"] = res.objective - float(f[i])
    md["distance_in_cells"] = [abs(float(res.x[j] - X[i, j])) / cell[j] for j in range(len(cell))]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(md, indent=2))
    np.savez(out / "grid.npz", X=X, objective=f, max_abs_torque=np.asarray(ev.metrics["max_abs_torque"]))
    _plot(out / "grid.png", axes, f.reshape(a.n, a.n), X[i], res, prob)
    print(json.dumps({k: md[k] for k in ("grid", "gradient", "gradient_minus_grid")}, indent=1))
    return md


def _plot(path, axes, F, best, res, prob):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 5), dpi=110)
    ax = fig.add_subplot(111)
    lv = np.quantile(F, np.linspace(0.0, 0.6, 16))
    cs = ax.contour(axes[0], axes[1] * 1e3, F.T, levels=np.unique(lv), linewidths=0.7)
    fig.colorbar(cs, ax=ax, label="objective (rad)")
    ax.plot(best[0], best[1] * 1e3, "k+", ms=14, label="grid optimum")
    H = np.array([r["x"] for r in res.history])
    ax.plot(H[:, 0], H[:, 1] * 1e3, "r.-", lw=1, ms=3, label="gradient (best start per step)")
    ax.plot(res.x[0], res.x[1] * 1e3, "rx", ms=10, label="gradient optimum")
    ax.set_xlabel(f"{prob.variables[0].key} ({prob.variables[0].unit})")
    ax.set_ylabel(f"{prob.variables[1].key} (mm)")
    ax.legend(fontsize=7)
    ax.set_title("rolling_dp tracking: gradient vs grid", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    main()
