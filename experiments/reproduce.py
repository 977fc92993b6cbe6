"""``skippy reproduce ch4|ch5|ch6|ch7|tables``: the thesis's tables and simulation figures, side by side.

Each part writes PNG figures, ``metrics.json`` and appends rows to ``summary.md``: the thesis's
number, ours, and the command that made it. Sweeps (radius, slope) are one vmapped call each.
Rollouts run on the ideal plant (the thesis's own setting: exact rolling; Simulink ode45 there,
RK4 at 0.2 ms here) in torque mode unless a row says otherwise.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import skippy_jax as sj
from skippy_jax.signals import commands as cmds
from skippy_jax.dp import dynamics as dy
from skippy_jax.dp import model as mjcf
from skippy_jax.app import dp_run as S
from skippy_jax.app import plots

CMD = "skippy reproduce"


class Summary:
    def __init__(self, out: Path):
        self.out = out
        self.rows: list[tuple[str, str, str, str]] = []
        self.metrics: dict = {}

    def row(self, what, thesis, ours, how):
        self.rows.append((what, thesis, ours, how))

    def write(self, parts):
        lines = [f"# skippy-jax reproduction of the thesis ({', '.join(parts)})", "",
                 "Each row: the thesis's value, ours, and the command that produced ours. "
                 "Rollouts: ideal plant, torque mode, controller at 1 kHz, physics at 5 kHz, unless stated.", "",
                 "| quantity | thesis | skippy-jax | command |", "| --- | --- | --- | --- |"]
        esc = lambda x: str(x).replace("|", "\\|")  # noqa: E731  (|q1| inside a table cell)
        lines += [f"| {esc(a)} | {esc(b)} | {esc(c)} | `{d}` |" for a, b, c, d in self.rows]
        (self.out / "summary.md").write_text("\n".join(lines) + "\n")
        (self.out / "metrics.json").write_text(json.dumps(self.metrics, indent=2, default=float))


def _f(x, n=4):
    return f"{float(np.asarray(x)):.{n}f}"


# --------------------------------------------------------------------------------------------


def tables(out: Path, s: Summary):
    p = sj.load("models/rolling_dp.toml")
    tree = mjcf.build_tree(p)
    radii = jnp.array([0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.20, 0.225, 0.25])
    gv_t = [0.0218, 0.0177, 0.0135, 0.0094, 0.0053, 0.0011, -0.0196, -0.0247, -0.0299]
    tc_t = [0.1899, 0.1965, 0.2040, 0.2123, 0.2216, 0.2324, 0.3277, 0.3777, 0.4609]
    info = jax.jit(jax.vmap(lambda r: dy.dp_info(tree, p.set("contact.radius", r), contact="rolling")))(radii)
    for i, r in enumerate(np.asarray(radii)):
        s.row(f"Table 6.2 Gv, r = {r:g} m", f"{gv_t[i]:.4f}", _f(info.Gv_upright[i]), f"{CMD} tables")
        s.row(f"Table 6.2 Tc, r = {r:g} m", f"{tc_t[i]:.4f}", _f(info.Tc_upright[i]), f"{CMD} tables")
    gv = np.asarray(info.Gv_upright)[:6]
    slope, icpt = np.polyfit(np.asarray(radii)[:6], gv, 1)
    s.row("Gv linear fit (6.29)", "-0.207 r + 0.0218", f"{slope:.4f} r + {icpt:.5f}", f"{CMD} tables")
    s.row("Gv = 0 at (Sec. 6.1.5)", "0.1055 m", f"{-icpt / slope:.4f} m", f"{CMD} tables")
    for name, thesis, key in [("idp", "0.182 s", "Tc* Ch.5 (Sec. 5.3)"), ("rolling_dp_hw", "0.192 s", "Tc* Table 6.3 (Sec. 6.1.6)")]:
        q = sj.load(f"models/{name}.toml")
        s.row(key, thesis, _f(dy.dp_info(mjcf.build_tree(q), q).Tc_upright, 4) + " s", f"skippy info {name}")
    q = sj.load("models/rolling_dp_hw.toml")
    tq = mjcf.build_tree(q)
    alphas = jnp.array([-np.pi / 4, -np.pi / 8, 0.0, np.pi / 8, np.pi / 4])
    i64 = jax.jit(jax.vmap(lambda a: dy.dp_info(tq, q.set("contact.slope", a), contact="slope")))(alphas)
    lean_t = {"-pi/4": "0.0842", "-pi/8": "0.0456", "0": "0.000", "pi/8": "-0.0456 (table: header pi/4)",
              "pi/4": "-0.0842 (table: header pi/8)"}
    tc_t4 = {"-pi/4": "0.187", "-pi/8": "0.191", "0": "0.192", "pi/8": "0.191 (header pi/4)",
             "pi/4": "0.197 (header pi/8)"}
    for i, k in enumerate(lean_t):
        s.row(f"Table 6.4 q1, alpha = {k}", lean_t[k], _f(i64.lean_q1[i]), f"skippy info rolling_dp_hw --set contact.slope={k}")
        s.row(f"Table 6.4 Tc, alpha = {k}", tc_t4[k], _f(i64.Tc[i], 3), f"skippy info rolling_dp_hw --set contact.slope={k}")
    w = sj.load("models/rwp.toml")
    c = dy.rwp_constants(mjcf.build_tree(w), w)
    s.row("Table 4.1 Tc (tuned)", "0.182 s", _f(c.Tc, 4) + " s", "skippy info rwp")
    s.row("Table 4.1 G_omega (tuned)", "-0.071", _f(c.G_omega, 4), "skippy info rwp")
    s.row("Table 4.1 mc (tuned)", "0.55 kg m", _f(c.mcg / w.sim.gravity, 4) + " kg m", "skippy info rwp")
    wh = sj.load("models/wheel.toml")
    s.row("Sec. 6.1.7 wheel Gv", "-0.031 m", _f(dy.dp_info(mjcf.build_tree(wh), wh).Gv) + " m", "skippy info wheel")


# --------------------------------------------------------------------------------------------


def _run(p, cmd, **kw):
    tr, m, info = S.run(p, cmd, **kw)
    return tr, m, info


def _select(tr, m, info, idx):
    """Batch elements ``idx`` (an int: one unbatched run; a list: a smaller batch) of a swept run."""
    sel = (lambda a: a[idx]) if isinstance(idx, int) else (lambda a: a[np.asarray(idx)])
    tr = jax.tree_util.tree_map(sel, tr)
    m = jax.tree_util.tree_map(sel, m)
    sweep = info.get("sweep") or {}
    info = dict(info)
    if isinstance(idx, int):
        info["sweep"] = None
        info["set"] = {k: v[idx] for k, v in sweep.items()}
    else:
        info["sweep"] = {k: [v[i] for i in idx] for k, v in sweep.items()}
    return tr, m, info


def _save(out, name, p, tr, m, info, title):
    return S.write_outputs(out / name, p, tr, m, info, title=title)


def ch4(out: Path, s: Summary):
    p = sj.load("models/rwp.toml")
    cmd = cmds.get_command("ch4", float(p.sim.control_dt))
    tr, m, info = _run(p, cmd, plant="ideal", controller="point")
    md = _save(out, "fig4_6", p, tr, m, info, "Fig. 4.6: RWP tracking (general controller, lambda4 = -20)")
    s.metrics["fig4_6"] = md
    s.row("Fig. 4.6 RWP tracks the Ch.4 sequence (approximate command)", "tracks, small overshoot",
          f"RMS(q2 - q_t) = {md['rms_error']:.4f} rad, max |q1| = {md['max_abs_q1']:.3f} rad, balanced = {md['balanced']}",
          f"{CMD} ch4")


def ch5(out: Path, s: Summary):
    p = sj.load("models/idp.toml")
    cmd = cmds.get_command("ch5", float(p.sim.control_dt))
    tr, m, info = _run(p, cmd, plant="ideal", controller="point")
    md = _save(out, "fig5_2", p, tr, m, info, "Fig. 5.2: IDP tracking the Ch.5 trajectory (torque mode)")
    s.metrics["fig5_2"] = md
    s.row("Fig. 5.2 IDP tracks the whole Ch.5 trajectory (torque mode)", "tracks; delay 0.077 Tc",
          f"RMS = {md['rms_error']:.4f} rad, max error {md['max_error']:.3f} rad, max |tau| = {md['max_abs_torque']:.2f} N m, "
          f"balanced = {md['balanced']}", f"{CMD} ch5")
    # motor mode (Sec. 4.4.4 chain) with 5 ms IMU latency, the thesis's Kp = 0.008 read as PWM duty
    # per rad/s (actuator.Kp_units = "duty": 0.192 V/(rad/s) on 24 V; motor.servo_gain says why)
    tr, m, info = _run(p, cmd, plant="ideal", controller="point", actuation="motor", imu_latency_ms=5.0)
    mdm = _save(out, "fig5_2_motor", p, tr, m, info, "Ch.5 trajectory, motor mode, 5 ms IMU latency, Kp = 0.008 duty/(rad/s)")
    s.metrics["fig5_2_motor"] = mdm
    s.row("Ch.5 in motor mode, 5 ms IMU latency, Kp = 0.008 read as PWM duty/(rad/s) (= 0.192 V/(rad/s) at 24 V; "
          "the literal 0.008 V/(rad/s) falls with the estimated DCX22L: README)",
          "tracked, voltage within the battery", f"RMS = {mdm['rms_error']:.4f} rad, max |V| = "
          f"{mdm['max_abs_voltage']:.1f} V (battery {float(p.actuator.battery):g} V), balanced = {mdm['balanced']}",
          f"skippy simulate idp --command ch5 --actuation motor --imu-latency 5 --out DIR")
    a = np.load(out / "fig5_2" / "trajectory.npz")
    q2, qt, t = a["y"][:, 1], a["qt"], a["t"]
    lags = np.arange(0, 200)
    err = [np.mean((q2[k:] - qt[: len(qt) - k]) ** 2) for k in lags]
    lag = lags[int(np.argmin(err))] * float(p.sim.control_dt)
    Tc = md["Tc_star"][0]
    s.row("Sec. 5.3 tracking delay q_t -> q2 (thesis: hardware, with IMU latency)", "0.077 Tc", f"{lag / Tc:.3f} Tc ({lag * 1e3:.0f} ms)", f"{CMD} ch5")


def ch6(out: Path, s: Summary):
    dt = 1e-3
    cmd = cmds.get_command("ch6", dt)
    p = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.02})
    steps = tqdm(total=9, desc="ch6", unit="exp")
    # Figs. 6.4 and 6.7: one vmapped call over all nine radii (6.4: 0-0.10 m, 6.7: 0.20-0.25 m); its
    # r = 0.02 element is also Fig. 6.3's rolling run (one compile and one batched run instead of three)
    radii = [0.0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.20, 0.225, 0.25]
    tr_all, m_all, info_all = _run(p, cmd, plant="ideal", controller="rolling", sweep={"contact.radius": radii})
    res = {}
    tr, m, info = _select(tr_all, m_all, info_all, 1)
    res["rolling"] = _save(out, "fig6_3_rolling", p, tr, m, info, "Fig. 6.3: r = 0.02 m, rolling controller")
    tr, m, info = _run(p, cmd, plant="ideal", controller="point")
    res["point"] = _save(out, "fig6_3_point", p, tr, m, info, "Fig. 6.3: r = 0.02 m, point controller")
    ratio = res["point"]["rms_error"] / res["rolling"]["rms_error"]
    s.metrics["fig6_3"] = res
    s.row("Fig. 6.3 point-foot vs rolling controller, r = 0.02 m", "point much worse; both balance",
          f"RMS {res['point']['rms_error']:.4f} vs {res['rolling']['rms_error']:.4f} rad (x{ratio:.1f}); balanced "
          f"{res['point']['balanced']}/{res['rolling']['balanced']}", f"{CMD} ch6")
    steps.update()
    for fig, idx in (("fig6_4", list(range(6))), ("fig6_7", [6, 7, 8])):
        tr, m, info = _select(tr_all, m_all, info_all, idx)
        md = _save(out, fig, p, tr, m, info, f"Fig. {fig[3]}.{fig[5]}: tracking with varying radius [m]")
        s.metrics[fig] = md
        errs = ", ".join(f"{radii[i]:g}: {e:.4f}" for i, e in zip(idx, md["rms_error"]))
        s.row(f"Fig. {fig[3]}.{fig[5]} RMS error by radius (one vmapped call over all nine radii)",
              "grows with r to 0.08, much larger at 0.10" if fig == "fig6_4" else "tracks, better as r grows",
              errs + f"; balanced {md['balanced']}", f"{CMD} ch6")
        steps.update()
        if fig == "fig6_4":
            a04 = np.load(out / fig / "trajectory.npz")
        else:
            a07 = np.load(out / fig / "trajectory.npz")
    # Fig. 6.6: lean in anticipation changes sign with Gv (r = 0.02: Gv > 0; r = 0.2: Gv < 0)
    k = int(np.argmax(np.abs(np.diff(cmd.q)) > 1e-6))  # first motion of the command
    pre = max(k - 50, 0)
    lean_002 = float(a04["y"][1, pre, 0])
    lean_020 = float(a07["y"][0, pre, 0])
    s.row("Fig. 6.6 lean before the first ramp (leaning in anticipation)", "opposite signs for Gv > 0 / Gv < 0",
          f"q1 = {lean_002:+.4f} rad (r = 0.02) vs {lean_020:+.4f} rad (r = 0.2)", f"{CMD} ch6")
    s.metrics["fig6_6"] = {"q1_r002": lean_002, "q1_r020": lean_020, "t": float(cmd.t[pre])}
    # ideal vs mjx plant on the Ch.6 trajectory
    tr_m, m_m, info_m = _run(p, cmd, plant="mjx", controller="rolling")
    md_m = _save(out, "ch6_mjx", p, tr_m, m_m, info_m, "Ch.6 trajectory on the mjx plant (r = 0.02, rolling)")
    tr_i = np.load(out / "fig6_3_rolling" / "trajectory.npz")
    diff = float(np.sqrt(np.mean((np.asarray(tr_m.y)[:, 1] - tr_i["y"][:, 1]) ** 2)))
    s.metrics["ideal_vs_mjx"] = {"rms_q2_diff": diff, "rms_error_ideal": res["rolling"]["rms_error"],
                                 "rms_error_mjx": md_m["rms_error"]}
    s.row("ideal vs mjx plant, Ch.6 trajectory, r = 0.02", "(not in the thesis)",
          f"RMS(q2_mjx - q2_ideal) = {diff:.2e} rad vs tracking error {res['rolling']['rms_error']:.4f} rad", f"{CMD} ch6")
    steps.update()
    # Fig. 6.12 / 6.13: stick on a wheel
    w = sj.load("models/wheel.toml")
    tr, m, info = _run(w, cmd, plant="ideal", controller="rolling")
    md = _save(out, "fig6_12", w, tr, m, info, "Fig. 6.12: stick on a wheel (r = 0.2 m)")
    s.metrics["fig6_12"] = md
    s.row("Fig. 6.12 wheel tracks the Ch.6 trajectory", "tracks very efficiently",
          f"RMS = {md['rms_error']:.4f} rad, balanced = {md['balanced']}", f"{CMD} ch6")
    steps.update()
    v = 0.5
    vc = cmds.constant_velocity(dt, v=v, r=float(w.contact.radius), t_ramp=1.0, t_start=1.0, duration=8.0)
    tr, m, info = _run(w, vc, plant="ideal", controller="rolling")
    md = _save(out, "fig6_13", w, tr, m, info, "Fig. 6.13: wheel at a commanded velocity")
    y = np.asarray(tr.yd)
    speed = -float(w.contact.radius) * y[:, 0]  # q_r dot = -r q1 dot
    tail = speed[int(6.0 / dt):]
    rel = abs(np.mean(tail) - v) / v
    _plot_speed(out / "fig6_13" / "speed.png", np.asarray(tr.t), speed, v, np.asarray(tr.y))
    s.metrics["fig6_13"] = {**md, "steady_speed": float(np.mean(tail)), "command": v, "rel_error": rel}
    s.row("Fig. 6.13 wheel travel speed in steady state", f"follows {v} m/s",
          f"{np.mean(tail):.4f} m/s ({100 * rel:.2f} % off)", f"{CMD} ch6")
    steps.update()
    # Fig. 6.15: slope -22.5 deg, flat rolling (RC) vs slope (RS) controller; Sec. 6.2 robot = Table 6.3.
    # Figs. 6.16-6.18: slope sweep -pi/4..pi/4 with the slope controller, one vmapped call; its
    # -pi/8 element is Fig. 6.15's RS run
    h = sj.load("models/rolling_dp_hw.toml", **{"contact.slope": -np.pi / 8, "control.lambda4": -20.0})
    slopes = [-np.pi / 4, -np.pi / 8, 0.0, np.pi / 8, np.pi / 4]
    tr_s, m_s, info_s = _run(h, cmd, plant="ideal", controller="slope", sweep={"contact.slope": slopes})
    res = {}
    tr, m, info = _run(h, cmd, plant="ideal", controller="rolling")
    res["rolling"] = _save(out, "fig6_15_rolling", h, tr, m, info, "Fig. 6.15: slope -22.5 deg, rolling controller")
    tr, m, info = _select(tr_s, m_s, info_s, 1)
    res["slope"] = _save(out, "fig6_15_slope", h, tr, m, info, "Fig. 6.15: slope -22.5 deg, slope controller")
    s.metrics["fig6_15"] = res
    s.row("Fig. 6.15 slope -22.5 deg: RC vs RS controller", "RS tracks better",
          f"RMS RC {res['rolling']['rms_error']:.4f} vs RS {res['slope']['rms_error']:.4f} rad", f"{CMD} ch6")
    steps.update()
    tr, m, info = tr_s, m_s, info_s
    md = _save(out, "fig6_16", h, tr, m, info, "Fig. 6.16: tracking with varying slope [rad]")
    s.metrics["fig6_16"] = md
    s.row("Figs. 6.16-6.18 slope sweep (one vmapped call)", "slightly affected by the slope",
          ", ".join(f"{a:+.3f}: {e:.4f}" for a, e in zip(slopes, md["rms_error"])) + f"; balanced {md['balanced']}",
          f"{CMD} ch6")
    _plot_qr(out / "fig6_16" / "fig6_18_qr.png", np.asarray(tr.t[0]), np.asarray(tr.y), h, slopes)
    steps.update()
    steps.close()


def _plot_speed(path, t, speed, v, y):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4), dpi=110)
    ax = fig.add_subplot(111)
    ax.plot(t, speed, label=r"$\dot q_r$ [m/s]")
    ax.axhline(v, color="k", ls="--", lw=1, label="cmd [m/s]")
    ax.plot(t, y[:, 0] + y[:, 1], label=r"$q_1 + q_2$ (lean) [rad]")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s] / angle [rad]")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)


def _plot_qr(path, t, y, p, slopes):
    from matplotlib.figure import Figure

    r = float(p.contact.radius)
    fig = Figure(figsize=(9, 4), dpi=110)
    ax = fig.add_subplot(111)
    for i, a in enumerate(slopes):
        ax.plot(t, -r * y[i, :, 0], label=f"alpha = {a:+.3f} rad")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("$q_r$ [m]")
    ax.set_title("Fig. 6.18: motion of the rolling contact")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


# --------------------------------------------------------------------------------------------
# Ch.7: Skippy 2D (springs, balance on the springy leg, the hop) on the MJX plant
# --------------------------------------------------------------------------------------------

def _ch7_balance(out: Path, s: Summary, key: str, p, title: str, **kw) -> tuple[dict, np.ndarray]:
    """10 s of balance at q10 = 0.048 m, 5 ms IMU latency, 5 mm CoM-estimate offset (observer on):
    run, write ``out/key``, keep the metrics; returns them (and the trajectory's q4). ``kw`` go
    to :func:`app.skippy_run.run_balance` (``ankle_rate``)."""
    from skippy_jax.app import skippy_run as K

    tr, m, info = K.run_balance(p, duration=10.0, imu_latency_ms=5.0, cx_offset=0.005, **kw)
    md = K.write_outputs(out / key, p, tr, m, info, title=title)
    s.metrics[key.replace("fig7_", "ch7_")] = md
    return md, np.asarray(tr.q4)


def ch7(out: Path, s: Summary):
    """Springs (Fig. 7.9), the 10 s motor-mode balance with latency and CoM offset, and the hop of
    Sec. 7.4 (Figs. 7.16-7.19) with both re-engagement rules and with the main springs."""
    from skippy_jax.app import skippy_run as K
    from skippy_jax.physics import springs as sp

    jax.config.update("jax_enable_x64", True)  # the Skippy plant's numbers (tests and tuning: float64)
    steps = tqdm(total=8, desc="ch7", unit="run")
    # Fig. 7.9: force vs compression with the hysteresis loop
    (out / "fig7_9").mkdir(parents=True, exist_ok=True)
    plots.plot_force_compression(out / "fig7_9" / "springs.png")
    rows = []
    for name, spring in (("Ankle", sp.ankle_spring()), ("Main", sp.main_spring())):
        F = float(sp.elastic_force(spring, 0.75 * spring.L_R))
        rows.append(f"{name} F(0.75 L_R) = {F:.1f} N (x{spring.n_parallel})")
    s.row("Fig. 7.9 springs: F(0.75 L_R) = F25 (Table 7.2: 955 N ankle, 4 x 550 N main)", "955 / 2200 N",
          "; ".join(rows), f"{CMD} ch7")
    steps.update()

    nominal = sj.load("models/skippy2d.toml")  # Table 7.2's ankle spring (F25 = 955 N)
    # balance: 10 s at q10 = 0.048 m, 5 ms IMU latency, 5 mm CoM-estimate offset, observer on
    bal_cmd = "skippy simulate models/skippy2d.toml --command balance --cx-offset 0.005 --out DIR"
    md, _ = _ch7_balance(out, s, "fig7_balance", nominal,
                         "Skippy balances 10 s at q10 = 48 mm (5 ms IMU latency, 5 mm CoM offset)")
    s.row("Sec. 7.4 balance 10 s at q10 = 0.048 m, motor mode, MJX plant, 5 ms latency, 5 mm CoM offset, "
          "Table 7.2's ankle spring (q5 = 0.19 rad under load); the law's momenta with the measured ankle rate",
          "balances; observer removes the offset",
          f"balanced = {md['balanced']}; law c_x - true c_x after 10 s = {md['final_cx_error'] * 1e3:.3f} mm; "
          f"observer {md['final_cxo'] * 1e3:.2f} mm; max loop residual {md['max_residual']:.1e} m; "
          f"max |V| commanded {md['max_abs_voltage_cmd']:.1f} V (battery 24 V)", bal_cmd)
    steps.update()
    md, q4 = _ch7_balance(out, s, "fig7_balance_literal_ankle", nominal,
                          "Eq. 7.1's literal q5' = 0 in the law's momenta: it does not hold the ankle spring",
                          ankle_rate=False)
    bad = np.flatnonzero(~np.isfinite(q4) | (np.abs(q4 - q4[0]) > 0.5))
    t_fall = f"{bad[0] * 1e-3:.2f} s" if bad.size else "never"
    s.row("Same balance with eq. 7.1's q5' = 0 in the law's momenta (the ankle treated as rigid in L too)",
          "balances (the thesis's ankle 'almost doesn't compress')",
          f"balanced = {md['balanced']} (|q4 - q4_ref| > 0.5 rad at {t_fall}): a growing 0.8 Hz ankle "
          f"oscillation, linearised pair 1.6 +- 4.9j 1/s (tests/test_skippy_control.py)",
          bal_cmd.replace("--out DIR", "--ankle-rate zero --out DIR"))
    steps.update()

    # the same balance with the main springs in series (the series-elastic feed-forward on)
    ms = nominal.set("springs.main_enabled", True)
    md, _ = _ch7_balance(out, s, "fig7_balance_main_springs", ms,
                         "Balance with the main springs (series-elastic feed-forward), 5 mm CoM offset")
    s.row("Balance 10 s with the main springs enabled (not in the thesis: its Ch.7 used rigid links); "
          "controller + series-elastic feed-forward (BalanceConfig.spring_feedforward)", "(future work in the thesis)",
          f"balanced = {md['balanced']}; law c_x - true c_x after 10 s = {md['final_cx_error'] * 1e3:.3f} mm; "
          f"max loop residual {md['max_residual']:.1e} m; max |V| commanded {md['max_abs_voltage_cmd']:.1f} V",
          bal_cmd.replace("--out DIR", "--set springs.main_enabled=true --out DIR"))
    steps.update()

    # the hop: touchdown re-engagement, timed re-engagement, main springs
    hop_cmd = "skippy simulate models/skippy2d.toml --command hop"
    for key, p, kw, what, cmd in (
        ("fig7_18_hop", nominal, {"reengage": "touchdown"},
         "rigid links, 0.2 s landing phase (the servo yields the hip by the ankle's deflection) from the "
         "detected touchdown, then the controller", f"{hop_cmd} --out DIR"),
        ("fig7_18_hop_no_landing", nominal, {"reengage": "touchdown", "landing": "none"},
         "rigid links, controller straight back on at the detected touchdown (no landing phase)",
         f"{hop_cmd} --landing none --out DIR"),
        ("fig7_18_hop_timed", nominal, {"reengage": "time", "t_off": 0.20},
         "rigid links, controller on 0.20 s after the push (a set time, as in the thesis, no landing phase; in 4 s runs 0.19 s fell, 0.20-0.26 s re-balanced)",
         f"{hop_cmd} --reengage time --out DIR"),
        ("fig7_19_hop_main_springs", ms, {"reengage": "touchdown"},
         "main springs in series with the push rods, 0.25 s landing phase",
         f"{hop_cmd} --set springs.main_enabled=true --out DIR"),
    ):
        tr, m, info = K.run_hop(p, t_total=6.0, imu_latency_ms=5.0, **kw)
        md = K.write_outputs(out / key, p, tr, m, info, title=f"Skippy's hop (Sec. 7.4): {what}")
        s.metrics[key] = md
        s.row(f"Sec. 7.4 hop, {what}: take-off CoM vz (smooth, at the push's end) / at lift-off",
              "1 m/s", f"{md['v_takeoff']:.3f} / {md['vz_liftoff']:.3f} m/s", cmd)
        s.row(f"Sec. 7.4 hop, {what}: apex rise, flight, landing", "about 5 cm; lands and balances",
              f"rise {md['apex_measured'] * 100:.2f} cm (v^2/2g {md['apex_ballistic'] * 100:.2f} cm), flight "
              f"{md['flight_time']:.3f} s, touchdown {md['t_touchdown']:.3f} s, rebalanced = {md['rebalanced']}, "
              f"fell = {md['fell']}, bounce after landing {md['max_toe_after_landing'] * 100:.1f} cm (toe's highest "
              f"point), max loop residual {md['max_residual']:.1e} m", cmd)
        steps.update()
    steps.close()


PARTS = {"tables": tables, "ch4": ch4, "ch5": ch5, "ch6": ch6, "ch7": ch7}


def reproduce(parts, out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = Summary(out)
    for part in parts:
        if part not in PARTS:
            raise sj.ParamError(f"reproduce part {part!r} is unknown: must be one of {', '.join(PARTS)}")
    for part in parts:
        t0 = time.time()
        PARTS[part](out, s)
        s.metrics.setdefault("seconds", {})[part] = time.time() - t0
        s.write(parts)
    return s
