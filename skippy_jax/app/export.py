"""``skippy export MODEL --out DIR``: a design as firmware constants, C99 sources and golden vectors.

For the robot's embedded controller (a single-precision FPU, the balance controller at 1 kHz and
the motor servo at 5 kHz, Sec. 4.4.4). What is written (DESIGN.md "Contracts"):

* ``include/skippy_design.h``: every value of the model (the file's numbers, the schema defaults
  it leaves out, Skippy's derived ``kine`` quantities of App. B) as ``#define
  SKIPPY_<SECTION>_<KEY> <float32 literal>`` with its unit and source; arrays (the hop profiles)
  as ``static const float`` with a ``_LEN``; the derived controller constants ``SKIPPY_CTRL_*``
  (Tc*, Gv, the pole-placement gains at the balanced reference, the acausal filter's alpha1,
  alpha2 and coefficients, the theoretical response's, the servo gain, back-EMF constant and gear
  ratio, the 400 rad/s Butterworth at the servo rate, the observers', the actuator limits and,
  for Skippy, the hop's timing and landing gains); ``SKIPPY_MODEL_SHA256``, ``SKIPPY_JAX_VERSION``.
* ``skippy_design.json``: ``{"constants": {NAME: {"value", "unit", "source"}}, "arrays", "model",
  "model_sha256", "skippy_jax", ...}``: the same numbers in float64 (float32 of each equals the
  header's literal).
* ``include/skippy_filters.h``, ``src/skippy_filters.c`` (every model) and, for skippy2d,
  ``skippy_kin.h/.c`` (App. B's hopper6gq) and ``skippy_hop.h/.c`` (the push profile and the hop's
  phase machine), for the double pendulums ``skippy_dp.h/.c`` (the balance law of
  ``dp.control.control_law``, H_G and C_G in closed form): hand-written C99 in ``skippy_jax/app/firmware/`` (package data), copied as is;
  their numbers come from the header.
* ``golden/*.csv``: inputs and the JAX functions' outputs (float64, from float32 inputs),
  ``test_golden.c`` and a ``Makefile`` whose ``make test`` compiles with ``cc -std=c99 -Wall
  -Wextra -Werror -pedantic -O2`` and compares (tolerances in ``test_golden.c``, each justified).

Every number is computed by the package's own functions (never retyped): ``params`` (values,
units, docs), ``skippy.info`` / ``dp.dynamics`` (Tc, Gv, Y1, Y2), ``physics.balance.gains``,
``signals.filters`` (coefficients, the golden filters), ``physics.motor``, ``signals.observers``,
``skippy.kinematics`` (the golden hopper_gq), ``skippy.hop`` (the profile, the hop's timing).
The hop phase machine's golden vectors come from the loop's own phase functions
(:func:`skippy_jax.skippy.hop.phase_step`, :func:`~skippy_jax.skippy.hop.phase_after_period`, which
:func:`~skippy_jax.skippy.hop.skippy_loop` runs every period) on scripted measured signals
(:func:`hop_phase_reference`); their switching times are also tested against the closed form of
the schedule (``tests/test_export.py``).

Errors (:class:`~skippy_jax.params.ParamError`, ``skippy: error: ...``, exit 2) come before anything
is written: the tree is built in a temporary folder beside ``DIR`` and renamed into place last.
Golden vectors need float64: :func:`export` refuses to run without ``jax_enable_x64`` (the CLI
enables it, as ``skippy info`` does).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from skippy_jax.app import outdir
from skippy_jax.params import DERIVED, ParamError, load, validated_values

__all__ = ["export", "c_float", "Constant", "design_constants", "hop_phase_reference", "FIRMWARE_DIR",
           "parse_header"]

FIRMWARE_DIR = Path(__file__).resolve().parent / "firmware"
_COMMON_C = ("skippy_filters",)
_SKIPPY_C = ("skippy_kin", "skippy_hop", "skippy_calib", "skippy_ff", "skippy_law", "skippy_balance")
_DP_C = ("skippy_dp",)
_MARK = "skippy_design.json"  # an earlier export: the one kind of existing --out replaced


@dataclasses.dataclass(frozen=True)
class Constant:
    """One exported number: ``#define name literal /* unit; doc; source */``."""

    name: str
    value: float | int
    unit: str
    source: str
    doc: str = ""


def c_float(x: float) -> str:
    """The C float literal of ``float32(x)`` with the shortest digits that round-trip
    (``0.245f``, ``7.28e-06f``, ``(-0.135315f)``): ``strtof`` of it gives ``float32(x)`` back."""
    s = str(np.float32(x))
    if not math.isfinite(float(np.float32(x))):
        raise ParamError(f"value {x!r} is not finite in float32")
    if not any(ch in s for ch in ".e"):
        s += ".0"
    return f"({s}f)" if s.startswith("-") else f"{s}f"


def _name(dotted: str) -> str:
    sec, key = dotted.split(".", 1)
    return f"SKIPPY_{sec.upper()}_{key.upper()}"


def _num(x) -> float:
    return float(np.asarray(x))


# --------------------------------------------------------------------------------------------
# Loading and the --out check (all before any computation)
# --------------------------------------------------------------------------------------------


def _load(model, overrides):
    try:
        p = load(model, **overrides)
        text = Path(p.source).read_bytes()
        raw = tomllib.loads(text.decode())
    except (UnicodeDecodeError, IsADirectoryError, PermissionError) as e:
        raise ParamError(f"model {str(model)!r} is not a model file (a TOML text file): {e}") from None
    kind, machine, schema, values = validated_values(raw, overrides, src=p.source)
    file_keys = {f"{s}.{k}" for s, sec in raw.items() if isinstance(sec, dict) for k in sec}
    return p, raw, text, schema, values, file_keys


def _check_out(out) -> Path:
    out = Path(out).expanduser().absolute()
    if out.exists():
        if not out.is_dir():
            raise ParamError(f"--out {str(out)!r} exists and is not a directory")
        if any(out.iterdir()) and not (out / _MARK).is_file():
            raise ParamError(f"--out {str(out)!r} is a non-empty directory that is not an earlier "
                             f"export (no {_MARK}): choose a new or empty directory")
    anc = out.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise ParamError(f"--out {str(out)!r} is not writable ({str(anc)!r} is not a writable directory)")
    return out


# --------------------------------------------------------------------------------------------
# The constants
# --------------------------------------------------------------------------------------------


def _model_constants(p, schema, values, file_keys, src, overrides=()):
    """Every validated value of the model: numbers as constants, lists as arrays, strings as options."""
    consts, arrays, options = [], {}, {}
    for k, v in values.items():
        spec = schema[k]
        where = ("--set override" if k in overrides else src if k in file_keys
                 else "default (skippy_jax.params schema)")
        if spec.type == "array":
            arrays[_name(k)] = {"value": [float(x) for x in v], "unit": spec.unit, "source": where,
                                "doc": spec.doc}
        elif spec.type == "str":
            options[k] = v
        elif spec.type in ("bool", "int"):
            consts.append(Constant(_name(k), int(v), spec.unit, where, spec.doc))
        else:
            consts.append(Constant(_name(k), float(v), spec.unit, where, spec.doc))
    if p.kind == "skippy2d":  # App. B's "Given Quantities", computed from the file's coordinates
        seen = {}
        for key, fn in DERIVED["kine"].items():
            v = _num(fn(p.kine))
            name = _name(f"kine.{key}")
            if name in seen:  # A3 / a3, A5 / a5: one quantity under two spellings
                if seen[name] != v:
                    raise ParamError(f"derived kine.{key} = {v} differs from {name} = {seen[name]}")
                continue
            seen[name] = v
            unit = "rad" if key[0] in "aA" or key == "bar4_phi" else "m"
            consts.append(Constant(name, v, unit, "derived: skippy_jax.params.DERIVED['kine'] (App. B)",
                                   f"App. B given quantity {key}"))
    return consts, arrays, options


def _first_order(dt, T):
    from skippy_jax.signals import filters

    return tuple(_num(c) for c in filters.low_pass_coefficients(dt, T, "foh"))


def _butterworth(fs):
    import scipy.signal

    from skippy_jax.dp.loop import LoopOptions
    from skippy_jax.signals import filters

    cutoff = LoopOptions().velocity_cutoff  # rad/s, Sec. 4.4.3
    b, a = filters.butterworth2_coefficients(cutoff, fs)
    b, a = b / a[0], a / a[0]  # as filters.butterworth2 applies them
    zi = scipy.signal.lfilter_zi(b, a)
    return cutoff, b, a, zi


