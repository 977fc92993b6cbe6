"""``skippy simulate models/skippy2d.toml``: Skippy's balance and hop (Sec. 7.4) on the MJX plant.

Commands (``--command``):

* ``hop``: balance at q10 = ``hop.q10_ref`` (0.048 m), the feed-forward voltage profile (controller
  off), 0 V in flight, the controller back on at the detected touchdown (``reengage="touchdown"``)
  or after a set time (``"time"``), balanced again (:func:`skippy_jax.skippy.hop.hop_rollout`). The
  profile is the model's ``hop.profile`` (rigid links) or ``hop.profile_main_springs``
  (``springs.main_enabled = true``), or a CSV file of samples (``--profile``, header ``V``); every
  option left None takes the model file's ``[hop]`` value.
* ``balance``: ``duration`` s of balance at a constant q10 (default ``hop.q10_ref``;
  :func:`skippy.control.balance_rollout`).

Both run in motor mode (1 kHz controller -> integrated q10 acceleration -> 5 kHz velocity servo ->
the DC motor in the plant), with the IMU latency and CoM-estimate offset given, the CoM observer
on. Numbers are float64 (the application enables it, as ``skippy info`` does): the hop's contact
and stiff loops were tuned and tested in float64.

Outputs: ``trajectory.npz`` (one row per 1 kHz control period), ``metrics.json`` (the hop's
take-off CoM velocity, apex rise, touchdown time, re-balanced or fell, ...) and a PNG in the style
of Figs. 7.16-7.19: q10 with the phases shaded, the voltage, the CoM height.
"""

from __future__ import annotations

import json
import dataclasses
import functools
from pathlib import Path

import numpy as np

from skippy_jax.physics.motor import servo_gain
from skippy_jax.params import ParamError, Params, check_option

COMMANDS = ("hop", "balance")
PHASES = ("balance", "push", "flight (0 V)", "rebalance", "landing (yield)")
PHASE_COLORS = ("0.92", "#f6c9a6", "#bcd7f0", "#cfe8c4", "#f3e3a0")


def _check_common(imu_latency_ms: float, cx_offset: float):
    check_option("--imu-latency", "imu_latency", imu_latency_ms)  # params.IMU_LATENCY_MS
    if not (-0.02 <= cx_offset <= 0.02):
        raise ParamError(f"--cx-offset {cx_offset!r} m is out of range: must be within +-0.02 m "
                         f"(a CoM-estimate offset the observer of Sec. 7.3 removes)")


def load_profile(path: str) -> np.ndarray:
    """Voltage samples (V) from a CSV file with a header line ``V`` (one sample per line)."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy warns (and returns nothing) on an empty file: refuse it
            a = np.genfromtxt(path, delimiter=",", names=True)
    except UserWarning as e:
        raise ParamError(f"--profile {path!r}: expected a header line 'V' and one voltage per line ({e})") from None
    except OSError as e:
        raise ParamError(f"--profile {path!r}: {e}") from None
    except (ValueError, IndexError, UnicodeDecodeError) as e:  # an empty or unreadable file
        raise ParamError(f"--profile {path!r}: expected a header line 'V' and one voltage per line ({e})") from None
    if a.dtype.names is None or a.dtype.names[0] != "V":
        raise ParamError(f"--profile {path!r}: expected a header line 'V' and one voltage per line")
    v = np.atleast_1d(np.asarray(a["V"], float))
    if v.size < 2 or not np.all(np.isfinite(v)):
        raise ParamError(f"--profile {path!r}: needs >= 2 finite samples (V), got {v.size}")
    return v


def default_profile(p: Params) -> np.ndarray:
    """The model's push profile (V): ``hop.profile_main_springs`` with ``springs.main_enabled``,
    else ``hop.profile``."""
    return np.asarray(p.hop.profile_main_springs if bool(p.springs.main_enabled) else p.hop.profile, float)


def default_landing(p: Params) -> tuple[float, float, float]:
    """(yield_gain (m/s)/rad, yield_damping (m/s)/(rad/s), t_land s) of the model's default hop
    (``hop.*_main_springs`` with ``springs.main_enabled``; :meth:`HopConfig.from_params`)."""
    from skippy_jax.skippy import hop as H

    c = H.HopConfig.from_params(p)
    return c.yield_gain, c.yield_damping, c.t_land


@dataclasses.dataclass(frozen=True, eq=False)
class _ByText:
    """A static ``jax.jit`` argument compared and hashed by the MJCF text it was built from."""

    text: str
    obj: object

    def __hash__(self):
        return hash(self.text)

    def __eq__(self, other):
        return isinstance(other, _ByText) and other.text == self.text


def _models(p: Params):
    """(plant, controller tree) of ``p``'s structure, built once per MJCF text and reused, so
    that the jitted rollouts of :func:`_jitted` compile once per structure, not once per call."""
    import jax

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import model as SM
    from skippy_jax.skippy import plant as SP

    text = SM.skippy_tree_xml(SC.controller_params(p))
    return SP.build_skippy_plant(p), _tree_cached(text, bool(jax.config.jax_enable_x64), p)


_TREES: dict = {}


def _tree_cached(text: str, x64: bool, p: Params) -> _ByText:
    from skippy_jax.skippy import control as SC

    if (text, x64) not in _TREES:
        _TREES[(text, x64)] = _ByText(text, SC.build_controller_tree(p))
    return _TREES[(text, x64)]


@functools.cache
def _jitted() -> dict:
    """The hop and balance rollouts, each one ``jax.jit`` with (plant, tree, config) static. The
    reference state (the static equilibrium the run starts from) is an argument, computed by
    :func:`skippy_jax.skippy.control.reference_state`'s own compiled function: nothing here
    differentiates, and the Newton solve stays out of the rollouts' programs."""
    import jax

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H

    def hop(plant, tree, config, p, prof, off, q_ref, ref):
        return H.hop_rollout(plant, tree.obj, p, prof, q_ref=q_ref, cx_offset=off, config=config, ref=ref)

    def balance(plant, tree, config, p, u, off, ref):
        return SC.balance_rollout(plant, tree.obj, p, u, cx_offset=off, config=config, ref=ref)

    static = ("plant", "tree", "config")
    return {"hop": jax.jit(hop, static_argnames=static), "balance": jax.jit(balance, static_argnames=static)}


