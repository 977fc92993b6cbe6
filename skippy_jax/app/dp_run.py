"""``skippy simulate``: closed-loop runs of the double-pendulum machines, single or batched.

A run = machine parameters + command + plant + controller kind + actuation. Batches: any numeric
dotted key can be swept (``sweep={"contact.radius": [0, 0.02, ...]}``); the whole batch is one
``jax.vmap``-ed, jit-compiled call and every metric is a list, one entry per batch element.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.app.sharding import shard_batch, unpad
from skippy_jax.signals import commands as cmds
from skippy_jax.signals import filters
from skippy_jax.dp.control import check_can_balance, controller_params
from skippy_jax.dp.model import build_tree
from skippy_jax.params import ParamError, Params, check_option
from skippy_jax.dp.plants import make_plant
from skippy_jax.dp import loop
from skippy_jax.dp.control import tc_star
from skippy_jax.dp.loop import Metrics, Trajectory

DEFAULT_CONTROLLER = {"rwp": "point", "idp": "point", "rolling_dp": "rolling", "rolling_dp_hw": "rolling",
                      "wheel": "rolling"}


def default_controller(p: Params) -> str:
    if abs(float(np.asarray(p.contact.slope))) > 0:
        return "slope"
    return DEFAULT_CONTROLLER.get(p.machine, "rolling")


def load_command(name: str, dt: float, **kw) -> cmds.Command:
    """A named thesis command (``ch4``, ``ch5``, ``ch6``, ``smooth_step``, ...) or a CSV file."""
    if name.endswith(".csv") or Path(name).exists():
        return cmds.load_csv(name, dt)
    if name not in cmds.COMMANDS:
        raise ParamError(f"--command {name!r} is unknown: must be one of {', '.join(cmds.COMMANDS)} "
                         f"or a CSV file with a header line 't,q'")
    return cmds.get_command(name, dt, **kw)


def run(p: Params, command: cmds.Command, *, plant: str = "ideal", controller: str | None = None,
        actuation: str = "torque", sweep: Mapping[str, Sequence[float]] | None = None,
        imu_latency_ms: float = 0.0, imu_offset: float = 0.0):
    """Simulate; returns (trajectory, metrics, info dict). Batched over ``sweep`` when given.

    ``actuation="motor"`` runs the Sec. 4.4.4 chain (:mod:`skippy_jax.dp.loop`: 1 kHz controller
    acceleration -> velocity command x gear -> 5 kHz servo -> DC motor with battery saturation,
    capstan slip limit, reflected rotor inertia; encoder quantisation, motor-velocity estimate),
    with an optional IMU latency (ms) and constant IMU offset (rad; the balance-offset observer is
    then switched on). ``controller="rwp"`` uses the RWP special case (4.23-4.31). Torque mode is
    the same loop with ideal sensors (:data:`skippy_jax.dp.loop.TORQUE`). The rollout is jitted
    once per :class:`~skippy_jax.dp.loop.LoopSpec`: a second run of the same structure and
    duration compiles nothing.
    """
    if actuation not in ("torque", "motor"):
        raise ParamError(f"--actuation {actuation!r} is unknown: must be 'torque' or 'motor'")
    check_option("--imu-latency", "imu_latency", imu_latency_ms, p.kind)  # params.IMU_LATENCY_MS
    controller = controller or default_controller(p)
    ctrl_dt = float(np.asarray(p.sim.control_dt))
    dt = float(np.asarray(p.sim.dt))
    n_sub = int(round(ctrl_dt / dt))
    if n_sub < 1 or abs(n_sub * dt - ctrl_dt) > 1e-9:
        raise ParamError(f"sim.control_dt = {ctrl_dt} s must be a whole multiple of sim.dt = {dt} s")
    pl = make_plant(p, plant)
    tree = build_tree(p)
    qc, dqc, ddqc = (jnp.asarray(x) for x in (command.q, command.dq, command.ddq))

    lat = int(round(imu_latency_ms * 1e-3 / ctrl_dt))
    if actuation == "torque" and lat == 0 and imu_offset == 0:
        opts = loop.TORQUE
    else:
        observer = ("rwp" if controller == "rwp" else "general") if imu_offset else "none"
        opts = loop.LoopOptions(actuation=actuation, imu_latency=lat, offset_observer=observer)

    # refuse designs that cannot balance (Gv = 0, Sec. 6.1.5) before compiling the rollout
    for pp in _designs(p, sweep):
        pc, contact = controller_params(pp, controller)
        check_can_balance(tree, pc, contact)
    keys = tuple(sweep or ())
    spec = loop.LoopSpec(plant=pl.model, tree=tree, plant_kind=plant, controller=controller, options=opts,
                         substeps=n_sub, control_dt=ctrl_dt, sweep=keys)
    sensors = loop.SensorParams(imu_offset=jnp.asarray(imu_offset, qc.dtype))
    vals = jnp.asarray(np.array([sweep[k] for k in keys], dtype=float).T) if keys else None  # (B, K)
    if keys:  # the batch over the local devices (app.sharding; one device: unchanged)
        vals, B = shard_batch(vals)
        tr, m, Ts = unpad(loop.run(spec, p, qc, dqc, ddqc, sensors, vals), B)
    else:
        tr, m, Ts = loop.run(spec, p, qc, dqc, ddqc, sensors, vals)
    info = {"plant": plant, "controller": controller, "actuation": actuation, "substeps": n_sub,
            "imu_latency_ms": imu_latency_ms, "imu_offset": imu_offset,
            "control_dt": ctrl_dt, "dt": ctrl_dt / n_sub, "Tc_star": np.ravel(np.asarray(Ts)).tolist(),
            "sweep": {k: list(map(float, v)) for k, v in (sweep or {}).items()}}
    return tr, m, info


def _designs(p, sweep):
    if not sweep:
        return [p]
    keys = list(sweep)
    n = len(sweep[keys[0]])
    out = []
    for i in range(n):
        pp = p
        for k in keys:
            pp = pp.set(k, float(sweep[k][i]))
        out.append(pp)
    return out


def filtered_command(tr: Trajectory, Tf, dt):
    """q_f = AF(q_c) (4.19), for plots."""
    return filters.acausal_filter(tr.qc, dt, Tf)


_acausal = jax.jit(filters.acausal_filter, static_argnames=("hold",))  # one compile per length


def write_outputs(out: str | Path, p: Params, tr: Trajectory, m: Metrics, info: dict, *, title: str = ""):
    """trajectory.npz, metrics.json and a PNG in the thesis's style (cmd, q_f, q_t, q2, scaled q1).

    Batched (``info["sweep"]``): ``Tc_star`` (s) and ``qf`` are per batch element, each from its own
    design (the swept values set on ``p``), as the rollout used them.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in tr._asdict().items()}
    tree = build_tree(p)
    Ts = info.get("Tc_star")  # per batch element, from the jitted run (dp.loop.run)
    if Ts is None:
        Ts = []
        for pp in _designs(p, info.get("sweep") or None):  # one evaluation per design
            pc, contact = controller_params(pp, info["controller"])
            Ts.append(float(np.asarray(tc_star(tree, pc, contact))))
    qc = arrays["qc"]
    if qc.ndim > 1:
        arrays["qf"] = np.stack([np.asarray(_acausal(jnp.asarray(qc[b]), info["control_dt"], Ts[b]))
                                 for b in range(qc.shape[0])])
    else:
        arrays["qf"] = np.asarray(_acausal(jnp.asarray(qc), info["control_dt"], Ts[0]))
    np.savez(out / "trajectory.npz", **arrays)
    md = loop.metrics_dict(m)  # NaN/inf -> null (never a number in metrics.json)
    md.update({"machine": p.machine, **info, "Tc_star": loop.json_value(np.asarray(Ts, float))})
    md.update(limits_report(m))
    md["diverged_elements"] = loop.diverged_elements(m)  # batch indices (one run: [0] or [])
    if info["actuation"] == "torque":  # motor-mode keys (DESIGN.md); torque mode runs no servo
        for k in ("max_abs_voltage", "max_abs_current"):
            md.pop(k, None)
    sw = info.get("sweep") or {}
    md["units"] = {k: u for k, u in {**_METRIC_UNITS, **{k: _unit(p, k) for k in sw}}.items() if k in md or k in sw}
    md["doc"] = {k: d for k, (_, d) in _METRIC_DOC.items() if k in md}
    md = loop.json_clean(md)  # settings too (a swept value): strict JSON, no NaN/Infinity tokens
    (out / "metrics.json").write_text(json.dumps(md, indent=2, allow_nan=False))
    plot_tracking(out / "tracking.png", arrays, title or f"{p.machine}: {info['controller']} controller, "
                  f"{info['plant']} plant", labels=_labels(info, p), diverged=md["diverged_elements"])
    return md