def design_constants(p) -> tuple[list[Constant], SimpleNamespace]:
    """The derived ``SKIPPY_CTRL_*`` constants of a loaded model (float64), and the numbers the
    golden vectors need (``ctx``: Tc*, lambda4, rates, the hop's config ...)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.physics import balance as bal
    from skippy_jax.physics import motor as M
    from skippy_jax.signals import filters

    C = []

    def add(name, value, unit, source, doc=""):
        C.append(Constant("SKIPPY_CTRL_" + name, value, unit, source, doc))

    control_dt, servo_dt = _num(p.sim.control_dt), _num(p.sim.servo_dt)
    ctx = SimpleNamespace(control_dt=control_dt, servo_dt=servo_dt, kind=p.kind)
    if p.kind == "skippy2d":
        from skippy_jax.skippy import control as SC
        from skippy_jax.skippy import info as SI
        from skippy_jax.skippy import kinematics as K

        pc = SC.controller_params(p)
        inf = SI.info(pc)
        src_m = ("skippy_jax.skippy.info.info of skippy.control.controller_params (toe radius "
                 "max(r, 1 mm)) at the balanced reference q10 = hop.q10_ref")
        Tc_ref, Gv, Y1, Y2, D, mass = (float(inf[k]) for k in ("Tc", "Gv", "Y1", "Y2", "D", "mass"))
        gv_unit = "m/m"
        motor = SC.skippy_motor(p)
        src_motor = "skippy_jax.skippy.control.skippy_motor (model [motor])"
    else:
        from skippy_jax.app.dp_run import default_controller
        from skippy_jax.dp import dynamics as dy
        from skippy_jax.dp.control import controller_params
        from skippy_jax.dp.loop import motor_from_params
        from skippy_jax.dp.model import build_tree, dp_geometry
        from skippy_jax.signals.observers import ld_q1_sensitivity

        controller = default_controller(p)
        pc, contact = controller_params(p, controller)
        tree = build_tree(pc)

        @jax.jit
        def run(pc):
            i = dy.dp_info(tree, pc, contact=contact)
            k = ld_q1_sensitivity(tree, pc, jnp.stack([i.lean_q1, jnp.zeros_like(i.lean_q1)]), contact=contact)
            return i, k

        inf, k_obs = run(pc)
        src_m = (f"skippy_jax.dp.dynamics.dp_info (controller {controller!r}, contact {contact!r}) at the "
                 f"balanced reference q2 = 0")
        Tc_ref, Gv, Y1, Y2, D, mass = (_num(getattr(inf, k)) for k in ("Tc", "Gv", "Y1", "Y2", "D", "mass"))
        gv_unit = "m"
        motor = motor_from_params(p)
        src_motor = "skippy_jax.dp.loop.motor_from_params (model [actuator])"
        ctx.controller = controller
        ctx.dp = SimpleNamespace(tree=tree, pc=pc, contact=contact)
        geo = dp_geometry(pc)
        src_geo = (f"skippy_jax.dp.model.dp_geometry of the controller's model "
                   f"(dp.control.controller_params, {controller!r})")
        for key, unit, what in (("r", "m", "the tree's contact radius"), ("alpha", "rad", "the tree's slope"),
                                ("c1x", "m", "body 1 CoM x from the circle's centre"),
                                ("c1y", "m", "body 1 CoM y from the circle's centre"),
                                ("L1", "m", "joint 2 above the circle's centre"), ("c2x", "m", "body 2 CoM x"),
                                ("c2y", "m", "body 2 CoM y from joint 2"), ("m1", "kg", "body 1 mass"),
                                ("m2", "kg", "body 2 mass"), ("I1", "kg m^2", "body 1 inertia about its CoM"),
                                ("I2", "kg m^2", "body 2 inertia about its CoM")):
            add("DP_" + key.upper(), _num(getattr(geo, key)), unit, src_geo, what + " (skippy_dp.c)")
        add("DP_CONTACT_R", _num(geo.r) if contact in ("rolling", "slope") else 0.0, "m",
            "dp.control.control_law: r for contact 'rolling' / 'slope', else 0", "the contact matrix's radius")
        add("DP_CONTACT_ALPHA", _num(geo.alpha) if contact == "slope" else 0.0, "rad",
            "dp.control.control_law: alpha for contact 'slope', else 0", "the contact matrix's slope")
    # Tc* and the poles as dp.control.tc_star / dp.loop.closed_loop choose them (both families)
    Tc_given = _num(p.control.Tc_star)
    Ts = Tc_given if Tc_given > 0 else Tc_ref
    l23_given = _num(p.control.lambda23)
    l23 = l23_given if l23_given < 0 else -1.0 / Ts
    l4 = _num(p.control.lambda4)
    l1 = -1.0 / Tc_ref
    kdd, kd, kL, kq = (_num(x) for x in bal.gains(SimpleNamespace(Y1=Y1, Y2=Y2), l1, l23, l23, l4))
    a1, a2 = (_num(x) for x in filters.feedforward_gains(l23, l23))
    ctx.Ts, ctx.l4, ctx.l23, ctx.a1, ctx.a2 = Ts, l4, l23, a1, a2

    src_tc = "control.Tc_star if > 0, else Tc at the reference (skippy_jax.dp.control.tc_star's rule)"
    add("TC", Ts, "s", src_tc, "Tc*: the acausal filter's time constant Tf (4.19-4.20)")
    add("TC_REF", Tc_ref, "s", src_m, "toppling time constant Tc at the balanced reference")
    add("GV", Gv, gv_unit, src_m, "linear velocity gain Gv (6.28)")
    add("Y1", Y1, "(6.22)", src_m, "Y1 = H_R01 / D (6.22)")
    add("Y2", Y2, "(6.22)", src_m, "Y2 = H_R11 / (g D) (6.22)")
    add("D", D, "(6.23)", src_m, "D = H01 H12 - H11 H02 (6.23); 0: unable to balance")
    add("MASS", mass, "kg", src_m, "total mass of the controller's model")
    add("LAMBDA1", l1, "1/s", "-1 / SKIPPY_CTRL_TC_REF (Sec. 5.2)", "pole lambda1 at the reference")
    add("LAMBDA23", l23, "1/s", "control.lambda23 if < 0, else -1/Tc* (dp.loop.closed_loop)",
        "poles lambda2 = lambda3")
    add("LAMBDA4", l4, "1/s", "control.lambda4", "bandwidth pole")
    src_g = "skippy_jax.physics.balance.gains (4.17-4.18) with Y1, Y2 at the reference"
    add("KDD", kdd, "1/s", src_g, "gain on L'' of the law 4.16 (the law recomputes it per step from Tc(q))")
    add("KD", kd, "1/s^2", src_g, "gain on L'")
    add("KL", kL, "1/s^3", src_g, "gain on L")
    add("KQ", kq, "N m/s^2 per " + ("m" if p.kind == "skippy2d" else "rad"), src_g, "gain on q_a - u")
    src_a = "skippy_jax.signals.filters.feedforward_gains(lambda23, lambda23)"
    add("ALPHA1", a1, "s", src_a, "u = q_f + alpha1 dq_f + alpha2 ddq_f (4.19)")
    add("ALPHA2", a2, "s^2", src_a, "(4.19)")
    src_lp = "skippy_jax.signals.filters.low_pass_coefficients(sim.control_dt, T, 'foh')"
    for pre, T, what in (("AF", Ts, "acausal filter AF, T = Tc* (4.19)"),
                         ("TR", -1.0 / l4, "theoretical response, T = -1/lambda4 (4.21)")):
        a, b0, b1 = _first_order(control_dt, T)
        add(pre + "_T", T, "s", src_lp, what)
        add(pre + "_A", a, "", src_lp, f"{what}: y[k+1] = a y[k] + b0 x[k+1] + b1 x[k]")
        add(pre + "_B0", b0, "", src_lp, what)
        add(pre + "_B1", b1, "", src_lp, what)
    add("CONTROL_RATE", 1.0 / control_dt, "Hz", "1 / sim.control_dt", "balance controller rate")
    add("SERVO_RATE", 1.0 / servo_dt, "Hz", "1 / sim.servo_dt", "velocity servo rate")
    add("SERVO_KP", _num(M.servo_gain(p.actuator)), "V/(rad/s)",
        "skippy_jax.physics.motor.servo_gain (actuator.Kp, actuator.Kp_units)",
        "velocity servo gain V = Kp (w_cmd - w) + ke w_cmd (Sec. 4.4.4)")
    add("KE", _num(motor.ke), "V s/rad", src_motor, "back-EMF constant (= kt, SI)")
    add("KT", _num(motor.kt), "N m/A", src_motor, "torque constant")
    add("GEAR", _num(motor.gear), "rad/m" if p.kind == "skippy2d" else "1", src_motor,
        "motor rad per joint unit" + (" (2 pi / motor.lead)" if p.kind == "skippy2d" else " (actuator.gear)"))
    add("REFLECTED_INERTIA", _num(M.reflected_inertia(motor)), "kg" if p.kind == "skippy2d" else "kg m^2",
        "skippy_jax.physics.motor.reflected_inertia", "rotor inertia J G^2 at the joint")
    add("BATTERY", _num(motor.battery_voltage), "V", src_motor, "the driver saturates the voltage at +-this")
    add("CURRENT_LIMIT", _num(motor.current_limit), "A", src_motor, "the driver's active current limit")
    if motor.output_torque_limit is not None:
        add("SLIP_TORQUE", _num(motor.output_torque_limit), "N m", src_motor, "capstan slip limit (Sec. 4.4.1)")
    cutoff, b, a, zi = _butterworth(1.0 / servo_dt)
    src_bw = "skippy_jax.signals.filters.butterworth2_coefficients + scipy.signal.lfilter_zi (Sec. 4.4.3)"
    add("BW_CUTOFF", cutoff, "rad/s", "skippy_jax.dp.loop.LoopOptions.velocity_cutoff", "velocity filter cutoff")
    for i, name in enumerate(("B0", "B1", "B2")):
        add("BW_" + name, float(b[i]), "", src_bw, "Butterworth numerator at the servo rate (a0 = 1)")
    add("BW_A1", float(a[1]), "", src_bw, "Butterworth denominator")
    add("BW_A2", float(a[2]), "", src_bw, "Butterworth denominator")
    add("BW_ZI1", float(zi[0]), "", src_bw, "steady-state register 1 per unit input")
    add("BW_ZI2", float(zi[1]), "", src_bw, "steady-state register 2 per unit input")
    ctx.bw_cutoff = cutoff
    g = _num(p.sim.gravity)
    if p.kind == "skippy2d":
        from skippy_jax.skippy.control import BalanceConfig

        T_obs = BalanceConfig().observer_T
        src_obs = "skippy_jax.skippy.control.BalanceConfig.observer_T (Sec. 7.3)"
    else:
        from skippy_jax.signals.observers import T_OBSERVER

        T_obs = T_OBSERVER
        src_obs = "skippy_jax.signals.observers.T_OBSERVER (Secs. 4.3, 7.3)"
        add("OBS_K", _num(k_obs), "N m/rad", "skippy_jax.signals.observers.ld_q1_sensitivity at the reference",
            "balance-offset observer sensitivity k = dLd/dq1: q_o = LPF(a + (Ld - dL/dt)/k)")
    a_o, b0_o, b1_o = _first_order(control_dt, T_obs)
    add("OBS_T", T_obs, "s", src_obs, "observers' low-pass time constant (1 rad/s)")
    add("OBS_A", a_o, "", src_lp, "observers' low-pass, T = OBS_T")
    add("OBS_B0", b0_o, "", src_lp, "observers' low-pass")
    add("OBS_B1", b1_o, "", src_lp, "observers' low-pass")
    add("COM_OBS_K", -mass * g, "N", "skippy_jax.signals.observers.com_observer (k = -m g)",
        "CoM observer (7.9): c_xo = LPF(b + (Ld - dL/dt)/k)")
    if p.kind == "skippy2d":
        from skippy_jax.skippy import hop as H

        add("TSTAB", K.TSTAB, "s", "skippy_jax.skippy.kinematics.TSTAB", "hopper6gq's Baumgarte time constant")
        add("SERVO_STIFFNESS", _num(SC.servo_stiffness(p)), "N/(m/s)", "skippy_jax.skippy.control.servo_stiffness",
            "nut force per m/s of velocity error, eta kt G^2 (Kp + ke) / R")
        cfg = H.HopConfig.from_params(p)
        h = cfg.balance.control_dt
        src_h = "skippy_jax.skippy.hop.HopConfig.from_params (model [hop])"
        t_wait = cfg.t_land if cfg.landing == "yield" else cfg.t_settle
        k_bal = int(round(cfg.t_balance / h))
        k_end = int(round((cfg.t_balance + cfg.t_push) / h))
        # skippy_loop's tests t >= t0 + T - 1e-9 on t = k h: the first period k >= k0 + ceil(T/h - 1e-6)
        n_wait = int(math.ceil(t_wait / h - 1e-6))
        n_off = int(math.ceil(cfg.t_off / h - 1e-6))
        ret_gain = _num(H._u_return(0.0, 1.0, 0.0, cfg.t_return, a1, a2))  # 1 - a1/T + a2/T^2
        decay = _num(H._u_return(0.0, 1.0, h, cfg.t_return, 0.0, 0.0))  # exp(-h/T)
        add("HOP_T_BALANCE", cfg.t_balance, "s", src_h, "balancing before the push")
        add("HOP_K_BALANCE", k_bal, "periods", src_h, "the push starts at this controller period")
        add("HOP_K_PUSH_END", k_end, "periods", src_h, "the push ends at this period (t_balance + t_push)")
        add("HOP_T_LAND", t_wait, "s", src_h, "landing phase after the touchdown (active spring variant)")
        add("HOP_N_LAND", n_wait, "periods", src_h, "controller back on this many periods after the touchdown")
        add("HOP_N_OFF", n_off, "periods", src_h, "timed re-engagement: periods after the push's end (t_off)")
        add("HOP_YIELD_GAIN", cfg.yield_gain, "(m/s)/rad", src_h, "landing nut speed per rad of ankle deflection")
        add("HOP_YIELD_DAMPING", cfg.yield_damping, "(m/s)/(rad/s)", src_h, "landing nut speed per ankle rate")
        add("HOP_FLIGHT_GAIN", cfg.flight_gain, "1/s", src_h,
            "flight: nut speed per m of the CoM's offset from the toe beyond HOP_FLIGHT_CX (0: off)")
        add("HOP_FLIGHT_CX", cfg.flight_cx, "m", src_h, "flight: the CoM's aimed offset from the toe")
        add("HOP_FLIGHT_BRAKE_CURRENT", cfg.flight_brake_current, "A", src_h,
            "after the push, servo off (0 V): the driver's current loop bounds the shorted motor's braking "
            "current to this (0: unbounded, the driver's own current_limit clips)")
        add("HOP_LIFT_HEIGHT", cfg.lift_height, "m", src_h, "toe above this after the push began: flying")
        add("HOP_TOUCH_HEIGHT", cfg.touch_height, "m", src_h, "toe below this after a flight: touchdown")
        add("HOP_T_RETURN", cfg.t_return, "s", src_h, "time constant of the q10 command's return to q10_ref")
        add("HOP_RETURN_GAIN", ret_gain, "", "skippy_jax.skippy.hop._u_return: 1 - alpha1/T + alpha2/T^2",
            "u = q_ref + e (this), e = (q_on - q_ref) exp(-s/T)")
        add("HOP_RETURN_DECAY", decay, "", "skippy_jax.skippy.hop._u_return: exp(-control_dt/T)",
            "e's factor per controller period")
        add("HOP_OBSERVER_DELAY", cfg.balance.observer_delay, "s", src_h,
            "CoM observer held this long after the controller (re)starts")
        add("HOP_IMU_CALIBRATION", int(cfg.imu_calibration), "", src_h,
            "1: calibrate the IMU standing before the hop: subtract, from every IMU pitch reading, "
            "the reading's offset from the attitude at which the controller's model has the CoM "
            "over the toe (skippy_jax.skippy.hop.settled_imu_correction)")
        lo, hi = (_num(x) for x in K.q10_valid_range(p.kine))
        src_k = "skippy_jax.skippy.kinematics.q10_valid_range"
        C.append(Constant("SKIPPY_KINE_Q10_VALID_LO", lo, "m", src_k, "loops close for q10 above this (open)"))
        C.append(Constant("SKIPPY_KINE_Q10_VALID_HI", hi, "m", src_k, "loops close for q10 below this (open)"))
        ctx.cfg, ctx.q10_lo, ctx.q10_hi = cfg, lo, hi
        ctx.n = dict(k_bal=k_bal, k_end=k_end, n_wait=n_wait)
    return C, ctx


# --------------------------------------------------------------------------------------------
# Golden vectors (float64 JAX on float32-representable inputs)
# --------------------------------------------------------------------------------------------


def _f32(x) -> np.ndarray:
    """float32-rounded values held as float64: what the C reads from the CSV, exactly."""
    return np.asarray(np.asarray(x, np.float64).astype(np.float32), np.float64)


def _golden_filters(ctx) -> dict[str, tuple[list[str], np.ndarray]]:
    import jax
    import jax.numpy as jnp

    from skippy_jax.signals import filters

    rng = np.random.default_rng(10)
    out = {}
    # commands at the controller rate, amplitude ~1 (the filters are linear: any unit)
    n = 2000
    t = np.arange(n) * ctx.control_dt
    x = (0.3 * np.sin(2 * np.pi * 1.3 * t) + 0.5 * (t >= 0.5) + 0.4 * np.clip(t - 1.2, 0.0, 0.3) / 0.3
         - 0.2 * (t >= 1.7) + 0.01 * rng.standard_normal(n))
    x = _f32(x)
    out["acausal"] = (["x", "qf"], np.column_stack([x, np.asarray(filters.acausal_filter(jnp.asarray(x), ctx.control_dt, ctx.Ts))]))
    out["response"] = (["x", "qt"], np.column_stack([x, np.asarray(filters.theoretical_response(jnp.asarray(x), ctx.control_dt, ctx.l4))]))
    # at the servo rate: a velocity-like signal (rad/s) and an encoder angle (rad)
    fs = 1.0 / ctx.servo_dt
    n = 1500
    t = np.arange(n) * ctx.servo_dt
    v = 80 * np.sin(2 * np.pi * 30 * t) + 50 * (t >= 0.05) - 120 * (t >= 0.2) + 10 * rng.standard_normal(n)
    v = _f32(v)
    bw = filters.butterworth2(ctx.bw_cutoff, fs)
    _, yb = jax.lax.scan(lambda s, xk: bw.update(s, xk), bw.init(jnp.asarray(v[0])), jnp.asarray(v))
    out["butter"] = (["x", "y"], np.column_stack([v, np.asarray(yb)]))
    pos = _f32(2.0 + np.cumsum(v) * ctx.servo_dt)
    ve = filters.velocity_estimator(fs, ctx.bw_cutoff)
    _, yv = jax.lax.scan(lambda s, xk: ve.update(s, xk), ve.init(jnp.asarray(pos[0])), jnp.asarray(pos))
    out["velest"] = (["x", "v"], np.column_stack([pos, np.asarray(yv)]))
    return out


def _golden_kin(p, ctx) -> tuple[list[str], np.ndarray]:
    """hopper_gq at random consistent states over the nut's travel and the wider range where the
    loops close, the edges of both, states whose dependents are off the constraints (the
    Baumgarte terms), and q10 outside the valid range (the flag)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import kinematics as K

    rng = np.random.default_rng(7)
    kine, rtoe = p.kine, p.contact.radius
    lo, hi = ctx.q10_lo, ctx.q10_hi
    qmin, qmax = _num(kine.q10_min), _num(kine.q10_max)
    edges = [qmin, qmax, _num(K.q10_fold(kine)), _num(K.q10_stretch(kine)), lo + 1e-3, hi - 1e-3,
             0.5 * (lo + hi)]
    bad = [lo - 1e-3, hi + 1e-3, lo - 0.05, hi + 0.05]
    q10 = np.concatenate([rng.uniform(qmin, qmax, 180), rng.uniform(lo + 1e-3, hi - 1e-3, 40), edges, bad])
    n = q10.size
    Q = np.zeros((n, 10))
    QD = np.zeros((n, 10))
    Q[:, 0] = rng.uniform(-1.0, 1.0, n)  # m, thesis q1 (the contact's x)
    Q[:, 1] = rng.uniform(-0.2, 0.2, n)  # thesis q2
    Q[:, 3] = rng.uniform(-0.8, 0.8, n)  # rad, foot angle q4
    Q[:, 4] = rng.uniform(-0.2, 0.8, n)  # rad, ankle q5
    Q[:, 9] = q10
    QD[:, [0, 1]] = rng.uniform(-2.0, 2.0, (n, 2))
    QD[:, [3, 4]] = rng.uniform(-5.0, 5.0, (n, 2))
    QD[:, 9] = rng.uniform(-0.5, 0.5, n)  # m/s
    f = jax.jit(jax.vmap(lambda q, qd: K.hopper_gq_checked(q, qd, kine, rtoe)))
    qn, qdn, _, _, _ = f(jnp.asarray(_f32(Q)), jnp.asarray(_f32(QD)))
    Q, QD = np.array(qn), np.array(qdn)  # consistent states (writable copies)
    dep = [2, 5, 6, 7, 8]
    off = rng.random(n) < 0.25  # a quarter off the constraints: the Baumgarte terms
    Q[np.ix_(off, dep)] += 1e-3 * rng.standard_normal((off.sum(), len(dep)))
    QD[np.ix_(off, dep)] += 1e-2 * rng.standard_normal((off.sum(), len(dep)))
    Q, QD = _f32(Q), _f32(QD)
    qn, qdn, G, gs, valid = (np.asarray(a) for a in f(jnp.asarray(Q), jnp.asarray(QD)))
    cols = ([f"q{i}" for i in range(10)] + [f"qd{i}" for i in range(10)] + ["valid"]
            + [f"qn{i}" for i in range(10)] + [f"qdn{i}" for i in range(10)]
            + [f"G{i}_{j}" for i in range(10) for j in range(5)] + [f"g{i}" for i in range(10)])
    data = np.column_stack([Q, QD, valid.astype(float), qn, qdn, G.reshape(n, 50), gs])
    return cols, data


