"""``skippy robustness``: Monte Carlo of a closed loop under thesis Ch. 3's measured faults.

    skippy robustness MODEL --command CMD --trials N [--fault NAME=VALUE]... [--seed S] --out DIR

Groups: each named fault alone (N trials) and, with two or more, all of them together (N trials),
plus the nominal run (one trial: no fault). Every trial of every group is one element of ONE
vmapped, jitted call (sharded over the local devices when there are several); trial i of a
group draws its fault sizes and noise from ``jax.random.fold_in(PRNGKey(seed), element)``, so a
seed reproduces every trial bit for bit. No ``--fault``: the thesis's set (:data:`THESIS`).

Faults (``--fault NAME=VALUE``; how a trial's size is drawn from VALUE; model :mod:`skippy_jax.signals.faults`):

================  =======  =====================================================================
encoder_dropout   x        Table 3.2's CRC-error hold, durations times VALUE (1: as measured),
                           at each touchdown (Skippy) and at the knocks
knock             g        a knock of peak U(0, VALUE) g at a time U(0.1, 0.9) of the run
                           (the double pendulums never reach Table 3.2's 30 g by themselves);
                           the encoder hold of Table 3.2 at its peak (x1 unless encoder_dropout)
encoder_noise     rad      absolute encoders' band-limited position error, RMS VALUE (Table 3.3)
missed_counts     1/turn   the incremental encoder misses 4 counts with probability VALUE per turn
imu_latency       ms       extra IMU latency U(0, VALUE) beyond the loop's own 5 ms (4-5.6 ms)
imu_offset        rad      constant IMU offset U(-VALUE, VALUE)
imu_drift         rad/s    IMU pitch drift rate U(-VALUE, VALUE) (Sec. 3.2.3)
mass              1        each body's mass x (1 + U(-VALUE, VALUE))
com               m        each body's CoM x and y + U(-VALUE, VALUE)
spring_f25        1        each leaf spring's F25 x (1 + U(-VALUE, VALUE)) (skippy2d)
friction          1        extra motor friction/stiction U(0, VALUE) x the motor's no-load
                           friction profile (Coulomb kt I0, viscous, 1.5x breakaway; Sec. 7.4)
battery_sag       ohm      battery internal resistance U(0, VALUE): the driver's clip at
                           +-(V_nom - R_int |I|) instead of +-V_nom
================  =======  =====================================================================

Success: a hop lands (touchdown detected), re-balances (``HopMetrics.rebalanced``) and stays
within limits; a balance is balanced and within limits. Failure modes (counted per group, one
trial may have several): ``fell``, ``limit_broken``, ``diverged`` (a non-finite state; the double
pendulums: a joint rate past ``dp.loop.DIVERGED_RATE`` or, on the MJX plant, the foot off or into
the plane by ``dp.loop.CONTACT_GAP_TOL``; Skippy: its loop-closure residual beyond
``BalanceConfig.residual_limit``), and for hops
``no_touchdown`` and ``not_rebalanced``. Limits: the double pendulums' ``within_limits``
(:func:`skippy_jax.dp.loop.metrics`: capstan slip torque, battery voltage, driver current);
Skippy: the servo's voltage command outside the push never beyond ``motor.battery``; for hops also
the motor current below ``motor.current_limit`` and q10 within the hip's stops (``HopMetrics``).

Outputs: ``metrics.json`` (``success_rate``, ``ci95`` (Wilson), ``n``, ``failures`` per group,
``overall`` = all faults together, the options), ``trials.csv`` (one row per trial: group, sizes,
flags), ``outcomes.png`` (success against each fault's drawn size).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from skippy_jax.params import ParamError, Params

__all__ = ["FAULTS", "THESIS", "parse_faults", "wilson", "run_robustness", "check_trials"]

# name: (unit, lo, hi, doc)
FAULTS = {
    "encoder_dropout": ("x Table 3.2", 0.0, 10.0, "scale of Table 3.2's CRC-error durations"),
    "knock": ("g", 0.0, 1000.0, "peak acceleration bound of a knock"),
    "encoder_noise": ("rad", 0.0, 0.5, "RMS of the absolute encoders' position error (Table 3.3: 0.0073)"),
    "missed_counts": ("1/turn", 0.0, 1.0, "probability per turn of a 4-count miss (Sec. 3.1.3: 0.0016)"),
    "imu_latency": ("ms", 0.0, 10.0, "bound of the extra IMU latency (4-5.6 ms: 0.6 beyond 5)"),
    "imu_offset": ("rad", 0.0, 0.5, "bound of the constant IMU offset"),
    "imu_drift": ("rad/s", 0.0, 1.0, "bound of the IMU pitch drift rate (Sec. 3.2.3)"),
    "mass": ("1", 0.0, 0.5, "relative bound of each body's mass error"),
    "com": ("m", 0.0, 0.05, "bound of each body's CoM error (x and y)"),
    "spring_f25": ("1", 0.0, 0.5, "relative bound of each leaf spring's F25 error (skippy2d)"),
    "friction": ("x no-load friction", 0.0, 1000.0, "bound of the extra motor friction/stiction"),
    "battery_sag": ("ohm", 0.0, 10.0, "bound of the battery's internal resistance"),
}

# The thesis's faults (the default set): Sec. 3.1 Tables 3.2-3.3, Sec. 3.2-4.4.3, the model errors.
THESIS = {
    "encoder_dropout": 1.0,  # Table 3.2 as measured
    "knock": 128.0,  # g: up to Table 3.2's hardest shock (double pendulums only)
    "encoder_noise": 0.0073,  # rad, Table 3.3 RMSE
    "missed_counts": 12.0 / 7700.0,  # Sec. 3.1.3: 12 of 7700 turns
    "imu_latency": 0.6,  # ms beyond the loop's 5 ms: the VN-100's 5.6 ms (Sec. 4.4.3)
    "imu_offset": 0.0175,  # rad, the VN100's roll/pitch accuracy (Table 3.4)
    "imu_drift": 0.0175 / 55.0,  # rad/s, as read: 8 g experiment, 55 s to the accuracy limit
    "mass": 0.05,
    "com": 0.005,
    "spring_f25": 0.10,
    # Sec. 7.4 names the main motor's stiction as the main cause of Skippy's balancing oscillation
    # but gives no number: up to the data-sheet no-load friction once more (an estimate, not a
    # thesis figure). battery_sag is not in the set: the thesis gives no battery data at all.
    "friction": 1.0,
}
_SKIPPY_ONLY = {"spring_f25"}
_DP_ONLY = set()
MAX_TRIALS = 100000


def parse_faults(items, kind: str) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` -> {name: value}, every name known, every value a finite number in
    its range (ParamError naming the fault, its value, unit and range otherwise). None or empty:
    the thesis's set for this family."""
    if not items:
        return {k: v for k, v in THESIS.items()
                if not (kind != "skippy2d" and k in _SKIPPY_ONLY) and not (kind == "skippy2d" and k == "knock")}
    out = {}
    for item in items:
        if "=" not in item:
            raise ParamError(f"--fault {item!r}: expected NAME=VALUE, NAME one of {', '.join(FAULTS)}")
        name, text = (s.strip() for s in item.split("=", 1))
        if name not in FAULTS:
            raise ParamError(f"--fault {name!r} is unknown: must be one of {', '.join(FAULTS)}")
        if name in out:
            raise ParamError(f"--fault {name} is given twice")
        unit, lo, hi, doc = FAULTS[name]
        try:
            v = float(text)
        except ValueError:
            raise ParamError(f"--fault {name}={text!r}: not a number ({doc}, {unit}, valid range "
                             f">= {lo:g} and <= {hi:g})") from None
        if not math.isfinite(v) or not (lo <= v <= hi):
            raise ParamError(f"--fault {name} = {text} {unit} is out of range: must be >= {lo:g} and "
                             f"<= {hi:g} ({doc})")
        if name in _SKIPPY_ONLY and kind != "skippy2d":
            raise ParamError(f"--fault {name} applies to skippy2d only (the double pendulums have no leaf springs)")
        out[name] = v
    return out