def limits_report(m: Metrics) -> dict:
    """``within_limits`` and ``limits_broken`` (per batch element: the model keys whose limit the
    run reached, :data:`skippy_jax.dp.loop.LIMITS`)."""
    flags = {k: np.atleast_1d(np.asarray(getattr(m, k))) for k in loop.LIMITS}
    n = len(next(iter(flags.values())))
    broken = [[f"{loop.LIMITS[k][0]} ({loop.LIMITS[k][1]})" for k in loop.LIMITS if not flags[k][i]] for i in range(n)]
    within = np.atleast_1d(np.asarray(m.within_limits)).tolist()
    out = {"within_limits": within if np.ndim(m.within_limits) else within[0],
           "limits_broken": broken if np.ndim(m.within_limits) else broken[0]}
    return out


# metrics.json's documented keys (dp/loop.py::Metrics); a swept
# key's unit comes from params.py's schema
_METRIC_DOC = {
    "rms_error": ("rad", "RMS of the actuated joint q2 minus the theoretical response q_t (4.21) over the run"),
    "max_error": ("rad", "max |q2 - q_t| over the run"),
    "max_abs_torque": ("N m", "max |joint torque| of the actuated joint (motor mode: after the capstan slip clip)"),
    "max_abs_voltage": ("V", "motor mode: max |servo voltage command| before the battery saturation"),
    "max_abs_current": ("A", "motor mode: max |motor current|"),
    "max_abs_q1": ("rad", "max |q1| (the lean of the lower link) over the run"),
    "balanced": ("bool", "never fell (CoM within the fall angle of upright about the contact) and finite"),
    "within_limits": ("bool", "every actuator limit of the model file held (actuator.slip_torque, .battery, "
                              ".current_limit; torque mode: the current and voltage the motor would need)"),
    "limits_broken": ("", "the model keys whose limit the run reached (empty: none)"),
    "torque_within_slip": ("bool", "max |joint torque| stayed below actuator.slip_torque (capstan slip)"),
    "voltage_within_battery": ("bool", "the voltage asked never reached actuator.battery"),
    "current_within_limit": ("bool", "the current asked never reached actuator.current_limit"),
    "diverged": ("bool", "the state went non-finite, a joint rate passed dp.loop.DIVERGED_RATE (1e3 rad/s) or the "
                         "MJX plant's foot left or sank into the plane by dp.loop.CONTACT_GAP_TOL (1 mm); "
                         "the run's non-finite metrics are null"),
    "diverged_elements": ("", "the batch elements (0-based indices) whose run diverged (one run: [0] or [])"),
    "Tc_star": ("s", "Tc* of the leaning filters (control.Tc_star, or Tc at the balanced reference), "
                     "one per batch element"),
    "control_dt": ("s", "controller period"), "dt": ("s", "plant step"),
    "substeps": ("1", "plant steps per control period"),
    "imu_latency_ms": ("ms", "IMU latency"), "imu_offset": ("rad", "constant IMU offset on q1"),
    "sweep": ("", "the swept dotted keys and their values (batch element i has value i of each)"),
}
_METRIC_UNITS = {k: u for k, (u, _) in _METRIC_DOC.items()}