def _tree_export(p) -> tuple[list[Constant], dict]:
    """The controller's model (skippy_jax.skippy.model.skippy_tree_model of
    skippy.control.controller_params: the tree the balance law and the IMU calibration use) for
    skippy_calib.c: per body (in MuJoCo's order, the world left out) its parent, offset (x, z) and
    rotation in the parent, CoM (x, z) and mass, and its one joint: a hinge's sense about -y (+-1)
    or 0 for a slide, with the slide's axis (x, z). Raises unless every body has one joint at its
    origin (the structure skippy_calib.c composes)."""
    import mujoco

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy.model import skippy_tree_model

    pc = SC.controller_params(p)
    m = skippy_tree_model(pc)
    nb = m.nbody - 1
    jb = np.asarray(m.jnt_bodyid)
    if m.njnt != nb or not np.array_equal(jb, np.arange(1, nb + 1)) or np.any(np.asarray(m.jnt_pos) != 0.0):
        raise ParamError(f"{p.source}: the controller's tree is not one joint per body at the body's origin: "
                         "skippy_calib.c cannot compose it")
    if np.any(np.asarray(m.dof_armature) != 0.0):
        raise ParamError(f"{p.source}: the controller's tree has joint armature: skippy_law.c leaves it out")
    hinge = np.asarray(m.jnt_type) == mujoco.mjtJoint.mjJNT_HINGE
    src = "skippy_jax.skippy.model.skippy_tree_model(skippy.control.controller_params(model))"
    quat = np.asarray(m.body_quat)[1:]
    arr = {
        "SKIPPY_TREE_PARENT": ([float(x) for x in m.body_parentid[1:]], "", "each body's parent (0: the world; bodies 1..N)"),
        "SKIPPY_TREE_POS": ([float(x) for r in m.body_pos[1:] for x in (r[0], r[2])], "m", "each body's offset (x, z) in its parent"),
        "SKIPPY_TREE_ROT": ([float(x) for x in -2.0 * np.arctan2(quat[:, 2], quat[:, 0])], "rad",
                            "each body's rotation in its parent, CCW in x-z (about -y)"),
        "SKIPPY_TREE_IPOS": ([float(x) for r in m.body_ipos[1:] for x in (r[0], r[2])], "m", "each body's CoM (x, z) in its frame"),
        "SKIPPY_TREE_MASS": ([float(x) for x in m.body_mass[1:]], "kg", "each body's mass (the controller's model)"),
        "SKIPPY_TREE_INERTIA": ([float(x) for x in m.body_inertia[1:, 1]], "kg m^2",
                                "each body's moment of inertia about its CoM (y: the plane's normal)"),
        "SKIPPY_TREE_HINGE": ([float(-a[1]) if h else 0.0 for a, h in zip(m.jnt_axis, hinge)], "",
                              "each body's joint: a hinge's sense about -y (+-1), 0: a slide"),
        "SKIPPY_TREE_AXIS": ([float(x) if not h else 0.0 for a, h in zip(m.jnt_axis, hinge) for x in (a[0], a[2])], "",
                             "a slide's axis (x, z) in its body (0 for hinges)"),
    }
    arrays = {k: {"value": v, "unit": u, "source": src, "doc": d} for k, (v, u, d) in arr.items()}
    consts = [Constant("SKIPPY_TREE_NBODY", nb, "", src, "bodies of the controller's tree (the world left out)"),
              Constant("SKIPPY_TREE_RTOE", _num(pc.contact.radius), "m",
                       "skippy.control.controller_params: max(contact.radius, R_MIN)",
                       "the toe circle's radius in the controller's model (the foot's frame at its centre)")]
    return consts, arrays