def run_hop(p: Params, *, profile=None, t_push: float | None = None, reengage: str = "touchdown",
            t_off: float | None = None, t_total: float | None = None, imu_latency_ms: float = 5.0,
            cx_offset: float = 0.0, ankle_rate: bool = True, landing: str | None = None,
            t_land: float | None = None, yield_gain: float | None = None, yield_damping: float | None = None):
    """The hop on the MJX plant; returns (HopTrajectory, HopMetrics, info). Options left None take
    the model's ``[hop]`` values (:meth:`HopConfig.from_params`); each given one is checked against
    its model key's range, the landing/re-engagement rules by :class:`HopConfig` (ParamError, naming
    the option) before compiling."""
    import jax.numpy as jnp

    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import control as SC

    _check_common(imu_latency_ms, cx_offset)
    prof = default_profile(p) if profile is None else np.asarray(profile, float)
    batt = float(np.asarray(p.motor.battery))
    if np.any(np.abs(prof) > batt):
        raise ParamError(f"--profile: samples up to {np.max(np.abs(prof)):.3g} V exceed motor.battery = "
                         f"{batt:g} V (valid: within +-battery)")
    given = {}  # the options given, each checked against its model key (unit, range: the schema)
    for flag, key, name, v, nd in (("--t-push", "hop.t_push", "t_push", t_push, 3),
                                   ("--duration", "hop.t_total", "t_total", t_total, 3),
                                   ("--t-off", "hop.t_off", "t_off", t_off, None),
                                   ("--t-land", "hop.t_land", "t_land", t_land, 3),
                                   ("--yield-gain", "hop.yield_gain", "yield_gain", yield_gain, None),
                                   ("--yield-damping", "hop.yield_damping", "yield_damping", yield_damping, None)):
        if v is not None:
            v = float(check_option(flag, key, v))
            given[name] = v if nd is None else round(v, nd)
    try:
        bc = SC.BalanceConfig.from_params(p, imu_latency=imu_latency_ms * 1e-3,
                                          observer_delay=float(np.asarray(p.hop.observer_delay)),
                                          ankle_rate=bool(ankle_rate))
        cfg = H.HopConfig.from_params(p, balance=bc, reengage=reengage, landing=landing, **given)
    except ValueError as e:
        raise ParamError(str(e)) from None
    landing = cfg.landing
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    plant, tree = _models(p)
    ref = SC.reference_state(plant, p, q_ref)
    tr, m = _jitted()["hop"](plant, tree, cfg, p, jnp.asarray(prof), jnp.asarray(cx_offset), q_ref, ref)
    info = {"command": "hop", "plant": "mjx", "actuation": "motor", "reengage": reengage,
            "t_balance": cfg.t_balance, "t_push": cfg.t_push, "t_off": cfg.t_off, "t_total": cfg.t_total,
            "profile_V": prof.tolist(), "imu_latency_ms": imu_latency_ms, "cx_offset": cx_offset,
            "landing": landing, "t_land": cfg.t_land, "yield_gain": cfg.yield_gain, "yield_damping": cfg.yield_damping,
            "main_springs": bool(p.springs.main_enabled),
            "ankle_F25": float(np.asarray(p.springs.ankle_F25)), "ankle_rate": "measured" if ankle_rate else "zero",
            "servo_gain_V_per_rad_s": float(np.asarray(servo_gain(p.actuator)))}
    return tr, m, info