def _unit(p: Params, key: str) -> str:
    """The unit of a dotted parameter key (params.py's schema ``Spec.unit``), '' if unknown."""
    from skippy_jax.params import SCHEMAS

    spec = SCHEMAS.get(p.kind, {}).get(key)
    return spec.unit if spec is not None else ""


def _labels(info, p: Params | None = None):
    """Legend entries of a sweep's curves: ``q2, radius = 0.02 m`` (the swept keys with units)."""
    sw = info.get("sweep") or {}
    if not sw:
        return None
    keys = list(sw)
    out = []
    for i in range(len(sw[keys[0]])):
        parts = []
        for k in keys:
            u = _unit(p, k) if p is not None else ""
            parts.append(f"{k.split('.')[-1]} = {sw[k][i]:g}" + (f" {u}" if u and u != "1" else ""))
        out.append("$q_2$, " + ", ".join(parts))
    return out


def plot_tracking(path, a: dict, title: str, labels=None, q1_scale: float = 2.0, diverged=()):
    """Thesis-style tracking plot: cmd, q_f, q_t, q2 and q1 scaled (Figs. 5.2, 6.3, 6.4).

    ``diverged``: the batch elements (or ``[0]`` for one run) whose run diverged: their curves are
    not drawn (a legend entry says so), and non-finite samples are masked, so neither a NaN nor a
    run that blew up sets the axes."""
    from matplotlib.figure import Figure

    a = {k: (np.where(np.isfinite(v), v, np.nan) if np.issubdtype(np.asarray(v).dtype, np.floating) else v)
         for k, v in a.items()}
    diverged = set(diverged)

    fig = Figure(figsize=(10, 4.5), dpi=110)
    ax = fig.add_subplot(111)
    t = a["t"] if a["t"].ndim == 1 else a["t"][0]
    batched = a["y"].ndim == 3
    qc = a["qc"] if not batched else a["qc"][0]
    ax.plot(t, qc, "k--", lw=1, label="cmd")
    if not batched:
        ax.plot(t, a["qf"], color="0.6", lw=1, label="$q_f$")
        ax.plot(t, a["qt"], "g", lw=1.2, label="$q_t$")
        if diverged:
            ax.plot([], [], " ", label="diverged: $q_1$, $q_2$ not drawn")
        else:
            ax.plot(t, a["y"][:, 1], "b", lw=1, label="$q_2$")
            ax.plot(t, q1_scale * a["y"][:, 0], "r", lw=0.8, label=f"{q1_scale:g} $q_1$")
    else:
        ax.plot(t, a["qt"][0], "g", lw=1.2, label="$q_t$")
        for i in range(a["y"].shape[0]):
            name = labels[i] if labels else f"$q_2$, #{i}"
            if i in diverged:
                ax.plot([], [], " ", label=f"{name}: diverged, not drawn")
            else:
                ax.plot(t, a["y"][i, :, 1], lw=1, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [rad]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