# the main springs' stiffness table of skippy_ff.c: SPRING_K_N samples over [SPRING_K_LO, SPRING_K_HI] L_R
# (past them the firmware holds the end value). 257 samples over 0.3-1.1 L_R interpolate Table 7.2's
# spring to 1.0e-3 (relative, measured; 129: 3.9e-3; over the spring's whole valid range, 0-1.16 L_R,
# the stiffness spans 3e4-4e8 N/m and no table of this size holds it); the export measures the
# error of the design's own table (SKIPPY_CTRL_SPRING_K_TABLE_ERR) and test_golden.c's tolerance follows it
SPRING_K_N = 257
SPRING_K_LO, SPRING_K_HI = 0.3, 1.1


def _spring_ff_export(p, ctx) -> tuple[list[Constant], dict]:
    """The series-elastic feed-forward's constants and the main springs' stiffness table for
    skippy_ff.c (skippy.control.spring_feedforward, BalanceConfig.spring_ff_*)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.physics import springs as sp
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import plant as SP

    bc = ctx.cfg.balance
    spring = SP.main_spring(p)
    LR = _num(spring.L_R)
    lo, hi = SPRING_K_LO * LR, SPRING_K_HI * LR
    k_of = jax.jit(jax.vmap(lambda L: sp.stiffness(spring, L)))
    Lg = np.linspace(lo, hi, SPRING_K_N)
    kg = _f32(np.asarray(k_of(jnp.asarray(Lg))))
    Lf = np.linspace(lo, hi, 16 * (SPRING_K_N - 1) + 1)
    kf = np.asarray(k_of(jnp.asarray(Lf)))
    err = float(np.max(np.abs(np.interp(Lf, Lg, kg) - kf) / np.abs(kf)))
    h = bc.control_dt
    # the controller's hold: its age is the float64 sum of h per active period since the (re)start
    age, n_hold = 0.0, 0
    while age < bc.spring_ff_start:
        age, n_hold = age + h, n_hold + 1
    src = "skippy_jax.skippy.control.spring_feedforward (BalanceConfig.spring_ff_*)"
    on = int(bool(bc.spring_feedforward) and bool(np.asarray(p.springs.main_enabled)))
    C = [Constant("SKIPPY_CTRL_SPRING_FF", on, "", src,
                  "1: the series-elastic feed-forward is on (the main springs enabled and BalanceConfig.spring_feedforward)"),
         Constant("SKIPPY_CTRL_SPRING_FF_T", bc.spring_ff_T, "s", src, "the law's nut force low-pass time constant"),
         Constant("SKIPPY_CTRL_SPRING_FF_ALPHA", h / (bc.spring_ff_T + h), "", src,
                  "the low-pass's step: F += alpha (F_law - F), alpha = h / (T + h)"),
         Constant("SKIPPY_CTRL_SPRING_FF_N_HOLD", n_hold, "periods", src,
                  f"no feed-forward (the force followed unfiltered) for this many periods after a (re)start "
                  f"(spring_ff_start = {bc.spring_ff_start:g} s)"),
         Constant("SKIPPY_CTRL_SPRING_K_LO", lo, "m", "skippy_jax.app.export.SPRING_K_LO x springs.main_L_R",
                  "the stiffness table's first length"),
         Constant("SKIPPY_CTRL_SPRING_K_HI", hi, "m", "skippy_jax.app.export.SPRING_K_HI x springs.main_L_R",
                  "the stiffness table's last length"),
         Constant("SKIPPY_CTRL_SPRING_K_TABLE_ERR", err, "", "measured at export: 16 points per table step",
                  "the table's largest relative interpolation error against skippy_jax.physics.springs.stiffness")]
    arrays = {"SKIPPY_CTRL_SPRING_K": {"value": [float(x) for x in kg], "unit": "N/m",
                                       "source": "skippy_jax.physics.springs.stiffness(skippy.plant.main_spring(model))",
                                       "doc": f"the main springs' stiffness at {SPRING_K_N} lengths from SPRING_K_LO to SPRING_K_HI"}}
    ctx.spring = (spring, lo, hi)
    return C, arrays


def _balance_export(p, ctx) -> list[Constant]:
    """skippy_balance.c's constants: the hop's balance controller (ctx.cfg.balance, i.e.
    HopConfig.from_params(model).balance). Raises for an option skippy_balance.c does not implement."""
    from skippy_jax.physics import motor as M
    from skippy_jax.signals import filters as F
    from skippy_jax.skippy import control as SC

    bc = ctx.cfg.balance
    want = {"latency_on": "torso", "q10_source": "hip", "observer": True, "observer_aligned": True, "ankle_rate": True}
    bad = {k: getattr(bc, k) for k, v in want.items() if getattr(bc, k) != v}
    if bad or bc.imu_predict not in ("none", "momentum"):
        raise ParamError(f"{p.source}: the hop's balance controller has options skippy_balance.c does not implement: "
                         f"{bad or {'imu_predict': bc.imu_predict}} (it implements {want}, imu_predict none or momentum)")
    n = SC._n_delay(bc)
    h = bc.control_dt
    src = "skippy_jax.skippy.control.balance_controller (skippy.hop.HopConfig.from_params(model).balance)"
    fmax = 0.0
    if bool(np.asarray(p.springs.main_enabled)):  # the restart's force bound with the main springs
        fmax = 0.9 * _num(M.screw_gear(p.motor.lead)) * _num(p.motor.efficiency) * _num(p.motor.kt) * _num(p.motor.current_limit)
    a = float(np.exp(-h / bc.observer_T))
    age, n_obs = 0.0, 0  # the observer's hold in periods: the controller's age is the float64 sum of h
    while age < bc.observer_delay:
        age, n_obs = age + h, n_obs + 1
    return [Constant("SKIPPY_CTRL_BAL_DELAY_N", n, "periods", src, f"the IMU's latency {bc.imu_latency:g} s in controller periods"),
            Constant("SKIPPY_CTRL_BAL_TAU", n * h, "s", src, "the latency the delay line applies"),
            Constant("SKIPPY_CTRL_BAL_PREDICT", int(bc.imu_predict == "momentum"), "", src,
                     "1: the foot's angle and rate carried over the latency by the angular momentum (imu_predict)"),
            Constant("SKIPPY_CTRL_BAL_PREDICT_AFTER", bc.imu_predict_after, "s", src, "the prediction ramps in after this long"),
            Constant("SKIPPY_CTRL_BAL_PREDICT_RAMP", bc.imu_predict_ramp, "s", src, "over this long"),
            Constant("SKIPPY_CTRL_BAL_OBS_A", a, "", "skippy_jax.signals.filters.low_pass_coefficients(control_dt, observer_T, 'zoh')",
                     "the CoM observer's low-pass: y = A y + B x_prev"),
            Constant("SKIPPY_CTRL_BAL_OBS_B", float(-np.expm1(-h / bc.observer_T)), "",
                     "skippy_jax.signals.filters.low_pass_coefficients(control_dt, observer_T, 'zoh')", "1 - A"),
            Constant("SKIPPY_CTRL_BAL_OBS_DELAY", bc.observer_delay, "s", src,
                     "the CoM observer held this long after each (re)start"),
            Constant("SKIPPY_CTRL_BAL_OBS_N", n_obs, "periods", src,
                     "the CoM observer held for this many periods after each (re)start (OBS_DELAY)"),
            Constant("SKIPPY_CTRL_BAL_RESTART_FMAX", fmax, "N", src,
                     "the restart's bumpless force bound, 0.9 G eta kt I_max with the main springs (0: none)")]


def _golden_balance(p, ctx):
    """balance_controller's init (settled, a 4 mm CoM offset) and update (the hop's config) on
    scripted sensors around the balanced standing state: sines on the foot, ankle, hip and nut, a
    50-period flight (inactive) and the landing's restart at period 500, 1200 periods: the IMU delay
    line, the time-aligned law and the observer, the prediction ramping in, the integrator and its
    restart, the spring feed-forward."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy.kinematics import hopper_gq_checked
    from skippy_jax.skippy.model import balanced_q

    pc = SC.controller_params(p)
    tree = SC.build_controller_tree(p)
    mx = SC.apply_controller_params(tree, p)
    ctrl = SC.balance_controller(tree, ctx.cfg.balance)
    n, h = 1200, ctx.cfg.balance.control_dt
    t = np.arange(n) * h
    q10r, q5r = 0.048, 0.2
    qb = np.asarray(balanced_q(mx, pc.kine, jnp.asarray(q10r), jnp.asarray(q5r), pc.contact.radius))
    qb = np.asarray(hopper_gq_checked(jnp.asarray(qb), jnp.zeros(10), pc.kine, pc.contact.radius)[0])
    w = 2 * np.pi * np.array([1.3, 2.1, 1.7, 0.9])
    amp = np.array([0.01, 0.005, 0.01, 0.003])
    base = np.array([qb[3], q5r, qb[5] + qb[6], q10r])
    pos = base + amp * np.sin(np.outer(t, w))
    vel = amp * w * np.cos(np.outer(t, w))
    sl = 0.9 * _num(p.springs.main_L_R) + 1e-3 * np.sin(2 * np.pi * 1.1 * t)  # the main springs' length (m)
    ins = _f32(np.column_stack([pos[:, 0], pos[:, 1], pos[:, 2], vel[:, 0], vel[:, 1], vel[:, 2], pos[:, 3], vel[:, 3],
                                1.01 * vel[:, 3], sl, q10r + 0.002 * np.sin(2 * np.pi * 0.5 * t), np.full(n, 0.004)]))
    active = np.ones(n)
    active[450:500] = 0.0
    restart = np.zeros(n)
    restart[500] = 1.0
    springs = bool(np.asarray(p.springs.main_enabled))
    z = jnp.zeros((), jnp.float64)

    def meas(r):
        return SC.Measurement(q4=r[0], q5=r[1], q10=r[6], q67=r[2], q4d=r[3], q5d=r[4], q67d=r[5], q10d=r[7],
                              q10_hip=r[6], q10d_hip=r[7], nut=r[6], nutd=r[8], toe_z=z,
                              spring_length=r[9] if springs else None)

    def run(X, act, rst):
        s0 = ctrl.init(p, meas(X[0]), X[0, 10], mx=mx, settled=True, cx_offset=X[0, 11])

        def period(s, x):
            r, a, b = x
            s, st = ctrl.update(s, p, meas(r), r[10], cx_offset=r[11], active=a > 0.5, restart=b > 0.5, mx=mx)
            return s, jnp.stack([st.w_cmd, st.cxo, st.out.force, jnp.where(jnp.isfinite(st.out.qdd), st.out.qdd, 0.0),
                                 st.out.valid.astype(jnp.float64)])

        return jax.lax.scan(period, s0, (X, act, rst))[1]

    out = np.asarray(jax.jit(run)(jnp.asarray(ins, jnp.float64), jnp.asarray(active), jnp.asarray(restart)))
    cols = ["q4", "q5", "q67", "q4d", "q5d", "q67d", "q10_hip", "q10d_hip", "nutd", "spring_length", "u", "cx_offset",
            "active", "restart", "w_cmd", "cxo", "force", "qdd", "valid"]
    return cols, np.column_stack([ins, active, restart, out])