def run_balance(p: Params, *, q10: float | None = None, duration: float = 10.0, imu_latency_ms: float = 5.0,
                cx_offset: float = 0.0, ankle_rate: bool = True):
    """Balance at a constant q10 (m; None: the model's ``hop.q10_ref``) for ``duration`` s; returns
    (BalanceTrajectory, BalanceMetrics, info)."""
    import jax.numpy as jnp

    from skippy_jax.skippy import kinematics as K
    from skippy_jax.skippy import control as SC

    _check_common(imu_latency_ms, cx_offset)
    if not (0.1 <= duration <= 60.0):  # before q10_valid_range, which evaluates (compiles) the kinematics
        raise ParamError(f"--duration {duration!r} s is out of range: must be >= 0.1 and <= 60")
    q10 = float(np.asarray(p.hop.q10_ref)) if q10 is None else q10
    lo, hi = (float(x) for x in K.q10_valid_range(p.kine))
    if not (lo < q10 < hi):
        raise ParamError(f"--q10 {q10!r} m is out of range: must be > {lo:.4f} and < {hi:.4f} m")
    try:
        cfg = SC.BalanceConfig.from_params(p, imu_latency=imu_latency_ms * 1e-3, ankle_rate=bool(ankle_rate))
    except ValueError as e:
        raise ParamError(str(e)) from None
    plant, tree = _models(p)
    n = int(round(duration / cfg.control_dt))
    ref = SC.reference_state(plant, p, jnp.asarray(q10))
    tr, m = _jitted()["balance"](plant, tree, cfg, p, jnp.full(n, q10), jnp.asarray(cx_offset), ref)
    info = {"command": "balance", "plant": "mjx", "actuation": "motor", "q10": q10, "duration": duration,
            "imu_latency_ms": imu_latency_ms, "cx_offset": cx_offset,
            "main_springs": bool(p.springs.main_enabled),
            "ankle_F25": float(np.asarray(p.springs.ankle_F25)), "ankle_rate": "measured" if ankle_rate else "zero"}
    return tr, m, info


def _py(x):
    a = np.asarray(x)
    if a.dtype == bool:
        return a.tolist()
    a = a.astype(float)
    if a.ndim == 0:
        v = a.item()
        return v if np.isfinite(v) else None
    return [v if np.isfinite(v) else None for v in a.tolist()]


