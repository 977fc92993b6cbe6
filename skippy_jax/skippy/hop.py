"""Skippy's hop (thesis Sec. 7.4) as a phase machine inside one ``lax.scan``: the Skippy family's
one closed loop.

:func:`skippy_loop` is that loop (per 1 kHz period: :func:`skippy.control.measure`, the balance
controller's update, :func:`skippy.control.plant_com`, :func:`skippy.control.motor_substeps`) on
a schedule of phases (:class:`HopConfig`); :func:`hop_rollout` is the hop with its metrics, and
:func:`skippy.control.balance_rollout` is the same loop on the no-push schedule
(:meth:`HopConfig.balance_schedule`: balance at a command sequence ``u`` throughout).

The experiment: balance at the leg-angle command q10 = 0.048 m; switch the balance controller off
and apply a feed-forward voltage profile to the main motor (the push); 0 V in flight; switch the
controller back on, after a set time (the thesis: "a time interval determined experimentally")
or on detected touchdown; balanced again. Phases (``HopTrajectory.phase``):

====  ==========  ========================================================================
0     balance     t < t_balance: the balance controller of :mod:`skippy_jax.skippy.control`
1     push        t_balance <= t < t_balance + t_push: V(t) = the profile (traced)
2     off         0 V until the touchdown (or, timed, until the controller comes back on); with
                  ``flight_gain`` > 0 the foot placement drives the servo from the lift-off
                  to the touchdown (below)
4     landing     ``landing = "yield"``: from the touchdown for ``t_land``, the servo yields
                  the hip by the ankle's deflection (below), the controller still off
3     rebalance   the controller on again, the q10 command returning to q_ref
====  ==========  ========================================================================

Every switch is a ``jnp.where`` on traced flags (no Python control flow on traced values), so the
whole hop jits, vmaps over profiles and designs, and differentiates.

The profile. ``profile`` (K,) V: K samples spread uniformly over the push, sample i at
t_balance + i t_push / (K - 1), linearly interpolated at every 0.2 ms physics step; the design
variable (traced). The plant clips it to +-battery (a hard clip: zero gradient beyond it).

Switching the controller back on. ``reengage = "time"``: at t_balance + t_push + t_off;
``"touchdown"``: the first control period whose toe height falls below ``touch_height`` after the
toe has been above ``lift_height`` (a height test on the toe sphere; the plant's contact has no
force sensor). The acceleration integrator restarts bumplessly (the servo's first voltage supplies
the law's nut force, :func:`skippy.control.bumpless_velocity_command`), the CoM observer resumes
from its value before the push, and the q10 command returns from where the nut is at that moment
to q_ref along q_c(s) = q_ref + (q_on - q_ref) exp(-s / t_return), fed to the law as
u = q_c + alpha1 q_c' + alpha2 q_c'' (4.19 with the zeros at lambda2 = lambda3; causal: the
landing is not known in advance).

The landing phase (not in the thesis; ``HopConfig.landing``). The ankle leaf spring is the only
compliance between the toe and the body (rigid links), and it is nearly lossless (F_H = 1.32 %):
with the controller straight back on at the touchdown, it takes the impact (q5 from 0.08 to
0.61 rad) and returns it, and the toe leaves the ground again for ~0.25 s (7.7 cm) before the
robot settles; with the main springs the robot falls on the second landing. ``"yield"`` absorbs
the impact instead: for ``t_land`` after the touchdown the velocity servo commands the nut speed

    q10'_nut = -k_y (q5 - q5_s) - k_d q5'

(q5 the ankle encoder, q5_s its value while standing before the push), i.e. the hip folds while the
ankle is loaded beyond its standing deflection. In a one-mass picture (body m on the hip, the
ankle spring k below it) the body's height is z = h(q10) - x (x the spring's deflection), so
m z'' = k (x - x_s) with h' = -beta (x - x_s) gives e'' + beta e' + (k/m) e = 0 (e = x - x_s):
a damper of rate beta in series with the spring, the energy going into the motor. Then the
controller comes back on as above (bumpless, from where the hip is). Measured on the rigid hop
(DEFAULT_PROFILE, t_land = 0.2 s; highest toe point after the touchdown / fell):
k_y = 0: 2.0 cm; k_y = 0.05: 1.1 cm; 0.1 with k_d = 0.01 (the default until 2026-12-20): none
(-0.04 mm), the hip folding from 82 to 67 mm through the phase, re-balanced by 6 s with 16.2 V at
most (no saturation); k_y >= 0.3: falls (the hip folds onto its stop). The shipped landing is now
shorter and stiffer, t_land = 0.1 s at k_y = 0.2: a 3.7 mm toe lift on the nominal hop, but it
re-balances the softer ankle springs the 0.2 s landing lost, and with the IMU calibration
(:attr:`HopConfig.imu_calibration`) 182 of 200 hops under all the thesis's faults judged at 10 s
(164 at 6 s; with the IMU latency compensated, ``control.imu_latency_compensation``, 182-190 of
200 at 6 s: README, Robustness). Since 2026-12-21 (ninth session) t_land = 0.15 s with k_d = 0.02,
chosen by scoring landings under all the thesis's faults on common trials
(``experiments.robust_landing``): 198 and 195 of 200 on two sets of draws it did not see. Tried and dropped: the same yield
added to the controller's command with the controller on at the touchdown (every gain fell with
the main springs), and the controller switched off during a bounce (the rigid hop without the
landing phase then fell: the controller left on through the bounce catches it).

Foot placement in flight (not in the thesis; ``HopConfig.flight_gain``, ``flight_cx``). The
open-loop push turns small plant errors into large CoM offsets at the touchdown (a 2 % error of
the ankle spring's F25: +15-30 mm), and the re-balance after the landing only works inside a
window about 14 mm wide. From the lift-off to the first touchdown the servo therefore commands the
nut speed -flight_gain (cx - flight_cx), cx the balance law's CoM offset from the toe (its
kinematics on the IMU's attitude and the encoders, the previous period's), the motor-speed
command bounded so that the servo's voltage and the motor current stay inside 90 % of the battery
and the driver's limit (:func:`skippy.control.servo_speed_bound`). In flight the hip's motion
moves the toe relative to the CoM (the angular momentum is conserved), so the toe lands where the
aim says, whatever the take-off. Measured on the rigid hop (``python -m experiments.flight_grid``,
the ankle spring's F25 x0.90-1.10 on the plant and the controller): without it 2 of 9 re-balance
(x0.98, x1.00); with 40 1/s and -14.5 mm 8 of 9 (all but x0.90); gains 30-60 1/s give the
same, the aim decides (-13: 8 of 9, -16: 8 of 9, -19: 2-3 of 9). The shipped aim, -12.5 mm,
centres the nominal landing in the window against the IMU offset (README, Robustness). With the
main springs in series with the push rods no gain placed the foot (cx at the touchdown spread
3-85 mm for any gain up to 400 1/s): off there.

Metrics, smooth where gradients need them (DESIGN.md "Numerics": contact switches with a hard
``dist < 0`` test, so objectives must not hang on the instant of a contact event):

* ``v_takeoff`` (m/s): the CoM's vertical velocity at the fixed time t_balance + t_push +
  ``t_measure`` (a smooth function of the profile as long as no contact switches before it);
* ``apex_ballistic`` (m): ``v_takeoff^2 / (2 g)``, the CoM's rise after take-off for that velocity;
* ``apex_from_measure`` (m): z(t_m) + vz(t_m)^2 / (2 g) - z_0, the ballistic apex above the standing
  CoM height z_0 from the state at t_m (exact for any t_m in flight: the ballistic invariant);
* event-based, for reporting and checks (not differentiated): lift-off time and the CoM's
  velocity there (``vz_liftoff``, ``vx_liftoff``), the measured rise from lift-off to the highest
  CoM point (``apex_measured``), the touchdown and re-engagement times, the flight time, and
  ``rebalanced`` (no fall through the whole run, the toe back on the ground, and at the end the
  CoM within ``settle_cx`` of the toe and q10 within ``settle_q10`` of q_ref).

Default profiles and landing gains: models/skippy2d.toml ``[hop]`` (its comments say how they were
found); :data:`DEFAULT_PROFILE` and the other ``DEFAULT_*`` names are that file's values.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.signals import filters
from skippy_jax.signals import faults as FL
from skippy_jax.physics import motor as M
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import plant as SP
from skippy_jax.params import Params, check_option, shipped_section
from skippy_jax.physics.balance import mass_center
from skippy_jax._compat import mjx

__all__ = ["HopConfig", "HopTrajectory", "HopMetrics", "profile_voltage", "skippy_loop", "hop_rollout",
           "hop_metrics", "push_rollout", "PushResult", "DEFAULT_PROFILE", "DEFAULT_PROFILE_MAIN_SPRINGS",
           "DEFAULT_T_PUSH", "takeoff_features", "tune_residuals", "tune_profile", "plant_momentum",
           "REENGAGE", "LANDING", "hop_score", "landing_score", "search_profile", "DEFAULT_YIELD_GAIN",
           "DEFAULT_YIELD_DAMPING", "DEFAULT_YIELD_MAIN_SPRINGS", "DEFAULT_FLIGHT_MAIN_SPRINGS"]

REENGAGE = ("time", "touchdown")
LANDING = ("none", "yield")

# The hop's numbers are model data: models/skippy2d.toml [hop] holds them with their sources (the
# profiles' search recipes, the landing gains' grid). These module names are that file's values as
# shipped (read without JAX, exact), the defaults of HopConfig; HopConfig.from_params reads them
# from a loaded model instead (its --set / load(...) overrides, its main-springs variants).
_HOP = shipped_section("skippy2d", "hop")
# the shipped model's IMU latency compensation (control.imu_latency_compensation): the default
# HopConfig's balance, as HopConfig.from_params builds it from the file
_IMU_PREDICT = "momentum" if shipped_section("skippy2d", "control").get("imu_latency_compensation", False) else "none"
DEFAULT_T_PUSH = _HOP["t_push"]  # s: the default profiles' duration (hop.t_push)
DEFAULT_PROFILE = np.array(_HOP["profile"])  # V, (11,): rigid links (hop.profile)
DEFAULT_PROFILE_MAIN_SPRINGS = np.array(_HOP["profile_main_springs"])  # V, (11,): main springs
# (yield_gain (m/s)/rad, yield_damping (m/s)/(rad/s), t_land s) of the main-springs hop
DEFAULT_YIELD_MAIN_SPRINGS = (_HOP["yield_gain_main_springs"], _HOP["yield_damping_main_springs"],
                              _HOP["t_land_main_springs"])
# (flight_gain 1/s, flight_cx m) of the main-springs hop (off: hop.flight_gain_main_springs = 0)
DEFAULT_FLIGHT_MAIN_SPRINGS = (_HOP["flight_gain_main_springs"], _HOP["flight_cx_main_springs"])
DEFAULT_YIELD_GAIN = _HOP["yield_gain"]  # (m/s)/rad, rigid links (hop.yield_gain)
DEFAULT_YIELD_DAMPING = _HOP["yield_damping"]  # (m/s)/(rad/s), rigid links (hop.yield_damping)
# model keys checked by HopConfig (their unit and range: skippy_jax.params' schema)
_RANGED = {"t_push": "hop.t_push", "t_off": "hop.t_off", "t_land": "hop.t_land",
           "flight_gain": "hop.flight_gain", "flight_cx": "hop.flight_cx",
           "yield_gain": "hop.yield_gain", "yield_damping": "hop.yield_damping", "t_total": "hop.t_total"}


def _num(x) -> float:
    """A model leaf (a concrete array) as a Python float."""
    return float(np.asarray(x))


@dataclasses.dataclass(frozen=True)
class HopConfig:
    """Static options of the hop (hashable: a ``jit`` static argument). Times in s, lengths in m.

    balance: the balance loop's options (:class:`skippy.control.BalanceConfig`).
    t_balance: balancing before the push; t_push: the profile's duration.
    reengage: "time" (at t_push end + ``t_off``) or "touchdown" (toe height test, then
      ``t_settle`` more; with ``landing = "yield"`` the landing phase's ``t_land`` instead).
    landing: "yield" (default: the landing phase of the module doc, for ``t_land`` s with the gains
      ``yield_gain`` ((m/s)/rad) and ``yield_damping`` ((m/s)/(rad/s)); :func:`hop_rollout` takes
      them traced too) or "none" (the controller at once, the thesis's; the only choice with
      ``reengage = "time"``).
    lift_height, touch_height: the toe-height thresholds of the touchdown test.
    t_return: time constant of the q10 command's return to q_ref after re-engagement.
    flight_gain (1/s), flight_cx (m): foot placement in the first flight (from the lift-off to the
      touchdown): the servo commands the nut speed -flight_gain (cx - flight_cx), cx the balance
      law's CoM offset from the toe of the previous period; 0 gain: the servo off (0 V) in flight,
      the thesis's. :func:`skippy_loop` takes them traced too (``flight``).
    t_measure: after the push's end, when ``v_takeoff`` is read.
    t_total: the whole run.
    settle_cx, settle_q10: the end-of-run tolerances of ``rebalanced``; fall_height: the CoM below
      this height counts as a fall.
    push: False is the balance schedule (:meth:`balance_schedule`): the controller balances at
      the command ``u`` for the whole ``t_total`` (no push, flight or landing: t_balance, t_push,
      reengage and the landing options are unused; t_total is then the balance's duration, not a
      hop's, and only needs to be a whole number of periods).
    settled_start: the hop starts as after standing balanced for many CoM-observer time
      constants (the firmware stands before it hops): the observer's estimate starts at its fixed
      point for what the controller sees at the start (the IMU's constant offset, the controller's
      model errors, ``cx_offset``), not at 0 (:func:`skippy.control.balance_controller`'s
      ``init(settled=True)``), and the controller starts from the sensors as the faults give them.
      Without faults or model errors the fixed point is the controller's own model error, 0.06 mm
      (the plant's 1 g follower, rocker and nut, absent from its tree). Only the hop (``push``);
      the balance schedule starts with the estimate at 0. Measured (``experiments.imu_offset_grid``,
      200-trial ``skippy robustness``): the CoM and mass errors no longer shift the landing; an
      IMU offset still slows the re-balance (README, Robustness).
    flight_brake_current: A, > 0: after the push, wherever the servo is off (the flight, until the
      landing phase or the re-engagement), the driver bounds the braking current of the shorted
      motor to this (:func:`skippy.control.motor_substeps`'s ``brake_current``); 0: the thesis's
      plain 0 V ("zero Volts are applied to the motor"), whose current the nut's speed sets.
    imu_calibration: with ``settled_start``, the firmware calibrates the IMU on the standing
      robot before the hop: standing balanced, the true CoM is over the toe, so the attitude at
      which the controller's model puts its CoM over the toe (:func:`settled_imu_correction`)
      differs from the IMU's reading by the IMU's offset (plus what the controller's model errors
      look like as an angle). That difference is subtracted from every IMU reading of the run;
      the observer then starts at its fixed point for the corrected reading (near 0) and keeps
      running as before. Only the hop (``push``).
    """

    balance: SC.BalanceConfig = SC.BalanceConfig(observer_delay=_HOP["observer_delay"], imu_predict=_IMU_PREDICT)
    t_balance: float = 0.2
    t_push: float = DEFAULT_T_PUSH
    reengage: str = "touchdown"
    t_off: float = _HOP["t_off"]
    t_settle: float = 0.0
    landing: str = "yield"
    t_land: float = _HOP["t_land"]
    yield_gain: float = DEFAULT_YIELD_GAIN
    yield_damping: float = DEFAULT_YIELD_DAMPING
    lift_height: float = 2e-3
    touch_height: float = 2e-4
    t_return: float = 0.5
    flight_gain: float = _HOP["flight_gain"]
    flight_cx: float = _HOP["flight_cx"]
    t_measure: float = 0.0
    t_total: float = _HOP["t_total"]
    settle_cx: float = 5e-3
    settle_q10: float = 5e-3
    fall_height: float = 0.35
    push: bool = True
    settled_start: bool = True
    imu_calibration: bool = bool(_HOP.get("imu_calibration", False))
    flight_brake_current: float = 0.0

    def __post_init__(self):
        # the one statement of the landing / re-engagement rules (run_hop and the CLI rely on it;
        # the messages name the options of both)
        if self.reengage not in REENGAGE:
            raise ValueError(f"reengage = {self.reengage!r} (--reengage {self.reengage}) is unknown: must be "
                             f"one of {', '.join(REENGAGE)}")
        if self.landing not in LANDING:
            raise ValueError(f"landing = {self.landing!r} (--landing {self.landing}) is unknown: must be "
                             f"one of {', '.join(LANDING)}")
        if self.landing != "none" and self.reengage != "touchdown":
            # the thesis's timed re-engagement has no touchdown to start a landing phase from
            raise ValueError(f"landing = {self.landing!r} (--landing {self.landing}) needs reengage = "
                             f"'touchdown' (--reengage touchdown: the landing phase starts at the detected "
                             f"touchdown), not {self.reengage!r} (--reengage {self.reengage})")
        h = self.balance.control_dt
        if not self.push:  # the balance schedule: only its duration matters
            if not (self.t_total >= h and abs(round(self.t_total / h) * h - self.t_total) <= 1e-6 * max(self.t_total, h)):
                raise ValueError(f"HopConfig.t_total = {self.t_total} s (the balance's duration) must be "
                                 f"a whole number >= 1 of controller periods ({h} s)")
            return
        for name, key in _RANGED.items():  # units and ranges: the model keys' schema
            check_option(f"HopConfig.{name}", key, getattr(self, name))
        for name in ("t_balance", "t_push", "t_measure", "t_total"):
            v = getattr(self, name)
            if abs(round(v / h) * h - v) > 1e-6 * max(v, h):
                raise ValueError(f"HopConfig.{name} = {v} s must be a whole number of controller "
                                 f"periods ({h} s)")

    @classmethod
    def balance_schedule(cls, balance: SC.BalanceConfig, t_total: float) -> "HopConfig":
        """The closed loop's no-push schedule: balance for ``t_total`` s (a whole number of
        ``balance.control_dt``) at the command ``u`` of :func:`skippy_loop`, the controller on
        and the servo driving the motor throughout (:func:`skippy.control.balance_rollout`)."""
        return cls(balance=balance, t_total=t_total, push=False, landing="none")

    @classmethod
    def from_params(cls, p: Params, balance: SC.BalanceConfig | None = None, **kw) -> "HopConfig":
        """The hop of model ``p``: ``p.hop``'s t_push, t_off, t_total and, for ``p.springs.
        main_enabled``, the ``*_main_springs`` landing (t_land, yield_gain, yield_damping,
        flight_gain, flight_cx, flight_brake_current) or the rigid-links one; ``balance`` default
        ``BalanceConfig.from_params(p, observer_delay=hop.observer_delay)``. ``kw`` override any field (``landing=None``: "yield" with
        ``reengage = "touchdown"``, else "none")."""
        hp = p.hop  # times rounded to 1 us below: a float32 leaf 0.24 reads 0.2399999
        sfx = "_main_springs" if bool(p.springs.main_enabled) else ""
        d = dict(t_push=round(_num(hp.t_push), 6), t_off=round(_num(hp.t_off), 6),
                 t_total=round(_num(hp.t_total), 6), t_land=round(_num(hp.get("t_land" + sfx)), 6),
                 yield_gain=_num(hp.get("yield_gain" + sfx)), yield_damping=_num(hp.get("yield_damping" + sfx)),
                 flight_gain=_num(hp.get("flight_gain" + sfx)), flight_cx=_num(hp.get("flight_cx" + sfx)),
                 imu_calibration=bool(np.asarray(hp.get("imu_calibration", False))),
                 flight_brake_current=_num(hp.get("flight_brake_current" + sfx, 0.0)))
        d.update({k: v for k, v in kw.items() if v is not None})
        if kw.get("landing") is None:
            d["landing"] = "yield" if d.get("reengage", "touchdown") == "touchdown" else "none"
        if balance is None:
            balance = SC.BalanceConfig.from_params(p, observer_delay=_num(hp.observer_delay))
        return cls(balance=balance, **d)


def profile_voltage(profile, t_push, s):
    """V at time ``s`` (s) into the push: linear interpolation of the K samples of ``profile`` (V)
    spread over [0, t_push]; 0 outside the push."""
    profile = jnp.asarray(profile)
    K = profile.shape[0]
    x = jnp.clip(s / t_push, 0.0, 1.0) * (K - 1)
    i = jnp.clip(jnp.floor(x), 0, K - 2).astype(jnp.int32)
    w = x - i
    v = (1.0 - w) * profile[i] + w * profile[i + 1]
    return jnp.where((s >= 0) & (s < t_push), v, jnp.zeros_like(v))


class HopTrajectory(NamedTuple):
    """One row per control period (N,), the state at the start of the period."""

    t: jax.Array  # s
    phase: jax.Array  # int: 0 balance, 1 push, 2 off, 3 rebalance, 4 landing
    com: jax.Array  # (N, 2) m: CoM (x, z), world
    vcom: jax.Array  # (N, 2) m/s
    x_toe: jax.Array  # m: toe sphere centre x
    toe_z: jax.Array  # m: max toe height over the period
    q4: jax.Array  # rad
    q5: jax.Array  # rad
    q10: jax.Array  # m
    u: jax.Array  # m: the law's input
    voltage: jax.Array  # V: mean applied voltage over the period (signed; clipped at the battery)
    voltage_cmd: jax.Array  # V: max |V| commanded over the period's substeps (before the clip)
    residual: jax.Array  # m: max loop residual over the period
    cxo: jax.Array  # m: the CoM observer's estimate
    cx_ctrl: jax.Array  # m: the c_x the law used (relative to its contact point, with the offset)
    qdd: jax.Array  # m/s^2: the law's q10'' (4.22 / 6.27; computed while the controller is off too)
    force: jax.Array  # N: the law's nut force
    D: jax.Array  # D of 6.23 (0: unable to balance)
    Tc: jax.Array  # s: the toppling time constant in the current configuration
    current: jax.Array = 0.0  # A: max |motor current| over the period (SC.motor_substeps)


class HopMetrics(NamedTuple):
    v_takeoff: jax.Array  # m/s: vz of the CoM at t_balance + t_push + t_measure (smooth)
    apex_ballistic: jax.Array  # m: v_takeoff^2 / (2 g)
    apex_from_measure: jax.Array  # m: ballistic apex from the state at t_m, above the standing CoM
    vz_liftoff: jax.Array  # m/s: CoM vz at the first lift-off (event)
    vx_liftoff: jax.Array  # m/s
    t_liftoff: jax.Array  # s (nan: never)
    apex_measured: jax.Array  # m: highest CoM after lift-off minus the CoM height at lift-off
    t_touchdown: jax.Array  # s (nan: never)
    t_reengage: jax.Array  # s (nan: never)
    flight_time: jax.Array  # s
    rebalanced: jax.Array  # bool
    fell: jax.Array  # bool
    max_residual: jax.Array  # m
    max_abs_voltage: jax.Array  # V: max |applied voltage| (<= battery)
    max_abs_voltage_cmd: jax.Array  # V: max |commanded voltage| (> battery: saturated)
    final_cx: jax.Array  # m: mean CoM x relative to the toe over the last 0.5 s
    final_q10: jax.Array  # m: mean q10 over the last 0.5 s
    max_toe_after_landing: jax.Array  # m: highest toe point after the first touchdown (a bounce: > 0; nan: no touchdown)
    cx_touchdown: jax.Array  # m: CoM x relative to the toe at the touchdown (nan: no touchdown)
    # no silent divergence (skippy.control.limit_flags; defaults only for hand-made metrics)
    diverged: jax.Array = False  # bool: a non-finite state, or a loop residual past balance.residual_limit
    within_limits: jax.Array = True  # bool: not diverged, voltage_within_battery and q10_within_stops
    voltage_within_battery: jax.Array = True  # bool: the voltage commanded never reached motor.battery
    q10_within_stops: jax.Array = True  # bool: q10 stayed within kine.q10_min/max (+-STOP_TOL)
    current_within_limit: jax.Array = True  # bool: the motor current never reached motor.current_limit
    max_abs_current: jax.Array = 0.0  # A: max |motor current| (the plant clips it at motor.current_limit)


class _Carry(NamedTuple):
    d: mjx.Data
    ctrl: SC.ControllerState
    phase: "PhaseState"
    fstate: object = None  # signals.faults.FaultState (None: no faults)
    cx: jax.Array = 0.0  # m: the balance law's CoM offset from the toe, last period (foot placement)


def _u_return(q_ref, q_on, s, T, a1, a2):
    """4.19's input for q_c(s) = q_ref + (q_on - q_ref) exp(-s/T) (s >= 0)."""
    e = (q_on - q_ref) * jnp.exp(-jnp.maximum(s, 0.0) / T)
    return q_ref + e * (1.0 - a1 / T + a2 / T**2)


class PhaseState(NamedTuple):
    """The hop's phase machine's memory between control periods (see :func:`phase_step`)."""

    flying: jax.Array  # bool: the toe went above lift_height after the push began and has not come back down
    on: jax.Array  # bool: controller re-engaged
    t_on: jax.Array  # s
    q_on: jax.Array  # m: q10 at re-engagement
    landed: jax.Array  # bool: touchdown detected
    t_td: jax.Array  # s: first touchdown time
    q5_s: jax.Array  # rad: the ankle angle while standing (the last value before the push)


class PhaseOut(NamedTuple):
    """What the phase machine decides for one control period."""

    phase: jax.Array  # 0 balance, 1 push, 2 flight, 3 re-balance (controller on), 4 landing (yield)
    before: jax.Array  # bool: before the push
    pushing: jax.Array  # bool: the push's feed-forward voltage is applied
    active: jax.Array  # bool: the balance controller runs (before the push, or re-engaged)
    start: jax.Array  # bool: the controller re-engages in this period (bumpless restart)
    land: jax.Array  # bool: the landing phase's yield drives the servo
    servo_on: jax.Array  # bool: the servo tracks a commanded motor speed (active or land)
    u: jax.Array  # m: the controller's q10 input (the command, or the return after re-engagement)
    nut_speed: jax.Array  # m/s: the servo's nut-speed command while ``land`` (the yield) or ``placing``
    placing: jax.Array = False  # bool: the first flight's foot placement drives the servo (``nut_speed``)


def phase_step(config: HopConfig, ps: PhaseState, t, toe_z, q5, q5d, q10_hip, u_k, q_ref, a1, a2,
               yield_gain, yield_damping, cx=0.0, flight_gain=None, flight_cx=None,
               t_land=None) -> tuple[PhaseState, PhaseOut]:
    """One control period of the hop's phase machine on the signals the robot measures at the
    period's start (time ``t`` s, toe height ``toe_z`` m, ankle ``q5`` rad and ``q5d`` rad/s, the
    hip's ``q10_hip`` m, the command ``u_k`` m): the schedule of ``config`` (balance until
    ``t_balance``, the push for ``t_push``, then the flight), the touchdown that ends a flight,
    the landing phase, the re-engagement (``reengage``) and the command's return to ``q_ref``
    (``a1``, ``a2`` the acausal filter's gains, 4.19), and the foot placement of the first flight
    on ``cx`` (m, the balance law's CoM offset from the toe, the previous period's) with
    ``flight_gain`` (1/s) and ``flight_cx`` (m) (default ``config``'s; traced allowed), and the
    landing phase's ``t_land`` (s; default ``config.t_land``; traced allowed).
    :func:`skippy_loop` runs it every period,
    then :func:`phase_after_period` with the period's highest toe; ``skippy export`` writes its
    outputs as the golden vectors of the firmware's ``skippy_hop_step``. Pure, traced."""
    if config.push:
        pushing = (t >= config.t_balance - 1e-9) & (t < config.t_balance + config.t_push - 1e-9)
        before = t < config.t_balance - 1e-9
        after_push = t >= config.t_balance + config.t_push - 1e-9
    else:  # the balance schedule: balancing throughout, never a push or a re-engagement
        pushing = after_push = jnp.zeros((), bool)
        before = jnp.ones((), bool)
    t_wait = (config.t_land if t_land is None else t_land) if config.landing == "yield" else config.t_settle
    if config.reengage == "time":
        trigger = after_push & (t >= config.t_balance + config.t_push + config.t_off - 1e-9)
        start = trigger & jnp.logical_not(ps.on)
        on = ps.on | start
        flying, landed, t_td = ps.flying, ps.landed, ps.t_td
    else:
        # a touchdown ends a flight (the landing phase stops yielding if the toe leaves
        # the ground again); the controller comes on t_wait after the first touchdown
        td = after_push & ps.flying & (toe_z < config.touch_height)
        flying = ps.flying & ~td
        t_td = jnp.where(td & ~ps.landed, t, ps.t_td)
        landed = ps.landed | td
        on = ps.on | (landed & (t >= t_td + t_wait - 1e-9))
        start = on & jnp.logical_not(ps.on)
    t_on = jnp.where(start, t, ps.t_on)
    q_on = jnp.where(start, q10_hip, ps.q_on)
    active = before | on
    u = jnp.where(on, _u_return(q_ref, q_on, t - t_on, config.t_return, a1, a2), u_k)
    q5_s = jnp.where(before, q5, ps.q5_s)
    if config.landing == "yield":
        # the landing phase: from the touchdown until the controller comes back on, the
        # servo yields the hip at a nut speed set by the ankle's deflection beyond its
        # standing value (a damper in series with the ankle spring: see the module doc)
        land = after_push & landed & ~flying & ~on
        nut_speed = -yield_gain * (q5 - q5_s) - yield_damping * q5d
    else:
        land = jnp.zeros((), bool)
        nut_speed = jnp.zeros_like(q5)
    # foot placement: from the lift-off to the first touchdown the servo moves the hip so that
    # the CoM's offset from the toe goes to flight_cx (a proportional nut-speed command)
    kf = config.flight_gain if flight_gain is None else flight_gain
    cxf = config.flight_cx if flight_cx is None else flight_cx
    placing = after_push & flying & ~landed & ~on & (jnp.asarray(kf) > 0)
    nut_speed = jnp.where(placing, -kf * (cx - cxf), nut_speed)
    phase = jnp.where(before, 0, jnp.where(pushing, 1, jnp.where(on, 3, jnp.where(land, 4, 2))))
    out = PhaseOut(phase=phase, before=before, pushing=pushing, active=active, start=start, land=land,
                   servo_on=active | land | placing, u=u, nut_speed=nut_speed, placing=placing)
    return PhaseState(flying=flying, on=on, t_on=t_on, q_on=q_on, landed=landed, t_td=t_td, q5_s=q5_s), out


def phase_after_period(config: HopConfig, ps: PhaseState, out: PhaseOut, toe_z_max) -> PhaseState:
    """The end of a period: a flight begins once the push has begun and the toe's highest point
    over the period's plant steps (``toe_z_max``, m) is above ``config.lift_height``."""
    return ps._replace(flying=ps.flying | (~out.before & (toe_z_max > config.lift_height)))


def settled_imu_calibration(ctrl, pc: Params, seen, q_ref, mx, cx_offset=0.0, iterations: int = 3):
    """The IMU calibration of :attr:`HopConfig.imu_calibration`: (dq4 rad, the controller's settled
    start at the corrected reading). dq4 is the correction such that the balance controller
    ``ctrl`` (:func:`skippy.control.balance_controller`), at rest at the measurement ``seen`` with
    ``seen.q4 - dq4``, puts the CoM of its model ``pc`` (with the estimate offset ``cx_offset``)
    over the toe: the settled observer's fixed point at the corrected reading is 0. Newton's method
    on that fixed point (``init(settled=True)``'s c_xo) as a function of the reading, its
    derivative by ``jax.jvp`` (about the CoM's height: c_x = h sin(...)), ``iterations`` steps
    (each the fixed point's error times ~1e-3: the map is nearly linear over the thesis's
    17.5 mrad). Traced.

    One loop of ``iterations + 1`` evaluations of the settled start (``jax.lax.fori_loop``): the
    last evaluates it at the final dq4 and takes no step, so the state the hop starts from is the
    loop's, and the program holds one copy of the settled start and its derivative (unrolled in
    Python, each Newton step added one: 60 % of the whole hop's jaxpr, plus the start's own)."""
    def start(dq):
        return ctrl.init(pc, seen._replace(q4=seen.q4 - dq), q_ref, mx=mx, settled=True, cx_offset=cx_offset)

    def newton(i, c):
        dq, _ = c
        s, ds = jax.jvp(start, (dq,), (jnp.ones_like(dq),))
        return jnp.where(i < iterations, dq - s.cxo / ds.cxo, dq), s

    dq0 = jnp.zeros((), seen.q4.dtype)
    s0 = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(start, dq0))
    return jax.lax.fori_loop(0, iterations + 1, newton, (dq0, s0))


def settled_imu_correction(ctrl, pc: Params, seen, q_ref, mx, cx_offset=0.0, iterations: int = 3):
    """The correction dq4 (rad) of :func:`settled_imu_calibration`, alone."""
    return settled_imu_calibration(ctrl, pc, seen, q_ref, mx, cx_offset, iterations)[0]


def skippy_loop(plant: SP.SkippyPlant, mx_tree: mjx.Model, p: Params, profile, *, u=None,
                q_ref=SC.REFERENCE_Q10, cx_offset=0.0, d0: mjx.Data | None = None,
                config: HopConfig = HopConfig(), yield_gain=None, yield_damping=None,
                faults: FL.Faults | None = None, p_ctrl: Params | None = None, ref=None,
                flight=None, t_land=None):
    """The Skippy closed loop: one ``lax.scan`` over 1 kHz control periods, each ``config.balance.
    substeps`` plant steps, on the phase schedule of ``config`` (the hop of the module doc, or with
    ``config.push = False`` balance throughout: :meth:`HopConfig.balance_schedule`).

    Each period: :func:`skippy.control.measure`, the controller's update
    (:func:`skippy.control.balance_controller`; active while balancing and after re-engagement,
    restarted bumplessly at re-engagement), the CoM (:func:`skippy.control.plant_com`), then
    :func:`skippy.control.motor_substeps` with the servo on (the controller's command, or the
    landing's yield) or the push's feed-forward voltage.

    ``profile`` (K,) V: the push (traced; unused with ``push = False``); ``u`` (N,) m, N =
    ``t_total / control_dt``: the q10 command per period wherever the controller is not returning
    from a landing (default: the constant ``q_ref``); ``q_ref`` (m) the command the return goes to
    and whose static equilibrium is the default start ``d0`` and the controller's initial input;
    ``cx_offset`` (m) the CoM-estimate offset; ``yield_gain``, ``yield_damping`` (traced; default
    ``config``'s); ``ref``: the reference state at ``q_ref`` if the caller computed it already
    (:func:`skippy.control.reference_state`; a caller that does not differentiate with respect to
    the design can compute it once in its own compiled function, which keeps the static
    equilibrium's Newton solve out of this program: about half of its code). Returns
    (:class:`HopTrajectory`, the reference state at ``q_ref``). Jit with ``plant`` and ``config``
    static.

    ``flight``: (flight_gain 1/s, flight_cx m), traced, the first flight's foot placement
    (default ``config``'s; :class:`HopConfig`); ``t_land`` (s, traced): the landing phase's
    duration (default ``config.t_land``), so that a search over landings compiles once.

    ``faults`` (:class:`skippy_jax.signals.faults.Faults`, traced; default None: none): the
    sensor faults of thesis Ch. 3 on what the controller and the phase machine see
    (:func:`skippy_jax.signals.faults.skippy_sensor_faults`; the IMU drifts from the push until
    the controller re-engages, or between ``drift_t0`` and ``drift_t1`` on the balance schedule);
    the trajectory records the true state; and on the plant's motor its extra friction/stiction
    and the battery's sag (:func:`skippy.control.motor_substeps`). ``p_ctrl``: the controller's model when it differs
    from the plant's ``p`` (model errors; default ``p``).
    """
    pc_ = p if p_ctrl is None else p_ctrl
    bc = config.balance
    h, n_sub = bc.control_dt, bc.substeps
    dt = h / n_sub
    N = int(round(config.t_total / h))
    t_b, t_p = config.t_balance, config.t_push
    ref = SC.reference_state(plant, p, q_ref) if ref is None else ref
    d0 = ref.d if d0 is None else d0
    dtype = d0.qpos.dtype
    q_ref = jnp.asarray(q_ref, dtype)
    u = jnp.full((N,), q_ref) if u is None else jnp.asarray(u, dtype)
    if u.shape != (N,):
        raise ValueError(f"u has shape {u.shape}: one q10 command (m) per control period, shape ({N},) "
                         f"for t_total = {config.t_total} s at control_dt = {h} s")
    ctrl = SC.balance_controller(mx_tree, bc)
    mxc = SC.apply_controller_params(mx_tree, pc_)  # the controller's model of this design, once
    meas0 = SC.measure(plant, p, d0)
    dq4 = jnp.zeros((), d0.qpos.dtype)  # the IMU calibration's correction (rad; imu_calibration)
    calibrate = config.push and config.settled_start and config.imu_calibration
    if config.push and config.settled_start:
        # standing before the hop: the controller starts from what the sensors give at rest (the
        # IMU's constant offset; noise and drift start at 0) with the observer at its fixed point
        seen0 = meas0 if faults is None else meas0._replace(q4=meas0.q4 + faults.imu_offset)
        if calibrate:  # the start at the corrected reading comes from the calibration's loop
            dq4, s0 = settled_imu_calibration(ctrl, pc_, seen0, q_ref, mxc, cx_offset)
        else:
            s0 = ctrl.init(pc_, seen0, q_ref, mx=mxc, settled=True, cx_offset=cx_offset)
    else:
        s0 = ctrl.init(pc_, meas0, q_ref, mx=mxc)
    l23 = pc_.control.lambda23
    a1, a2 = filters.feedforward_gains(l23, l23)
    f = jnp.zeros((), bool)
    z = jnp.zeros((), dtype)
    ky = jnp.asarray(config.yield_gain if yield_gain is None else yield_gain, dtype)
    kd = jnp.asarray(config.yield_damping if yield_damping is None else yield_damping, dtype)
    kf, cxf = (config.flight_gain, config.flight_cx) if flight is None else flight
    kf, cxf = jnp.asarray(kf, dtype), jnp.asarray(cxf, dtype)
    tl = None if t_land is None else jnp.asarray(t_land, dtype)
    G = M.screw_gear(p.motor.lead)
    c0 = _Carry(d=d0, ctrl=s0, phase=PhaseState(flying=f, on=f, t_on=z, q_on=q_ref, landed=f, t_td=z,
                                                 q5_s=meas0.q5), cx=z)
    # every carry batched on the scan's first pass under vmap (SC.batched_with: the trace's time)
    c0 = SC.batched_with(c0, profile, u, d0.qpos, d0.qvel, p, pc_, cx_offset, ky, kd, kf, cxf, tl, faults)
    sub_t = jnp.arange(n_sub) * dt
    xs = (jnp.arange(N), u)
    if faults is not None:
        fkey = FL._key(faults)
        xs = xs + ((FL.band_noise(jax.random.fold_in(fkey, 1), N, h, faults.encoder_noise,
                                  faults.noise_hz).astype(dtype),
                    FL.band_noise(jax.random.fold_in(fkey, 3), N, h, faults.encoder_noise,
                                  faults.noise_hz).astype(dtype),
                    FL.uniform_draws(faults, N, 2).astype(dtype)),)
        c0 = c0._replace(fstate=FL.skippy_fault_state(faults, meas0,
                                                      SC.plant_com(plant, p, d0.qpos, d0.qvel)[1], h))

    def period(c: _Carry, xs):
        k, u_k = xs[0], xs[1]
        t = k * h
        meas = SC.measure(plant, p, c.d)
        fstate, seen = c.fstate, meas
        if faults is not None:
            cm, vc = SC.plant_com(plant, p, c.d.qpos, c.d.qvel)
            growing = ((t >= t_b - 1e-9) & ~c.phase.on) if config.push else \
                ((t >= faults.drift_t0) & (t < faults.drift_t1))
            seen, fstate = FL.skippy_sensor_faults(faults, c.fstate, meas, xs[2], t, vc, growing, h,
                                                   pc_.motor.lead, kine=pc_.kine)
        if calibrate:
            seen = seen._replace(q4=seen.q4 - dq4)  # the firmware's calibration, fixed for the run
        ps, ph = phase_step(config, c.phase, t, meas.toe_z, seen.q5, seen.q5d, seen.q10_hip, u_k, q_ref,
                            a1, a2, ky, kd, c.cx, kf, cxf, tl)
        s, st = ctrl.update(c.ctrl, pc_, seen, ph.u, cx_offset, active=ph.active, restart=ph.start, mx=mxc)
        if config.push:
            v_ff = profile_voltage(profile, t_p, t + sub_t - t_b).astype(dtype)
        else:
            v_ff = jnp.zeros((n_sub,), dtype)
        if faults is None:
            cm, vc = SC.plant_com(plant, p, c.d.qpos, c.d.qvel)
        # the foot placement's command, bounded so that the servo's voltage and the motor current stay
        # inside the battery and the driver's limit (SC.servo_speed_bound)
        lo, hi = SC.servo_speed_bound(p, G * seen.nutd)
        w_place = jnp.clip(G * ph.nut_speed, lo, hi)
        w_cmd = jnp.where(ph.placing, w_place, jnp.where(ph.land, G * ph.nut_speed, st.w_cmd))
        ib = None
        if config.flight_brake_current > 0:  # bounded only after the push, where the servo is off
            ib = jnp.where(ph.phase == 2, config.flight_brake_current, jnp.inf).astype(dtype)
        d, (vmean, vmax, rmax, zmax, imax) = SC.motor_substeps(plant, p, c.d, w_cmd, ph.servo_on, v_ff, n_sub,
                                                                   faults=faults, brake_current=ib)
        ps = phase_after_period(config, ps, ph, zmax)
        row = HopTrajectory(t=t, phase=ph.phase, com=cm, vcom=vc, x_toe=c.d.qpos[plant.qpos["x"]],
                            toe_z=zmax, q4=meas.q4, q5=meas.q5, q10=meas.q10_hip, u=ph.u, voltage=vmean,
                            voltage_cmd=vmax, residual=rmax, cxo=st.cxo, cx_ctrl=st.out.cx, qdd=st.out.qdd,
                            force=st.out.force, D=st.out.D, Tc=st.out.Tc, current=imax)
        return _Carry(d=d, ctrl=s, phase=ps, fstate=fstate, cx=st.out.cx.astype(dtype)), row

    _, tr = jax.lax.scan(period, c0, xs)
    return tr, ref


def hop_rollout(plant: SP.SkippyPlant, mx_tree: mjx.Model, p: Params, profile, *, u=None,
                q_ref=SC.REFERENCE_Q10, cx_offset=0.0, d0: mjx.Data | None = None,
                config: HopConfig = HopConfig(), yield_gain=None, yield_damping=None,
                faults: FL.Faults | None = None, p_ctrl: Params | None = None, ref=None, flight=None,
                t_land=None):
    """The whole hop (balance, push, flight, landing, balance): :func:`skippy_loop` on the
    schedule of ``config`` and :func:`hop_metrics`.

    ``profile`` (K,) V (traced, the design variable); ``u`` (N,) m the q10 command per control
    period until the re-engagement (default: the constant ``q_ref``); ``q_ref`` (m) the leg-angle
    command; ``cx_offset`` (m) the CoM-estimate offset; ``ref``, ``faults``, ``p_ctrl``, ``flight``
    ((flight_gain, flight_cx), traced; default ``config``'s), ``t_land`` (traced): as :func:`skippy_loop`'s. Returns (:class:`HopTrajectory`,
    :class:`HopMetrics`). Jit with ``plant`` and ``config`` static (``config.push`` True: the
    metrics read the push; the balance schedule is :func:`skippy.control.balance_rollout`'s).
    """
    if not config.push:
        raise ValueError("hop_rollout needs a hop schedule (HopConfig.push = True); balance with "
                         "skippy.control.balance_rollout")
    tr, _ = skippy_loop(plant, mx_tree, p, profile, u=u, q_ref=q_ref, cx_offset=cx_offset, d0=d0,
                        config=config, yield_gain=yield_gain, yield_damping=yield_damping,
                        faults=faults, p_ctrl=p_ctrl, ref=ref, flight=flight, t_land=t_land)
    dtype = tr.q4.dtype
    return tr, hop_metrics(tr, p, jnp.asarray(q_ref, dtype), config)


def _first(mask, values, default):
    """values at the first True of mask (default if none)."""
    i = jnp.argmax(mask)
    return jnp.where(jnp.any(mask), values[i], default)


def hop_metrics(tr: HopTrajectory, p: Params, q_ref, config: HopConfig) -> HopMetrics:
    """The hop's metrics from its trajectory (see the module doc)."""
    h = config.balance.control_dt
    g = p.sim.gravity
    nan = jnp.asarray(jnp.nan, tr.com.dtype)
    k_m = int(round((config.t_balance + config.t_push + config.t_measure) / h))
    k_b = int(round(config.t_balance / h))
    z0 = tr.com[k_b, 1]
    vz_m, z_m = tr.vcom[k_m, 1], tr.com[k_m, 1]
    v_to = vz_m
    apex_from_m = z_m + vz_m**2 / (2 * g) - z0
    # events (reporting): the flight is the first excursion of the toe above lift_height after
    # the push began; lift-off is the end of the last control period before it that the toe
    # spent in contact throughout (micro-lifts of a fraction of a mm do not count), touchdown the
    # first period after it with the toe back below touch_height
    k = jnp.arange(tr.t.shape[0])
    after = tr.t >= config.t_balance - 1e-9
    high = after & (tr.toe_z > config.lift_height)
    any_hi = jnp.any(high)
    i_hi = jnp.argmax(high)
    contact = after & (tr.toe_z <= 0.0) & (k < i_hi)
    i_lo = jnp.max(jnp.where(contact, k, -1)) + 1
    any_lo = any_hi & (i_lo > 0)
    i_lo = jnp.clip(i_lo, 0, tr.t.shape[0] - 1)
    t_lo = jnp.where(any_lo, tr.t[i_lo], nan)
    vz_lo = jnp.where(any_lo, tr.vcom[i_lo, 1], nan)
    vx_lo = jnp.where(any_lo, tr.vcom[i_lo, 0], nan)
    down = (k > i_hi) & any_hi & (tr.toe_z < config.touch_height)
    i_td = jnp.argmax(down)
    any_td = jnp.any(down)
    t_td = jnp.where(any_td, tr.t[i_td], nan)
    in_flight = (k >= i_lo) & jnp.where(any_td, k <= i_td, True) & any_lo
    apex = jnp.max(jnp.where(in_flight, tr.com[:, 1], -jnp.inf)) - jnp.where(any_lo, tr.com[i_lo, 1], nan)
    bounce = jnp.where(any_td, jnp.max(jnp.where(k > i_td, tr.toe_z, -jnp.inf)), nan)
    cx_td = jnp.where(any_td, tr.com[i_td, 0] - tr.x_toe[i_td], nan)
    on = tr.phase == 3
    t_on = jnp.where(jnp.any(on), tr.t[jnp.argmax(on)], nan)
    fell = jnp.any(tr.com[:, 1] < config.fall_height) | ~jnp.all(jnp.isfinite(tr.com))
    n_last = max(1, int(round(0.5 / h)))
    cx = tr.com[:, 0] - tr.x_toe
    final_cx = jnp.mean(cx[-n_last:])
    final_q10 = jnp.mean(tr.q10[-n_last:])
    on_ground = jnp.all(tr.toe_z[-n_last:] < config.touch_height)
    lim = SC.limit_flags(p, config.balance, (tr.com, tr.vcom, tr.q4, tr.q10, tr.voltage), tr.residual,
                         tr.voltage_cmd, tr.q10, jnp.asarray(tr.current))
    rebalanced = (~fell & ~lim["diverged"] & jnp.any(on) & on_ground & (jnp.abs(final_cx) < config.settle_cx)
                  & (jnp.abs(final_q10 - q_ref) < config.settle_q10)
                  & jnp.all(jnp.isfinite(tr.q4)))
    return HopMetrics(v_takeoff=v_to, apex_ballistic=v_to**2 / (2 * g),
                      apex_from_measure=apex_from_m, vz_liftoff=vz_lo, vx_liftoff=vx_lo,
                      t_liftoff=t_lo, apex_measured=apex, t_touchdown=t_td, t_reengage=t_on,
                      flight_time=t_td - t_lo, rebalanced=rebalanced, fell=fell,
                      max_residual=jnp.max(jnp.where(jnp.isfinite(tr.residual), tr.residual, jnp.inf)),
                      max_abs_voltage=jnp.minimum(jnp.max(tr.voltage_cmd), p.motor.battery),
                      max_abs_voltage_cmd=jnp.max(tr.voltage_cmd), final_cx=final_cx, final_q10=final_q10,
                      max_toe_after_landing=bounce, cx_touchdown=cx_td, **lim)


class PushResult(NamedTuple):
    com: jax.Array  # (2,) m: CoM at the end
    vcom: jax.Array  # (2,) m/s: CoM velocity at the end
    min_contact_depth: jax.Array  # m: the toe's smallest penetration over the push (> 0: in contact)
    d: mjx.Data


def push_rollout(plant: SP.SkippyPlant, p: Params, profile, d0: mjx.Data, t_push: float,
                 t_after: float = 0.0, *, checkpoint: bool = True) -> PushResult:
    """The push alone, open loop from ``d0``: the profile for ``t_push`` s then 0 V for
    ``t_after`` s (static durations), at the plant's step. The gradient path of the hop: the CoM's
    velocity at the end is :class:`HopMetrics` ``v_takeoff`` for a hop that starts from ``d0``
    (with ``t_measure = t_after``). ``min_contact_depth`` > 0 says the toe stayed in contact
    (penetrating) at every step, i.e. no contact switched. Each 1 ms of steps is checkpointed for
    reverse mode (``jax.checkpoint``)."""
    dt = float(np.asarray(p.sim.dt))
    n = int(round((t_push + t_after) / dt))
    n_chunk = 5
    n = (n // n_chunk) * n_chunk
    dtype = d0.qpos.dtype
    ts = (jnp.arange(n) * dt).reshape(-1, n_chunk)

    def chunk(c, tc):
        d, depth = c

        def one(c, t):
            d, depth = c
            d = SP.skippy_step(plant, p, d, profile_voltage(profile, t_push, t).astype(dtype), latency_bound=True)
            return (d, jnp.minimum(depth, -SC.measure(plant, p, d).toe_z)), None

        return jax.lax.scan(one, (d, depth), tc)[0], None

    body = jax.checkpoint(chunk) if checkpoint else chunk
    (d, depth), _ = jax.lax.scan(body, (d0, jnp.asarray(jnp.inf, dtype)), ts)
    cm, vc = SC.plant_com(plant, p, d.qpos, d.qvel)
    return PushResult(com=cm, vcom=vc, min_contact_depth=depth, d=d)


def plant_momentum(plant: SP.SkippyPlant, p: Params, qpos, qvel):
    """CoM (x, z) (m), its velocity (m/s) and the angular momentum about the CoM (kg m^2/s, CCW
    positive) of the plant's bodies, from the planar kinematics (:func:`skippy.plant.planar_frames`,
    the MJCF's numbers; the nut and push rod slide without rotating relative to their parents).
    In flight the last two are conserved (gravity has no moment about the CoM): smooth objectives
    for a take-off that leads to a recoverable landing."""
    dtype = qpos.dtype
    _, _, m, I = SP.body_coms(plant, p, qpos)

    def bodies(qp):
        c, th, _, _ = SP.body_coms(plant, p, qp)
        return c, th

    (c, th), (v, w) = jax.jvp(bodies, (qpos,), (qvel.astype(dtype),))
    com = mass_center(m, c)
    vcom = mass_center(m, v)
    r, dv = c - com, v - vcom
    L = jnp.sum(m * (r[:, 0] * dv[:, 1] - r[:, 1] * dv[:, 0]) + I * w)
    return com, vcom, L


# --------------------------------------------------------------------------------------------
# A simply tuned profile (least squares through the push; gradient *optimisation* of the
# profile against hop objectives is the optimise/ package's job)
# --------------------------------------------------------------------------------------------


class TakeoffFeatures(NamedTuple):
    """What the tuner's residuals read from one push (all smooth in the profile while the toe
    stays in contact during the push)."""

    vz_end: jax.Array  # m/s: CoM vz at the push's end (v_takeoff with t_measure = 0)
    vx_after: jax.Array  # m/s: CoM vx t_after into the flight (conserved in flight)
    L_after: jax.Array  # kg m^2/s: angular momentum about the CoM then (conserved in flight)
    toe_push: jax.Array  # (n_ms,) m: toe height at the end of every 1 ms of the push
    toe_end: jax.Array  # m: toe height at the push's end
    toe_10ms: jax.Array  # m: toe height 10 ms after it
    cx_after: jax.Array  # m: CoM x relative to the toe at the end (t_after into the flight)


def takeoff_features(plant: SP.SkippyPlant, p: Params, profile, d0: mjx.Data, t_push: float,
                     t_after: float = 0.03) -> TakeoffFeatures:
    """Open-loop push from ``d0`` (the profile for ``t_push`` s, then 0 V for ``t_after`` s, both
    static and whole ms) with the toe height sampled every 1 ms; see :class:`TakeoffFeatures`."""
    dt = float(np.asarray(p.sim.dt))
    n_chunk = int(round(1e-3 / dt))
    n_push = int(round(t_push / 1e-3))
    n_all = n_push + int(round(t_after / 1e-3))
    dtype = d0.qpos.dtype
    ts = (jnp.arange(n_all * n_chunk) * dt).reshape(n_all, n_chunk)

    def chunk(d, tc):
        def one(d, t):
            return SP.skippy_step(plant, p, d, profile_voltage(profile, t_push, t).astype(dtype), latency_bound=True), None

        d = jax.lax.scan(one, d, tc)[0]
        _, vc, _ = plant_momentum(plant, p, d.qpos, d.qvel)
        return d, (SC.measure(plant, p, d).toe_z, vc)

    d, (toe, vc) = jax.lax.scan(jax.checkpoint(chunk), d0, ts)
    com, vcom, L = plant_momentum(plant, p, d.qpos, d.qvel)
    return TakeoffFeatures(vz_end=vc[n_push - 1, 1], vx_after=vcom[0], L_after=L,
                           toe_push=toe[:n_push], toe_end=toe[n_push - 1],
                           toe_10ms=toe[min(n_push + 9, n_all - 1)],
                           cx_after=com[0] - d.qpos[plant.qpos["x"]])


def tune_residuals(f: TakeoffFeatures, profile, v_target=1.0, w_contact=50.0, margin=1.5e-4,
                   smooth=0.003, w_v=5.0, w_vx=3.0, w_L=3.0, w_cx=0.0, cx_target=0.0):
    """Residuals of the hand-tuning problem (units: m/s, kg m^2/s, mm-scaled heights, V):

    ``w_v`` (vz - v_target); ``w_vx`` vx and ``w_L`` L after the push (defaults 5, 3, 3) (a landing the controller can catch needs both
    near 0); 50 max(0, toe_end + 0.1 mm) and 50 max(0, 2 mm - toe_10ms) (in contact at the push's
    end, airborne 10 ms later: v_takeoff is the lift-off velocity); ``w_contact`` max(0, toe +
    margin) every 1 ms of the push (the toe stays down: the gradient path); ``smooth`` x the
    differences of neighbouring samples; ``w_cx`` (cx_after - cx_target) in cm (the CoM over the
    toe at the end of the features' window: with ``t_after`` just short of the touchdown, where
    the landing starts; default off). Heights enter in mm."""
    mm = 1e3
    return jnp.concatenate([
        jnp.stack([w_v * (f.vz_end - v_target), w_vx * f.vx_after, w_L * f.L_after,
                   w_cx * (f.cx_after - cx_target) * 100.0,
                   50.0 * jnp.maximum(0.0, (f.toe_end + 1e-4) * mm),
                   50.0 * jnp.maximum(0.0, (2e-3 - f.toe_10ms) * mm)]),
        w_contact * jnp.maximum(0.0, (f.toe_push + margin) * mm),
        smooth * jnp.diff(profile),
    ])


def tune_profile(plant: SP.SkippyPlant, p: Params, x0, *, t_push: float = DEFAULT_T_PUSH,
                 q_ref=SC.REFERENCE_Q10, v_target: float = 1.0, max_nfev: int = 40,
                 stages=((50.0, 1.5e-4), (300.0, 3e-4)), bound: float | None = None,
                 weights: dict | None = None, t_after: float = 0.03, verbose: int = 0):
    """A simply tuned push profile: :func:`scipy.optimize.least_squares` (trust-region reflective,
    bounds +-``bound`` V, default 98 % of the battery) on :func:`tune_residuals`, Jacobians by
    ``jax.jacfwd`` through :func:`takeoff_features`, from the static equilibrium at ``q_ref``.
    ``stages``: (w_contact, margin) pairs run one after the other, each from the previous result;
    ``weights``: ``w_v``, ``w_vx``, ``w_L``, ``w_cx``, ``cx_target`` of :func:`tune_residuals`;
    ``t_after`` (s) the features' window after the push.
    Returns (profile (K,) numpy V, TakeoffFeatures of the result)."""
    from scipy.optimize import least_squares

    ref = SC.reference_state(plant, p, q_ref)
    bound = 0.98 * float(np.asarray(p.motor.battery)) if bound is None else bound
    feats = jax.jit(lambda x: takeoff_features(plant, p, x, ref.d, t_push, t_after))
    x = np.clip(np.asarray(x0, float), -bound, bound)
    kw = dict(weights or {})
    for w, margin in stages:
        res = jax.jit(lambda x, w=w, margin=margin: tune_residuals(feats(x), x, v_target, w, margin, **kw))
        jac = jax.jit(jax.jacfwd(lambda x, w=w, margin=margin: tune_residuals(
            takeoff_features(plant, p, x, ref.d, t_push, t_after), x, v_target, w, margin, **kw)))
        sol = least_squares(lambda x: np.asarray(res(jnp.asarray(x))),
                            x, jac=lambda x: np.asarray(jac(jnp.asarray(x))),
                            bounds=(-bound, bound), method="trf", max_nfev=max_nfev, verbose=verbose)
        x = sol.x
    return np.round(x, 2), feats(jnp.asarray(np.round(x, 2)))


# The cross-entropy search and its scores live in skippy_jax.optimise.cem (the optimiser package);
# these names stay importable from here (lazily: cem imports this module).
_MOVED = ("hop_score", "landing_score", "search_profile", "_velocity_miss")


def __getattr__(name):
    if name in _MOVED:
        from skippy_jax.optimise import cem

        return getattr(cem, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