def _golden_spring_ff(p, ctx):
    """skippy_spring_ff_step against skippy.control.spring_feedforward (the balance controller's
    own step, in a lax.scan with the controller's age update), on scripted signals: 1.2 s of a
    law force ~ 400 N with a 3 Hz swing, a step and 1 kHz noise (Table 3.3's encoder noise makes
    it chatter), the springs' length swinging over 0.55-1.0 L_R, a 50 ms flight (inactive) and a
    landing's restart; and skippy_spring_stiffness against physics.springs.stiffness at random
    lengths over the table's range."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.physics import springs as sp
    from skippy_jax.skippy import control as SC

    spring, lo, hi = ctx.spring
    bc = ctx.cfg.balance
    h = bc.control_dt
    rng = np.random.default_rng(12)
    n = 1200
    t = np.arange(n) * h
    LR = _num(spring.L_R)
    F = _f32(400 + 80 * np.sin(2 * np.pi * 3 * t) + 150 * (t >= 0.3) + 10 * rng.standard_normal(n))
    L = _f32(LR * (0.775 + 0.225 * np.sin(2 * np.pi * 1.1 * t)))
    active = ((t < 0.6) | (t >= 0.65)).astype(float)
    restart = (np.abs(t - 0.65) < h / 2).astype(float)
    # the stiffness check at random lengths (including the table's ends)
    Lk = _f32(np.concatenate([[lo, hi], rng.uniform(lo, hi, n - 2)]))
    cfg = dataclasses.replace(bc, spring_feedforward=True)
    f64 = lambda x: jnp.asarray(np.asarray(x, float), jnp.float64)  # noqa: E731

    @jax.jit
    def run(F, L, active, restart, Lk):
        def period(c, x):
            F_prev, age = c
            Fl, Ll, a, r = x
            Fn, dw = SC.spring_feedforward(p, cfg, F_prev, age, Fl, Ll, r > 0.5, a > 0.5)
            return (Fn, jnp.where(a > 0.5, age + h, 0.0)), (Fn, dw)

        _, (Fs, dws) = jax.lax.scan(period, (F[0], jnp.zeros((), jnp.float64)), (F, L, active, restart))
        return Fs, dws, jax.vmap(lambda x: sp.stiffness(spring, x))(Lk)

    Fs, dws, ks = (np.asarray(x) for x in run(*map(f64, (F, L, active, restart, Lk))))
    cols = ["F_law", "L", "active", "restart", "L_k", "F", "dw", "k"]
    return cols, np.column_stack([F, L, active, restart, Lk, Fs, dws, ks])


def _standing_states(p, ctx, rng, n):
    """The golden rows' standing states: n draws of q10 over the nut's travel 5 mm inside the
    loops' range and of the ankle over 0.05-0.35 rad (float32), the controller's model there
    (controller params, tree, tree with the values applied) and the balanced foot angle at each
    (:func:`skippy_jax.skippy.model.balanced_q`). Returns (q10, q5, q4b, pc, tree, mx)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy.model import balanced_q

    lo, hi = ctx.q10_lo, ctx.q10_hi
    q10 = _f32(rng.uniform(max(lo + 5e-3, _num(p.kine.q10_min)), min(hi - 5e-3, _num(p.kine.q10_max)), n))
    q5 = _f32(rng.uniform(0.05, 0.35, n))
    pc = SC.controller_params(p)
    tree = SC.build_controller_tree(p)
    mx = SC.apply_controller_params(tree, p)
    q4b = np.asarray(jax.jit(jax.vmap(lambda a, b: balanced_q(mx, pc.kine, b, a, pc.contact.radius)[3]))(
        jnp.asarray(q5), jnp.asarray(q10)))
    return q10, q5, q4b, pc, tree, mx