def check_trials(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int) or not (1 <= n <= MAX_TRIALS):
        raise ParamError(f"--trials = {n!r} is out of range: must be an integer >= 1 and <= {MAX_TRIALS}")
    return n


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval (95 % for the default z) of a success rate k / n."""
    if n <= 0:
        return (0.0, 1.0)
    ph = k / n
    den = 1.0 + z * z / n
    centre = (ph + z * z / (2 * n)) / den
    half = z * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends (rounding leaves 1e-17 otherwise)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


# ------------------------------------------------------------------------------------------
# The batch: per element a Faults pytree (sizes drawn from the element's key)
# ------------------------------------------------------------------------------------------


def _element_faults(jax, jnp, F, key, active: dict[str, float], T: float, dt_ctrl: float):
    """The :class:`Faults` of one trial (traced), from its key and the group's ``active`` faults
    ({name: VALUE}; names absent are off), and the sizes drawn (for the plot)."""
    ks = jax.random.split(key, 8)
    u = lambda i: jax.random.uniform(ks[i])  # noqa: E731
    dt = jnp.result_type(float)
    f = dict(key=jax.random.fold_in(key, 99))
    sizes = {}
    knock = jnp.asarray(active["knock"], dt)
    drop = jnp.asarray(active["encoder_dropout"], dt)
    crc = jnp.where(drop > 0, drop, jnp.where(knock > 0, 1.0, 0.0))  # a knock alone: Table 3.2 x1
    f["crc_scale"] = crc
    sizes["encoder_dropout"] = crc
    kg = knock * u(0)
    f["knock_g"] = kg
    f["knock_t"] = jnp.round((0.1 + 0.8 * u(1)) * T / dt_ctrl) * dt_ctrl
    sizes["knock"] = kg
    f["encoder_noise"] = jnp.asarray(active.get("encoder_noise", 0.0), dt)
    sizes["encoder_noise"] = f["encoder_noise"]
    f["missed_counts"] = jnp.asarray(active.get("missed_counts", 0.0), dt)
    sizes["missed_counts"] = f["missed_counts"]
    f["imu_latency"] = active.get("imu_latency", 0.0) * 1e-3 * u(2)
    sizes["imu_latency"] = f["imu_latency"] * 1e3
    f["imu_offset"] = active.get("imu_offset", 0.0) * (2 * u(3) - 1)
    sizes["imu_offset"] = f["imu_offset"]
    f["imu_drift"] = active.get("imu_drift", 0.0) * (2 * u(4) - 1)
    sizes["imu_drift"] = f["imu_drift"]
    f["mass_err"] = jnp.asarray(active.get("mass", 0.0), dt)
    f["com_err"] = jnp.asarray(active.get("com", 0.0), dt)
    f["f25_err"] = jnp.asarray(active.get("spring_f25", 0.0), dt)
    f["friction"] = active.get("friction", 0.0) * u(5)
    sizes["friction"] = f["friction"]
    f["battery_sag"] = active.get("battery_sag", 0.0) * u(6)
    sizes["battery_sag"] = f["battery_sag"]
    return F.Faults(**f), sizes


def _model_error_sizes(jnp, F, p, pp) -> dict:
    """The largest error each model-error fault applied, signed (the error of the largest magnitude
    over the fault's keys, with its sign: relative for masses and F25, m for CoMs). A key that
    does nothing in this model (the main springs' F25 while ``springs.main_enabled`` is off) does
    not count."""
    out = {}
    main_on = p.kind != "skippy2d" or bool(np.asarray(p.springs.main_enabled))
    for name, keys in F.model_error_keys(p.kind).items():
        label = {"mass_err": "mass", "com_err": "com", "f25_err": "spring_f25"}[name]
        keys = tuple(k for k in keys if main_on or k != "springs.main_F25")
        if not keys:
            out[label] = jnp.zeros(())
            continue
        vals = []
        for k in keys:
            a, b = F._get(p, k), F._get(pp, k)
            vals.append(b - a if name == "com_err" else b / a - 1.0)
        v = jnp.stack(vals)
        out[label] = v[jnp.argmax(jnp.abs(v))]
    return out


def _dp_element(p: Params, command, plant_kind: str, observer: bool):
    """(element function of (key, active-mask vector), info) for a double pendulum in motor mode."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.app import dp_run as S
    from skippy_jax.dp import loop as L
    from skippy_jax.dp.control import check_can_balance, controller_params
    from skippy_jax.dp.model import build_tree
    from skippy_jax.dp.plants import make_plant
    from skippy_jax.signals import faults as F

    controller = S.default_controller(p)
    ctrl_dt = float(np.asarray(p.sim.control_dt))
    n_sub = int(round(ctrl_dt / float(np.asarray(p.sim.dt))))
    tree = build_tree(p)
    pc, contact = controller_params(p, controller)
    check_can_balance(tree, pc, contact)
    plant = make_plant(p, plant_kind)
    obs = ("rwp" if controller == "rwp" else "general") if observer else "none"
    opts = L.LoopOptions(actuation="motor", imu_latency=int(round(0.005 / ctrl_dt)), offset_observer=obs)
    qc, dqc, ddqc = (jnp.asarray(x) for x in (command.q, command.dq, command.ddq))
    T = qc.shape[0] * ctrl_dt
    law = L._law(controller)

    def element(key, values):
        active = values  # {name: traced VALUE (0: off)}
        fz, sizes = _element_faults(jax, jnp, F, key, active, T, ctrl_dt)
        pp = F.perturb_params(p, fz)
        tr = L.closed_loop(plant, tree, pp, pc, contact, qc, dqc, ddqc, motor=L.motor_from_params(pp),
                           options=opts, law=law, substeps=n_sub, control_dt=ctrl_dt, faults=fz)
        m = L.metrics(tr, L.motor_from_params(pp))
        # diverged: non-finite, a joint rate past DIVERGED_RATE or (MJX plant) the contact's residual
        # past CONTACT_GAP_TOL (dp.loop.metrics); a diverged run is neither "fell" nor a number
        flags = {"success": m.balanced & m.within_limits, "fell": ~m.balanced & ~m.diverged,
                 "limit_broken": ~m.within_limits & ~m.diverged, "diverged": m.diverged}
        sizes.update(_model_error_sizes(jnp, F, p, pp))
        vals = {"max_abs_q1": m.max_abs_q1, "rms_error": m.rms_error, "max_abs_voltage": m.max_abs_voltage}
        return flags, sizes, vals

    info = {"controller": controller, "plant": plant_kind, "actuation": "motor", "imu_latency_ms": 5.0,
            "offset_observer": obs, "duration_s": T}
    return element, info


def _loop_checks(jnp, tr, cfg, battery):
    """(diverged, the servo's voltage within the battery) of one Skippy closed-loop trajectory
    ``tr``: a non-finite state or a loop residual past ``cfg.balance.residual_limit``; the voltage
    commanded outside the open-loop push (phase 1) below ``battery``."""
    finite = jnp.all(jnp.isfinite(tr.com)) & jnp.all(jnp.isfinite(tr.q4)) & jnp.all(jnp.isfinite(tr.voltage))
    res = jnp.max(jnp.where(jnp.isfinite(tr.residual), tr.residual, jnp.inf))
    diverged = ~finite | (res > cfg.balance.residual_limit)
    v_out = jnp.where(tr.phase == 1, 0.0, jnp.where(jnp.isfinite(tr.voltage_cmd), tr.voltage_cmd, jnp.inf))
    return diverged, jnp.max(v_out) < battery


def hop_flags(jnp, tr, m, cfg, battery) -> dict:
    """A hop's outcome as ``skippy robustness`` judges it, from its trajectory ``tr`` and
    :class:`skippy.hop.HopMetrics` ``m``: success = landed, re-balanced, within the limits (the
    servo's voltage outside the push, the driver's current: its clip never acted, the hip's stops)
    and not diverged; and the failure modes (fell, limit_broken, diverged, no_touchdown,
    not_rebalanced). Traced (inside the vmapped element)."""
    diverged, within = _loop_checks(jnp, tr, cfg, battery)
    within = within & m.current_within_limit & m.q10_within_stops
    landed = jnp.isfinite(m.t_touchdown)
    ok = landed & m.rebalanced & within & ~diverged
    return {"success": ok, "fell": m.fell & ~diverged, "limit_broken": ~within, "diverged": diverged,
            "no_touchdown": ~landed, "not_rebalanced": landed & ~m.rebalanced & ~m.fell}


def _skippy_element(p: Params, command: str, duration: float | None, hop: dict | None = None):
    """(element function, info) for Skippy's hop or balance on the MJX plant (motor mode)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.signals import faults as F

    try:
        bc = SC.BalanceConfig.from_params(p, imu_latency=0.005,
                                          observer_delay=float(np.asarray(p.hop.observer_delay)))
        if command == "hop":
            kw = {} if duration is None else {"t_total": round(float(duration), 3)}
            cfg = H.HopConfig.from_params(p, balance=bc, **{**kw, **(hop or {})})
        else:
            bc = SC.BalanceConfig.from_params(p, imu_latency=0.005)
            cfg = H.HopConfig.balance_schedule(bc, round(3.0 if duration is None else float(duration), 3))
    except ValueError as e:
        raise ParamError(str(e)) from None
    plant, tree = K._models(p)
    prof = jnp.asarray(K.default_profile(p))
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    h = cfg.balance.control_dt
    N = int(round(cfg.t_total / h))
    batt = p.motor.battery

    def element(key, values):
        fz, sizes = _element_faults(jax, jnp, F, key, values, cfg.t_total, h)
        pp = F.perturb_params(p, fz)
        tr, ref = H.skippy_loop(plant, tree.obj, pp, prof, u=jnp.full((N,), q_ref), q_ref=q_ref, config=cfg,
                              faults=fz, p_ctrl=p)
        if cfg.push:
            m = H.hop_metrics(tr, pp, q_ref, cfg)
            flags = hop_flags(jnp, tr, m, cfg, batt)
            vals = {"apex_measured": jnp.where(jnp.isfinite(m.apex_measured), m.apex_measured, -1.0),
                    "max_abs_voltage_cmd": m.max_abs_voltage_cmd}
        else:
            diverged, within = _loop_checks(jnp, tr, cfg, batt)
            q4_ref = ref.q4
            fell = jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.q4), tr.q4 - q4_ref, jnp.inf))) >= cfg.balance.fall_angle
            on_ground = jnp.max(jnp.where(jnp.isfinite(tr.toe_z), tr.toe_z, jnp.inf)) < 1e-3
            ok = ~fell & on_ground & within & ~diverged
            flags = {"success": ok, "fell": (fell | ~on_ground) & ~diverged, "limit_broken": ~within,
                     "diverged": diverged}
            vals = {"max_abs_voltage_cmd": jnp.max(jnp.where(jnp.isfinite(tr.voltage_cmd), tr.voltage_cmd, jnp.inf))}
        # the touchdowns' shock as the encoder-hold model sees it: the CoM's acceleration per period
        acc = jnp.sqrt(jnp.sum(jnp.diff(tr.vcom, axis=0) ** 2, axis=1)) / h / F.G0
        vals["peak_accel_g"] = jnp.max(jnp.where(jnp.isfinite(acc), acc, -1.0))
        sizes.update(_model_error_sizes(jnp, F, p, pp))
        return flags, sizes, vals

    info = {"plant": "mjx", "actuation": "motor", "imu_latency_ms": 5.0, "t_total_s": cfg.t_total,
            "main_springs": bool(p.springs.main_enabled), "schedule": command}
    return element, info


_JITTED: dict = {}  # (the run's structure and model values) -> the jitted, vmapped element


def _structure_key(p: Params, *parts) -> tuple:
    """A run's identity for :data:`_JITTED`: the model's every value (bytes) and the options."""
    import jax

    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(p)]
    return (p.kind, p.machine, tuple((a.dtype.str, a.shape, a.tobytes()) for a in leaves)) + tuple(parts)


def _batched(element, keys, values, cache_key=None):
    """One jitted, vmapped call over the batch, the batch axis sharded over the local devices. A
    second run of the same structure in this process (``cache_key``) reuses the compiled call."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    n_dev = jax.local_device_count()
    B = keys.shape[0]
    pad = (-B) % n_dev
    if pad:
        keys = jax.numpy.concatenate([keys, keys[:pad]])
        values = {k: jax.numpy.concatenate([v, v[:pad]]) for k, v in values.items()}
    if n_dev > 1:
        sh = NamedSharding(Mesh(np.array(jax.local_devices()), ("b",)), PartitionSpec("b"))
        keys = jax.device_put(keys, sh)
        values = {k: jax.device_put(v, sh) for k, v in values.items()}
    fn = _JITTED.get(cache_key) if cache_key is not None else None
    if fn is None:
        fn = jax.jit(jax.vmap(element))
        if cache_key is not None:
            _JITTED[cache_key] = fn
    out = fn(keys, values)
    out = jax.tree_util.tree_map(lambda a: np.asarray(a)[:B], out)
    return out, n_dev


def _groups(faults: dict[str, float], each: bool = True) -> list[tuple[str, dict[str, float]]]:
    """Each fault alone, then all together (two or more faults); ``each`` False: all together only."""
    if not each:
        return [("all", dict(faults))]
    g = [(name, {name: v}) for name, v in faults.items()]
    if len(faults) > 1:
        g.append(("all", dict(faults)))
    return g


def run_robustness(p: Params, command: str, trials: int, faults: dict[str, float], out: str | Path, *,
                   seed: int = 0, plant: str = "ideal", duration: float | None = None, observer: str = "auto",
                   progress=None, each: bool = True, hop: dict | None = None) -> dict:
    """The Monte Carlo of the module doc; returns the metrics.json document. Every input is checked
    (ParamError) before anything compiles. ``each=False``: only the nominal trial and all the
    faults together (a tenth of the rollouts for the thesis's set). ``hop``: skippy2d hop only,
    :class:`skippy.hop.HopConfig` fields overriding the model's (e.g. ``t_balance``, ``t_total``)."""
    import jax
    import jax.numpy as jnp

    check_trials(trials)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParamError(f"--seed = {seed!r} is out of range: must be an integer >= 0")
    if observer not in ("auto", "on", "off"):
        raise ParamError(f"--offset-observer {observer!r} is unknown: must be auto, on or off")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParamError(f"--out {str(out)!r} exists and is not a folder")
    if p.kind == "skippy2d":
        if command not in ("hop", "balance"):
            raise ParamError(f"--command {command!r} is unknown for skippy2d: must be hop or balance")
        if plant not in (None, "mjx"):
            raise ParamError("skippy2d runs on --plant mjx")
        if duration is not None and not (0.1 <= duration <= 30.0):
            raise ParamError(f"--duration {duration!r} s is out of range: must be >= 0.1 and <= 30")
        element, info = _skippy_element(p, command, duration, hop)
        ckey = _structure_key(p, command, duration, tuple(sorted((hop or {}).items())),
                              bool(jax.config.jax_enable_x64))
    else:
        from skippy_jax.app import dp_run as S

        if plant not in (None, "ideal", "mjx"):
            raise ParamError(f"--plant {plant!r} is unknown: must be ideal or mjx")
        kw = {} if duration is None else {"duration": float(duration)}
        if duration is not None and not (0.1 <= duration <= 60.0):
            raise ParamError(f"--duration {duration!r} s is out of range: must be >= 0.1 and <= 60")
        try:
            cmd = S.load_command(command, float(p.sim.control_dt), **kw)
        except TypeError:
            raise ParamError(f"--duration does not apply to --command {command!r}") from None
        obs_on = observer == "on" or (observer == "auto" and ("imu_offset" in faults or "imu_drift" in faults))
        element, info = _dp_element(p, cmd, plant or "ideal", obs_on)
        ckey = _structure_key(p, np.asarray(cmd.q).tobytes(), np.asarray(cmd.dq).tobytes(),
                              np.asarray(cmd.ddq).tobytes(), plant or "ideal", obs_on,
                              bool(jax.config.jax_enable_x64))

    groups = [("none", {})] + _groups(faults, each)
    names = list(FAULTS)
    counts = [1] + [trials] * (len(groups) - 1)
    vals = {n: np.concatenate([np.full(c, g.get(n, 0.0)) for (_, g), c in zip(groups, counts)]) for n in names}
    B = int(sum(counts))
    base = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(B))
    dtype = jnp.result_type(float)
    values = {n: jnp.asarray(v, dtype) for n, v in vals.items()}
    t0 = time.perf_counter()
    if progress is not None:
        progress.begin_rollout()
    (flags, sizes, metr), n_dev = _batched(element, keys, values, ckey)
    if progress is not None:
        progress.end_rollout()
    seconds = time.perf_counter() - t0

    group_of = np.concatenate([np.full(c, i) for i, c in enumerate(counts)])
    modes = [k for k in flags if k != "success"]
    doc_groups = {}
    for i, (name, g) in enumerate(groups):
        sel = group_of == i
        n = int(sel.sum())
        k = int(flags["success"][sel].sum())
        lo, hi = wilson(k, n)
        doc_groups[name] = {"faults": g, "n": n, "successes": k, "success_rate": k / n, "ci95": [lo, hi],
                            "failures": {m: int(flags[m][sel].sum()) for m in modes}}
    overall = doc_groups["all"] if "all" in doc_groups else doc_groups[groups[-1][0]]
    doc = {"machine": p.machine, "command": command, "trials": trials, "seed": seed,
           "faults": faults, "units": {k: FAULTS[k][0] for k in faults},
           "success_rate": overall["success_rate"], "ci95": overall["ci95"], "overall_group": groups[-1][0],
           "groups": doc_groups, "success": ("lands, re-balances, within limits, not diverged" if
                                            command == "hop" else "balanced, within limits, not diverged"),
           "elements": B, "dtype": str(np.dtype(dtype)), "devices": n_dev, "device": str(jax.devices()[0].platform), "seconds": seconds,
           **info}
    rows = []
    for b in range(B):
        r = {"element": b, "group": groups[group_of[b]][0]}
        r.update({f"size_{k}": float(sizes[k][b]) for k in sizes})
        r.update({k: bool(flags[k][b]) for k in flags})
        r.update({k: float(metr[k][b]) for k in metr})
        rows.append(r)
    _write_out(out, doc, rows, groups, sizes, flags, group_of)
    return doc


def _write_out(out: Path, doc, rows, groups, sizes, flags, group_of):
    """metrics.json, trials.csv and outcomes.png through :func:`skippy_jax.app.outdir.staged`
    (nothing half-written is left behind)."""
    from skippy_jax.app import outdir

    with outdir.staged(out) as tmp:  # the project's one staging: nothing half-written on any exit
        (tmp / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
        with open(tmp / "trials.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        _plot(tmp / "outcomes.png", doc, groups, sizes, flags, group_of)


_SIZE_UNIT = {"encoder_dropout": "x Table 3.2", "knock": "g", "encoder_noise": "rad RMS",
              "missed_counts": "1/turn", "imu_latency": "ms extra", "imu_offset": "rad",
              "imu_drift": "rad/s", "mass": "largest rel. error, signed", "com": "largest error m, signed",
              "spring_f25": "largest rel. error of an active spring, signed", "friction": "x no-load friction", "battery_sag": "ohm"}


def _plot(path, doc, groups, sizes, flags, group_of):
    """Success (1) / failure (0) of each single-fault group's trials against the fault's drawn size,
    and the success rates with their 95 % intervals."""
    from matplotlib.figure import Figure

    single = [(i, name) for i, (name, g) in enumerate(groups) if name not in ("none", "all")]
    n = len(single) + 1
    cols = min(3, n)
    rows = int(math.ceil(n / cols))
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows), dpi=100)
    rng = np.random.default_rng(0)
    for j, (i, name) in enumerate(single):
        ax = fig.add_subplot(rows, cols, j + 1)
        sel = group_of == i
        x = sizes[name][sel]
        y = flags["success"][sel].astype(float)
        ax.scatter(x, y + rng.uniform(-0.08, 0.08, y.shape), s=6, alpha=0.5,
                   c=np.where(y > 0, "tab:green", "tab:red"))
        ax.set_yticks([0, 1], ["fail", "success"])
        ax.set_xlabel(f"{name} [{_SIZE_UNIT[name]}]")
        ax.set_title(f"{name}: {doc['groups'][name]['success_rate']:.0%}", fontsize=9)
        ax.grid(alpha=0.3)
    ax = fig.add_subplot(rows, cols, n)
    labels = [name for name, _ in groups]
    r = [doc["groups"][k]["success_rate"] for k in labels]
    lo = [max(0.0, r[i] - doc["groups"][k]["ci95"][0]) for i, k in enumerate(labels)]
    hi = [max(0.0, doc["groups"][k]["ci95"][1] - r[i]) for i, k in enumerate(labels)]
    ax.errorbar(range(len(labels)), r, yerr=[lo, hi], fmt="o", capsize=3)
    ax.set_xticks(range(len(labels)), labels, rotation=60, fontsize=7)
    ax.set_ylabel("success rate [1] (95 % Wilson)")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{doc['machine']} --command {doc['command']}: {doc['trials']} trials per group, seed {doc['seed']}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