# metrics.json's keys, (unit, what): the metrics of skippy/hop.py::hop_metrics and
# skippy/control.py::balance_metrics (see their module docs) and the run's settings (run_hop,
# run_balance). t_m = t_balance + t_push + t_measure (t_measure = 0: the end of the push).
_COMMON_DOC = {
    "machine": ("", "the model's machine name"),
    "command": ("", "hop or balance"), "plant": ("", "the MJX plant (Sec. 7.2's closed loops as equality constraints)"),
    "actuation": ("", "motor: the main motor's voltage through the velocity servo"),
    "imu_latency_ms": ("ms", "IMU latency of the foot angle q4"),
    "cx_offset": ("m", "offset added to the controller's CoM estimate (removed by the CoM observer, Sec. 7.3)"),
    "main_springs": ("bool", "the main (gravity-compensating) springs fitted"),
    "ankle_F25": ("N", "the ankle leaf spring's force parameter F25 (springs.ankle_F25)"),
    "ankle_rate": ("", "the balance law's ankle rate q5': the encoder's (measured) or 0 (zero, eq. 7.1)"),
    "max_residual": ("m", "max loop-closure residual of the two closed loops over the run"),
    "max_abs_voltage": ("V", "max |applied voltage| (after the clip at motor.battery)"),
    "max_abs_voltage_cmd": ("V", "max |commanded voltage| (above motor.battery: the servo saturated)"),
    "diverged": ("bool", "a non-finite state, or a loop-closure residual past the balance config's residual_limit "
                         "(1e-3 m): the run's non-finite metrics are null (skippy.control.limit_flags)"),
    "within_limits": ("bool", "not diverged, the voltage commanded below motor.battery, q10 within kine.q10_min/max "
                              "(+-0.1 mm), the motor current below motor.current_limit"),
    "current_within_limit": ("bool", "the motor current never reached motor.current_limit (the plant's clip)"),
    "max_abs_current": ("A", "max |motor current| (actuator force / (efficiency kt); clipped at motor.current_limit)"),
    "voltage_within_battery": ("bool", "the voltage commanded never reached motor.battery (the servo never saturated)"),
    "q10_within_stops": ("bool", "q10 stayed within kine.q10_min and kine.q10_max (+-0.1 mm)"),
}
HOP_DOC = {
    **_COMMON_DOC,
    "v_takeoff": ("m/s", "CoM vertical velocity at t_m (a fixed time: smooth in the profile, the gradient path)"),
    "apex_ballistic": ("m", "v_takeoff^2 / (2 g): the rise above the CoM height at t_m that v_takeoff would give "
                            "in free flight"),
    "apex_from_measure": ("m", "z(t_m) + vz(t_m)^2 / (2 g) - z_0: the ballistic apex predicted from the state at "
                               "t_m, above the STANDING CoM height z_0 (at t_balance); it counts the CoM's rise "
                               "during the push and assumes free flight from t_m, so it exceeds apex_measured "
                               "while the toe is still on the ground at t_m (exact only for t_m in flight)"),
    "vz_liftoff": ("m/s", "CoM vertical velocity at the detected lift-off (event)"),
    "vx_liftoff": ("m/s", "CoM horizontal velocity at the detected lift-off"),
    "t_liftoff": ("s", "lift-off time: end of the last control period in contact before the toe rose above "
                       "lift_height (null: never)"),
    "apex_measured": ("m", "the measured rise: highest CoM height in flight minus the CoM height AT LIFT-OFF "
                           "(null: no lift-off)"),
    "t_touchdown": ("s", "first control period after the flight with the toe below touch_height (null: never)"),
    "t_reengage": ("s", "when the balance controller came back on (null: never)"),
    "flight_time": ("s", "t_touchdown - t_liftoff"),
    "rebalanced": ("bool", "no fall, the controller on, the toe on the ground, and over the last 0.5 s the CoM "
                           "within settle_cx of the toe and q10 within settle_q10 of q_ref"),
    "fell": ("bool", "the CoM went below fall_height, or the state went non-finite"),
    "final_cx": ("m", "mean CoM x relative to the toe over the last 0.5 s"),
    "final_q10": ("m", "mean q10 over the last 0.5 s"),
    "max_toe_after_landing": ("m", "highest toe point after the first touchdown (> 0: a bounce; null: no touchdown)"),
    "cx_touchdown": ("m", "CoM x relative to the toe at the touchdown (null: no touchdown)"),
    "reengage": ("", "controller back on at the detected touchdown, or t_off after the push (time)"),
    "t_balance": ("s", "balancing before the push"), "t_push": ("s", "duration of the voltage profile"),
    "t_off": ("s", "reengage = time only: controller back on this long after the push ends"),
    "t_total": ("s", "simulated time"),
    "profile_V": ("V", "the push's voltage samples, uniform over t_push"),
    "landing": ("", "yield: the landing phase after the touchdown (hip yields by the ankle's deflection); none"),
    "t_land": ("s", "landing = yield: duration of the landing phase"),
    "yield_gain": ("(m/s)/rad", "landing = yield: nut speed per rad of ankle deflection"),
    "yield_damping": ("(m/s)/(rad/s)", "landing = yield: nut speed per ankle rate"),
    "servo_gain_V_per_rad_s": ("V/(rad/s)", "the velocity servo's gain"),
}
BALANCE_DOC = {
    **_COMMON_DOC,
    "balanced": ("bool", "finite, |q4 - q4_ref| < fall_angle, the toe on the ground (< 1 mm), loops closed"),
    "max_q4_error": ("rad", "max |q4 - q4_ref| (q4_ref: the static balance at the reference q10)"),
    "final_cxo": ("m", "the CoM observer's estimate at the end"),
    "final_cx_error": ("m", "mean over the last second of (c_x used by the law - true c_x)"),
    "final_q10_error": ("m", "mean over the last second of (q10 - u)"),
    "max_toe_z": ("m", "highest the toe got above the ground (lift-off check)"),
    "q10": ("m", "the constant leg-angle command"), "duration": ("s", "simulated time"),
}