def _golden_imu_calibration(p, ctx):
    """skippy_imu_calibration against HopConfig.imu_calibration's own route
    (skippy.hop.settled_imu_correction: Newton on the settled CoM observer's fixed point of the
    balance law, float64), and the tree's CoM (skippy_tree_com) against physics.planar.tree_com,
    at standing readings: the ankle and the nut over their standing ranges, the reading up to
    +-60 mrad (3.4x the thesis's IMU offset) from the balanced foot angle."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy.kinematics import hopper_gq_checked
    from skippy_jax.skippy.model import tree_com

    rng = np.random.default_rng(11)
    n = 120
    q10, q5, q4b, pc, tree, mx = _standing_states(p, ctx, rng, n)
    ctrl = SC.balance_controller(tree, SC.BalanceConfig(imu_latency=0.0, observer=True))
    rtoe = pc.contact.radius
    q4r = _f32(q4b + rng.uniform(-0.06, 0.06, n))
    z = jnp.zeros((), jnp.float64)

    def one(q4, a, b):
        seen = SC.Measurement(q4=q4, q5=a, q10=b, q67=z, q4d=z, q5d=z, q67d=z, q10d=z, q10_hip=b, q10d_hip=z,
                              nut=b, nutd=z, toe_z=z)
        dq = H.settled_imu_correction(ctrl, pc, seen, b, mx)
        q = jnp.zeros(10, jnp.float64).at[4].set(a).at[9].set(b)
        q = hopper_gq_checked(q, jnp.zeros(10, jnp.float64), pc.kine, rtoe)[0]
        return dq, tree_com(mx, q)

    dq, com = (np.asarray(x) for x in jax.jit(jax.vmap(one))(jnp.asarray(q4r), jnp.asarray(q5), jnp.asarray(q10)))
    cols = ["q4_read", "q5", "q10", "dq4", "com_x", "com_y"]
    return cols, np.column_stack([q4r, q5, q10, dq, com])


def _golden_control_law(p, ctx):
    """skippy.control.control_law (the balance law of Sec. 7.4 as the controller calls it, with the
    ankle's measured rate) at random standing and balancing states: q4 +-0.15 rad around the
    balanced foot angle, q10 over the nut's travel 5 mm inside the loops' range, the ankle over
    its standing range, rates up to 1 rad/s and 0.1 m/s, inputs +-10 mm from q10, CoM biases
    +-5 mm."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import control as SC

    rng = np.random.default_rng(12)
    n = 300
    q10, q5, q4b, pc, tree, mx = _standing_states(p, ctx, rng, n)
    q4 = _f32(q4b + rng.uniform(-0.15, 0.15, n))
    q4d, q10d, q5d = _f32(rng.uniform(-1.0, 1.0, n)), _f32(rng.uniform(-0.1, 0.1, n)), _f32(rng.uniform(-1.0, 1.0, n))
    u = _f32(q10 + rng.uniform(-0.01, 0.01, n))
    bias = _f32(rng.uniform(-0.005, 0.005, n))

    def one(a4, a10, a5, d4, d10, d5, uu, bb):
        return SC.control_law(tree, pc, jnp.stack([a4, a10]), jnp.stack([d4, d10]), a5, uu, cx_bias=bb, q5d=d5, mx=mx)

    o = jax.jit(jax.vmap(one))(*(jnp.asarray(x) for x in (q4, q10, q5, q4d, q10d, q5d, u, bias)))
    cols = ["q4", "q10", "q5", "q4d", "q10d", "q5d", "u", "cx_bias",
            "force", "qdd", "L", "Ld", "Ldd", "Lddd", "cx", "D", "Tc", "valid"]
    outs = [np.asarray(getattr(o, k), np.float64) for k in ("force", "qdd", "L", "Ld", "Ldd", "Lddd", "cx", "D", "Tc", "valid")]
    return cols, np.column_stack([q4, q10, q5, q4d, q10d, q5d, u, bias] + outs)


def _golden_hop_voltage(p, ctx):
    import jax.numpy as jnp

    from skippy_jax.skippy import hop as H

    prof = p.hop.profile_main_springs if bool(p.springs.main_enabled) else p.hop.profile
    prof = _f32(np.asarray(prof))
    # the firmware's t_push is float32: evaluate with it, or the edge sample s = float32(t_push)
    # would fall on different sides of the push's end in the two
    tp = float(_f32(_num(p.hop.t_push)))
    K = prof.size
    t32 = np.float32(tp)
    edges = [0.0, -1e-6, 1e-6, tp, float(np.nextafter(t32, np.float32(0))), float(np.nextafter(t32, np.float32(1)))]
    s = np.concatenate([np.linspace(-0.02, tp + 0.02, 361), edges, np.arange(K) * tp / (K - 1)])
    s = _f32(s)
    v = np.asarray(H.profile_voltage(jnp.asarray(prof), tp, jnp.asarray(s)))
    return ["t", "V"], np.column_stack([s, v])


def hop_phase_reference(cfg, q_ref, a1, a2, toe_z, toe_z_max, q5, q5d, q10_hip, u_cmd, cx=None):
    """The hop's phase machine as :func:`skippy_jax.skippy.hop.skippy_loop` runs it
    (:func:`~skippy_jax.skippy.hop.phase_step` then :func:`~skippy_jax.skippy.hop.phase_after_period`
    each control period, the loop's own functions, jitted in one ``lax.scan``), one row per
    control period k, on given measured signals (arrays (N,)): ``toe_z`` the toe height at the
    period's start and ``toe_z_max`` its highest point over the period, the ankle angle and rate,
    the hip's q10, the command, ``cx`` the balance law's CoM offset from the toe of the previous
    period (default 0). Returns a dict of numpy arrays: phase, active, restart, servo_on, landing,
    placing, u (m), nut_speed (m/s, 0 outside the landing phase and the foot placement),
    push_time (s)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import hop as H

    if cfg.reengage != "touchdown":
        raise ValueError("hop_phase_reference follows reengage = 'touchdown' (the CLI's default)")
    h = cfg.balance.control_dt
    f64 = lambda x: jnp.asarray(np.asarray(x, float), jnp.float64)  # noqa: E731
    cx = np.zeros(len(toe_z)) if cx is None else cx
    xs = tuple(map(f64, (np.arange(len(toe_z)) * h, toe_z, toe_z_max, q5, q5d, q10_hip, u_cmd, cx)))
    ky, kd, qr = f64(cfg.yield_gain), f64(cfg.yield_damping), f64(q_ref)
    kf, cxf = f64(cfg.flight_gain), f64(cfg.flight_cx)

    @jax.jit
    def run(xs):
        f, z = jnp.zeros((), bool), jnp.zeros((), jnp.float64)
        ps0 = H.PhaseState(flying=f, on=f, t_on=z, q_on=qr, landed=f, t_td=z, q5_s=xs[3][0])

        def period(ps, x):
            t, tz, tmax, a, ad, q10, uk, c = x
            ps, out = H.phase_step(cfg, ps, t, tz, a, ad, q10, uk, qr, a1, a2, ky, kd, c, kf, cxf)
            return H.phase_after_period(cfg, ps, out, tmax), out

        return jax.lax.scan(period, ps0, xs)[1]

    out = run(xs)
    land, placing = np.asarray(out.land), np.asarray(out.placing)
    return {"phase": np.asarray(out.phase, float), "active": np.asarray(out.active, float),
            "restart": np.asarray(out.start, float), "servo_on": np.asarray(out.servo_on, float),
            "landing": land.astype(float), "placing": placing.astype(float), "u": np.asarray(out.u),
            "nut_speed": np.where(land | placing, np.asarray(out.nut_speed), 0.0),
            "push_time": np.asarray(xs[0]) - cfg.t_balance}


def _hop_inputs(ctx, q_ref):
    """A scripted hop's measured signals: standing, the push, a 1 m/s ballistic toe flight, a
    touchdown, a 3 mm bounce during the landing phase, standing again."""
    cfg = ctx.cfg
    h = cfg.balance.control_dt
    N = int(round(cfg.t_total / h))
    t = np.arange(N) * h
    t_lift = cfg.t_balance + cfg.t_push + 0.005

    def z_of(tt):
        s = tt - t_lift
        z = np.where(s > 0, 1.0 * s - 0.5 * 9.81 * s * s, 0.0)
        t_land = 2 * 1.0 / 9.81
        t_b2 = t_lift + t_land + 0.06  # the bounce, within the landing phase
        bounce = np.where((tt > t_b2) & (tt < t_b2 + 0.03), 3e-3 * np.sin(np.pi * (tt - t_b2) / 0.03), 0.0)
        return np.maximum(z, 0.0) + bounce

    fine = t[:, None] + np.linspace(0.0, h, 6)[None, :-1]  # the period's substeps
    toe_z = _f32(z_of(t))
    toe_max = _f32(z_of(fine).max(axis=1))
    toe_max_prev = np.concatenate([[0.0], toe_max[:-1]])
    q5 = 0.19 + 0.05 * np.sin(2 * np.pi * 2.0 * t) + 0.3 * np.exp(-np.maximum(t - t_lift - 0.2, 0) / 0.05) * (t > t_lift + 0.2)
    q5d = np.gradient(q5, h)
    q10 = 0.048 + 0.02 * np.sin(2 * np.pi * 0.7 * t)
    u = np.full(N, q_ref)
    cx = -0.01 + 0.03 * np.sin(2 * np.pi * 3.0 * t)  # m: the law's CoM offset (the flight's input)
    return [_f32(a) for a in (toe_z, toe_max, toe_max_prev, q5, q5d, q10, u, cx)]


def _golden_hop_phase(p, ctx):
    q_ref = float(_f32(_num(p.hop.q10_ref)))  # the firmware's float32 q10_ref
    toe_z, toe_max, toe_max_prev, q5, q5d, q10, u, cx = _hop_inputs(ctx, q_ref)
    r = hop_phase_reference(ctx.cfg, q_ref, ctx.a1, ctx.a2, toe_z, toe_max, q5, q5d, q10, u, cx)
    cols = ["toe_z", "toe_z_max_prev", "q5", "q5d", "q10_hip", "u_cmd", "phase", "active", "restart",
            "servo_on", "landing", "u", "nut_speed", "push_time", "cx", "placing"]
    data = np.column_stack([toe_z, toe_max_prev, q5, q5d, q10, u] + [r[k] for k in cols[6:14]] + [cx, r["placing"]])
    return cols, data


def _golden_dp_control(ctx):
    """dp.control.control_law (the model's own controller, lambda23 as dp.loop passes it) at
    random states around upright, commands and CoM offsets."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.dp.control import control_law
    from skippy_jax.dp.model import apply_params

    rng = np.random.default_rng(11)
    n = 300
    Y = _f32(np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.8, 0.8, n)]))
    YD = _f32(rng.uniform(-2.0, 2.0, (n, 2)))
    U = _f32(rng.uniform(-0.5, 0.5, n))
    B = _f32(np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-0.01, 0.01, n)))
    dp = ctx.dp
    mx = apply_params(dp.tree, dp.pc)
    f = jax.jit(jax.vmap(lambda y, yd, u, b: control_law(dp.tree, dp.pc, y, yd, u, ctx.Ts, contact=dp.contact,
                                                         mx=mx, lam23=ctx.l23, cx_offset=b)))
    o = f(jnp.asarray(Y), jnp.asarray(YD), jnp.asarray(U), jnp.asarray(B))
    cols = ["q1", "q2", "q1d", "q2d", "u", "cx_offset", "tau", "qdd", "L", "Ld", "Ldd", "D", "Tc"]
    data = np.column_stack([Y, YD, U, B] + [np.asarray(getattr(o, k)) for k in ("tau", "qdd", "L", "Ld", "Ldd", "D", "Tc")])
    return cols, data