def write_outputs(out, p: Params, tr, m, info: dict, title: str = "") -> dict:
    """trajectory.npz, metrics.json and hop.png / balance.png (``--out DIR``).

    metrics.json has ``units`` and ``doc`` mappings for every key (:data:`HOP_DOC`,
    :data:`BALANCE_DOC`); ``t_off`` is reported only with ``reengage = "time"`` (where it is used).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in tr._asdict().items()}
    np.savez(out / "trajectory.npz", **arrays)
    md = {k: _py(v) for k, v in m._asdict().items()}
    md.update({"machine": p.machine, **info})
    if md.get("command") == "hop" and md.get("reengage") != "time":
        md.pop("t_off", None)
    docs = HOP_DOC if info["command"] == "hop" else BALANCE_DOC
    md["units"] = {k: docs[k][0] for k in md if k in docs}
    md["doc"] = {k: docs[k][1] for k in md if k in docs}
    from skippy_jax.dp.loop import json_clean

    md = json_clean(md)  # strict JSON, no NaN/Infinity tokens
    (out / "metrics.json").write_text(json.dumps(md, indent=2, allow_nan=False))
    if info["command"] == "hop":
        plot_hop(out / "hop.png", arrays, title or f"{p.machine}: hop (Sec. 7.4), MJX plant, motor mode")
    else:
        plot_balance(out / "balance.png", arrays, title or f"{p.machine}: balance, MJX plant, motor mode")
    return md


def _shade(ax, t, phase):
    """Shade the phases of a hop (Figs. 7.18-7.19) on ``ax``."""
    edges = np.flatnonzero(np.diff(phase)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(t) - 1]])
    seen = set()
    for a, b in zip(starts, ends):
        k = int(phase[a])
        ax.axvspan(t[a], t[b], color=PHASE_COLORS[k], lw=0, label=PHASES[k] if k not in seen else None)
        seen.add(k)


def plot_hop(path, a: dict, title: str):
    """q10 with the phases shaded, the voltage, the CoM height (Figs. 7.16-7.19)."""
    from matplotlib.figure import Figure

    t, ph = a["t"], a["phase"]
    fig = Figure(figsize=(10, 8), dpi=110)
    axs = fig.subplots(3, 1, sharex=True)
    for ax in axs:
        _shade(ax, t, ph)
    axs[0].plot(t, a["q10"] * 1e3, "b", lw=1, label="$q_{10}$")
    axs[0].plot(t, a["u"] * 1e3, "k--", lw=0.8, label="controller input u")
    axs[0].set_ylabel("$q_{10}$ [mm]")
    axs[0].legend(loc="best", fontsize=8, ncol=3)
    axs[0].set_title(title)
    axs[1].plot(t, a["voltage"], "r", lw=1, label="applied (mean over each 1 ms)")
    axs[1].plot(t, np.minimum(a["voltage_cmd"], 60.0), color="0.5", lw=0.6, ls=":",
                label="max |commanded| (clipped at the battery; axis capped at 60 V)")
    axs[1].set_ylabel("voltage [V]")
    axs[1].legend(loc="best", fontsize=8)
    axs[2].plot(t, a["com"][:, 1], "g", lw=1, label="CoM height")
    axs[2].plot(t, a["toe_z"] * 10 + a["com"][0, 1] - 0.1, color="0.3", lw=0.8,
                label="toe height x10 (offset)")
    axs[2].set_ylabel("height [m]")
    axs[2].set_xlabel("time [s]")
    axs[2].legend(loc="best", fontsize=8)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def plot_balance(path, a: dict, title: str):
    from matplotlib.figure import Figure

    t = a["t"]
    fig = Figure(figsize=(10, 7), dpi=110)
    axs = fig.subplots(3, 1, sharex=True)
    axs[0].plot(t, a["q10"] * 1e3, "b", lw=1, label="$q_{10}$")
    axs[0].plot(t, a["u"] * 1e3, "k--", lw=0.8, label="command")
    axs[0].set_ylabel("$q_{10}$ [mm]")
    axs[0].legend(fontsize=8)
    axs[0].set_title(title)
    axs[1].plot(t, a["cxo"] * 1e3, "m", lw=1, label="CoM observer $c_{xo}$")
    axs[1].plot(t, (a["cx_ctrl"] - a["cx_true"]) * 1e3, "c", lw=1, label="law's $c_x$ - true $c_x$")
    axs[1].set_ylabel("[mm]")
    axs[1].legend(fontsize=8)
    axs[2].plot(t, a["voltage"], "r", lw=1)
    axs[2].set_ylabel("voltage [V]")
    axs[2].set_xlabel("time [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