def _write_csv(path: Path, cols: list[str], data: np.ndarray, n_inputs: int):
    lines = [",".join(cols)]
    for row in data:
        ins = [str(np.float32(x)) for x in row[:n_inputs]]
        outs = [repr(float(x)) for x in row[n_inputs:]]
        lines.append(",".join(ins + outs))
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _comment(*parts) -> str:
    s = "; ".join(x for x in parts if x)
    return s.replace("*/", "* /").replace("\n", " ")


def _literal(c: Constant) -> str:
    if isinstance(c.value, (bool, int, np.integer)) and not isinstance(c.value, float):
        return str(int(c.value))
    if not math.isfinite(float(np.float32(c.value))):
        raise ParamError(f"{c.name} = {c.value!r} {c.unit} ({c.source}) is not finite in float32: "
                         f"this design cannot be exported")
    return c_float(c.value)


def header_text(p, consts, arrays, sha, version, options) -> str:
    L = [f"/* skippy_design.h: {p.machine} ({p.kind}) for the firmware, written by `skippy export`",
         f" * (skippy_jax {version}) from {_comment(p.source)}",
         f" * model sha256 {sha}",
         " *",
         " * Every number is a float32 literal with the shortest digits that round-trip (strtof gives",
         " * float32 of the simulator's float64 value); skippy_design.json holds the float64 values.",
         " * Integers (options, counts) are int literals. Units and sources in each comment.",
         " * SKIPPY_<SECTION>_<KEY>: the model's values; SKIPPY_CTRL_*: derived controller constants.",
         " */",
         "#ifndef SKIPPY_DESIGN_H", "#define SKIPPY_DESIGN_H", "",
         f'#define SKIPPY_MACHINE "{p.machine}"',
         f'#define SKIPPY_KIND "{p.kind}"',
         f"#define SKIPPY_KIND_{p.kind.upper()} 1",
         f'#define SKIPPY_MODEL_SHA256 "{sha}"',
         f'#define SKIPPY_JAX_VERSION "{version}"']
    for k, v in options.items():
        L.append(f"/* option {k} = {v!r} (a string, not exported as a number) */")
    last = None
    for c in consts:
        sec = c.name.split("_")[1]
        if sec != last:
            L += ["", f"/* ---- {sec.lower()}{' (derived)' if sec == 'CTRL' else ''} ---- */"]
            last = sec
        L.append(f"#define {c.name} {_literal(c)} /* {_comment(c.unit, c.doc, c.source)} */")
    L += ["", "/* ---- arrays ---- */"]
    for name, a in arrays.items():
        vals = ", ".join(c_float(x) for x in a["value"])
        L.append(f"/* {_comment(a['unit'], a['doc'], a['source'])} */")
        L.append(f"#define {name}_LEN {len(a['value'])}")
        L.append(f"static const float {name}[{name}_LEN] = {{{vals}}};")
    L += ["", "#endif /* SKIPPY_DESIGN_H */", ""]
    return "\n".join(L)


def makefile_text(sources: list[str]) -> str:
    src = " ".join(f"src/{s}.c" for s in sources)
    return f"""# Written by `skippy export`: `make test` builds test_golden with the firmware's flags and runs it
# against the golden vectors of skippy_jax (golden/*.csv). Use the sources with -Iinclude.
CC = cc
CFLAGS = -std=c99 -Wall -Wextra -Werror -pedantic -O2
SRC = {src}

test: test_golden
\t./test_golden

test_golden: test_golden.c $(SRC) include/*.h
\t$(CC) $(CFLAGS) -Iinclude -o $@ test_golden.c $(SRC) -lm

clean:
\trm -f test_golden

.PHONY: test clean
"""


def export(model, out, overrides: dict | None = None) -> dict:
    """Write the firmware export of ``model`` (a path or shipped name; ``overrides`` dotted keys)
    to the directory ``out``; returns the JSON document. Raises ``ParamError`` for bad input
    before anything is written."""
    import jax

    import skippy_jax

    overrides = dict(overrides or {})
    p, raw, text, schema, values, file_keys = _load(model, overrides)
    out = _check_out(out)
    if not jax.config.jax_enable_x64:
        raise ParamError("skippy export needs float64 for its golden vectors: enable jax_enable_x64 "
                         "(the skippy CLI does)")
    sha = hashlib.sha256(text).hexdigest()
    version = skippy_jax.__version__
    consts, arrays, options = _model_constants(p, schema, values, file_keys, f"model file {Path(p.source).name}",
                                              overrides)
    order = {}
    for c in consts:  # one block per section, in the order the sections first appear
        order.setdefault(c.name.split("_")[1], len(order))
    consts = sorted(consts, key=lambda c: order[c.name.split("_")[1]])
    derived, ctx = design_constants(p)
    consts = consts + derived
    if p.kind == "skippy2d":
        tc, ta = _tree_export(p)
        fc, fa = _spring_ff_export(p, ctx)
        consts, arrays = consts + tc + fc + _balance_export(p, ctx), {**arrays, **ta, **fa}
    names = [c.name for c in consts] + list(arrays)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ParamError(f"{p.source}: the exported names {dup} collide")
    golden = {k: (v, 1) for k, v in _golden_filters(ctx).items()}
    if p.kind == "skippy2d":
        golden["hopper_gq"] = (_golden_kin(p, ctx), 20)
        golden["hop_voltage"] = (_golden_hop_voltage(p, ctx), 1)
        golden["hop_phase"] = (_golden_hop_phase(p, ctx), 6)
        golden["imu_calibration"] = (_golden_imu_calibration(p, ctx), 3)
        golden["spring_ff"] = (_golden_spring_ff(p, ctx), 5)
        golden["control_law"] = (_golden_control_law(p, ctx), 8)
        golden["balance"] = (_golden_balance(p, ctx), 14)
    else:
        golden["dp_control"] = (_golden_dp_control(ctx), 6)
    for name, ((cols, data), _) in golden.items():
        if not np.all(np.isfinite(data)):
            raise ParamError(f"{p.source}: the golden vectors of {name} are not finite for this design")
    sources = list(_COMMON_C) + list(_SKIPPY_C if p.kind == "skippy2d" else _DP_C)
    doc = {
        "constants": {c.name: {"value": c.value, "unit": c.unit, "source": c.source, "doc": c.doc} for c in consts},
        "arrays": arrays,
        "options": options,
        "model": {"machine": p.machine, "kind": p.kind, "source": p.source, "description": p.description,
                  "overrides": overrides},
        "model_sha256": sha,
        "skippy_jax": version,
        "golden": {name: {"file": f"golden/{name}.csv", "rows": int(data.shape[0]), "columns": cols,
                          "inputs": n_in} for name, ((cols, data), n_in) in golden.items()},
        "sources": [f"include/{s}.h" for s in sources] + [f"src/{s}.c" for s in sources],
    }
    header = header_text(p, consts, arrays, sha, version, options)

    created = []
    anc = out.parent
    while not anc.exists():
        created.append(anc)
        anc = anc.parent
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
        (tmp / "include").mkdir()
        (tmp / "src").mkdir()
        (tmp / "golden").mkdir()
        (tmp / "include" / "skippy_design.h").write_text(header)
        for s in sources:
            shutil.copyfile(FIRMWARE_DIR / f"{s}.h", tmp / "include" / f"{s}.h")
            shutil.copyfile(FIRMWARE_DIR / f"{s}.c", tmp / "src" / f"{s}.c")
        shutil.copyfile(FIRMWARE_DIR / "test_golden.c", tmp / "test_golden.c")
        (tmp / "Makefile").write_text(makefile_text(sources))
        for name, ((cols, data), n_in) in golden.items():
            _write_csv(tmp / "golden" / f"{name}.csv", cols, data, n_in)
        (tmp / _MARK).write_text(json.dumps(doc, indent=2) + "\n")
        os.chmod(tmp, 0o755)
        outdir.raise_if_interrupted()
        if out.exists():  # an earlier export (checked above): swap it out, then drop it
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.rename(out, old / "x")
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
        tmp = None
    except OSError as e:
        raise ParamError(f"--out {str(out)!r}: cannot write the export: {e}") from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            for d in created:
                try:
                    d.rmdir()
                except OSError:
                    pass
    return doc


def parse_header(text: str) -> dict[str, float | int | list[float]]:
    """The numbers of an exported ``skippy_design.h``: ``{NAME: float32 value (as a Python float)
    or int}`` for each ``#define`` of a number, and ``{NAME: [floats]}`` for each array (a reader
    for the tests and for tools that check a firmware build against its JSON)."""
    import re

    out: dict = {}
    for m in re.finditer(r"^#define (SKIPPY_\w+) \(?(-?[0-9][0-9.eE+-]*)(f?)\)?", text, re.M):
        name, num, f = m.groups()
        out[name] = float(np.float32(num)) if f else int(num)
    for m in re.finditer(r"^static const float (SKIPPY_\w+)\[\w+\] = \{([^}]*)\};", text, re.M):
        out[m.group(1)] = [float(np.float32(x.strip().strip("()").rstrip("f"))) for x in m.group(2).split(",")]
    return out
