"""The double pendulums' one closed loop (Chs. 4-6, Sec. 4.4.4): controller at 1 kHz, plant at 5 kHz.

Torque mode (the thesis's simulations) is this loop with ideal sensors and an ideal actuator
(:data:`TORQUE`); motor mode adds the encoders, the IMU latency, the observers and the
velocity servo driving the DC motor (:class:`LoopOptions`). One ``lax.scan`` over control
periods; each period reads as a list of stages:

1. **sensors** (at the controller rate): the IMU's ``q1`` (+ a constant offset, rad) and ``q1d``
   through a latency of ``imu_latency`` samples (4-5.6 ms, Sec. 4.4.3; :func:`filters.delay_line`);
   the absolute encoder's ``q2`` quantised to 19 bits (AksIM-2, :func:`filters.quantise`); ``q2d``
   from the motor-velocity estimate divided by the gear ratio (``q2d_source="motor"``) or the
   true rate (``"true"``);
   With ``faults`` (:class:`skippy_jax.signals.faults.Faults`, traced; thesis Ch. 3) the IMU's
   signals also get the fault offset, the pitch drift and an extra traced latency, ``q2`` the
   band-limited position error of Table 3.3 and the CRC-error hold of Table 3.2, and the motor
   encoder the missed counts, and (motor mode) the motor its extra friction/stiction and the
   battery its sag; ``faults=None`` (default) is the loop without them, unchanged;
2. **observers** (optional): the balance-offset observer's ``q_o_hat`` is subtracted from ``q1``
   and the CoM observer's ``c_xo_hat`` is passed as ``cx_offset`` (:mod:`skippy_jax.signals.observers`);
3. **balance controller** (``law``: :func:`skippy_jax.dp.control.control_law` or
   :func:`skippy_jax.dp.rwp.control_law`): the actuated joint's acceleration ``qdd`` and torque;
4. **actuation**, held over the ``substeps`` plant steps of the period:

   * ``actuation="torque"``: the controller's torque drives the plant (the thesis simulations;
     with ideal sensors, :data:`TORQUE`, the thesis's setting);
   * ``actuation="motor"``: ``qdd`` integrated to a joint-velocity command, times the gear ratio
     ``G = p.actuator.gear`` = motor-velocity command (:func:`motor.acceleration_integrator`);
     at each 5 kHz plant step the incremental motor encoder (4096 counts, ``q_m = G q2``) is read,
     differentiated and filtered by the 400 rad/s Butterworth (:func:`filters.velocity_estimator`),
     the velocity servo ``V = Kp (w_cmd - w_est) + ke w_cmd`` (``Kp = p.actuator.Kp``,
     :func:`motor.velocity_servo`) drives the DC-motor model (:func:`motor.motor_outputs`: voltage
     saturation at the battery, the driver's current limit, friction, the capstan's 3 N m slip
     limit as a torque clip), whose joint torque drives the plant for one step.

Rotor inertia
-------------
The transmission is rigid (motor angle ``= G q2``; the capstan's slip is modelled only as the
torque clip), so the rotor's inertia acts on q2 as the reflected inertia ``J G^2``
(:func:`motor.reflected_inertia`, 1.53e-4 kg m^2 for the DCX22L at 12.5:1). It is added
*exactly* as joint armature on the q2 dof: on the ``mjx`` plant through
``mx.replace(dof_armature=...)`` on the step's model; on the ``ideal`` plant by the same
replacement on the tree's model, whose mass matrix (MJX ``crb``) then carries ``J G^2`` on the q2
diagonal, integrated with the ideal plant's RK4 (:func:`plants.dp_ideal_accel`). The armature is
a traced value (the motor's ``rotor_inertia`` and ``gear``); the derived fields MJX does not
recompute (``dof_invweight0``) only scale the mjx plant's contact softness (dp.model.apply_params).
The controller's own model does not include it: the controller's acceleration output does not
depend on H22 (rows 0-1 of eq. 4.22), only its torque does, which motor mode does not use.

Findings that shape the defaults (numbers in ``tests/test_motor_loop.py``)
--------------------------------------------------------------------------
* **Servo gain.** ``V = Kp_V (w_cmd - w_est) + ke w_cmd`` with ``Kp_V = motor.servo_gain(p.actuator)``.
  The model files read the thesis's ``Kp = 0.008`` as PWM duty per motor rad/s (``Kp_units =
  "duty"``: 0.192 V/(rad/s) on 24 V), because read literally as V/(rad/s) with the estimated
  DCX22L of :func:`motor.dcx22l_capstan` (kt 14.6 mN m/A, R 0.70 ohm) the servo's velocity
  stiffness at the joint, ``eta G^2 kt (Kp + ke) / R = 0.070 N m s/rad``, is a ~0.13 s time
  constant on idp's crossbar and the loop does not balance with 5 ms of IMU latency (it balances
  from 0.08 V/(rad/s)). ``--set actuator.Kp_units=V`` gives the literal reading.
* **Latency consistency.** The momentum ``L = H11 q1d + H12 q2d`` must not mix samples of
  different ages: with ``q1, q1d`` 5 ms late and ``q2d`` exact the loop is unstable even in torque
  mode. The thesis's motor-velocity estimate (``q2d_source="motor"``: 400 rad/s Butterworth,
  ~3.5 ms group delay) lags about as much as the IMU, which is what makes the latency harmless.
* **One observer at a time.** For a rigid robot an IMU offset and a CoM offset are the same error
  (``c_x`` moves by ``h q_o``) seen through the same innovation ``Ld - dL/dt``: enabling both
  would compensate it twice, so :class:`LoopOptions` refuses it.

The plant's step ``p.sim.dt`` must equal ``control_dt / substeps`` (the servo and the encoders
run at every plant step).

Static options are a hashable :class:`LoopOptions`; traced numbers a :class:`SensorParams`
pytree (plus the model parameters ``p``, ``ctrl_params`` and the :class:`motor.DCMotor`).
Divergence is reported per rollout (``balanced``), never as a silent NaN metric; the model file's
actuator limits are checked in every mode (``within_limits``, :func:`metrics`).

Compiled once per structure
---------------------------
:class:`LoopSpec` is the static description of a run (plant kind, controller kind, options,
rates, swept keys, and the two MJCF models *by value*: :class:`~skippy_jax.dp.model.DPModel`
hashes by its XML). :func:`run` is one module-level ``jax.jit`` with the spec static, so a
second call with an equal spec and equal shapes reuses the compiled rollout: nothing compiles
(``tests/test_loop.py`` counts compilations through ``jax.monitoring``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skippy_jax.dp import dynamics as dyn
from skippy_jax.signals import filters
from skippy_jax.signals import faults as flt
from skippy_jax.physics import motor as mot
from skippy_jax.signals import observers as obs
from skippy_jax.dp import plants as pl
from skippy_jax.dp.control import control_law as general_control_law
from skippy_jax._compat import mjx
from skippy_jax.dp.model import DPModel, apply_params, dp_geometry
from skippy_jax.params import Params
from skippy_jax.physics import planar
from skippy_jax.dp.control import controller_params, tc_star

__all__ = ["LoopOptions", "TORQUE", "SensorParams", "Trajectory", "Metrics", "LoopSpec", "closed_loop", "run",
           "metrics", "metrics_dict", "motor_from_params", "armature_dof", "with_armature", "plant_step",
           "true_lean", "LIMITS",
           "DIVERGED_RATE", "json_value", "json_clean", "diverged_elements"]


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """Static options of :func:`closed_loop` (hashable: pass them outside the traced arguments)."""

    actuation: str = "motor"  # "motor" (Sec. 4.4.4) | "torque" (ideal joint torque)
    imu_latency: int = 0  # samples of the controller period (1 ms): 4-6 for the VN-100 (Sec. 4.4.3)
    q2_counts: int | None = filters.AKSIM2_19BIT  # absolute encoder counts/turn; None: exact q2
    motor_counts: int | None = filters.ENX16_COUNTS  # incremental motor encoder; None: exact
    q2d_source: str = "motor"  # "motor": motor-velocity estimate / G; "true": the plant's rate
    velocity_cutoff: float = 400.0  # rad/s, Butterworth of the motor-velocity estimate (Sec. 4.4.3)
    offset_observer: str = "none"  # "none" | "general" (observers.balance_offset_observer) | "rwp" (4.35)
    com_observer: bool = False  # CoM observer (7.9) feeding cx_offset
    armature: bool = True  # motor mode: add the rotor's reflected inertia J G^2 to the q2 dof

    def __post_init__(self):
        if self.actuation not in ("motor", "torque"):
            raise ValueError(f"actuation = {self.actuation!r} is not valid: must be 'motor' or 'torque'")
        if isinstance(self.imu_latency, bool) or not isinstance(self.imu_latency, int) or self.imu_latency < 0:
            raise ValueError(f"imu_latency = {self.imu_latency!r} samples is not valid: must be an int >= 0 "
                             f"(samples of the 1 ms controller period; 4-6 for 4-5.6 ms)")
        if self.q2d_source not in ("motor", "true"):
            raise ValueError(f"q2d_source = {self.q2d_source!r} is not valid: must be 'motor' or 'true'")
        if self.offset_observer not in ("none", "general", "rwp"):
            raise ValueError(f"offset_observer = {self.offset_observer!r} is not valid: must be "
                             f"'none', 'general' or 'rwp'")
        if self.offset_observer != "none" and self.com_observer:
            raise ValueError(
                f"offset_observer = {self.offset_observer!r} with com_observer = True is not valid: for a "
                f"rigid robot an IMU offset q_o and a CoM offset are one error (c_x moves by h q_o) seen "
                f"through the same innovation Ld - dL/dt, so each observer would compensate all of it; "
                f"enable one of them")
        for name in ("q2_counts", "motor_counts"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise ValueError(f"{name} = {v!r} is not valid: must be None or an int > 0 (counts/turn)")


TORQUE = LoopOptions(actuation="torque", q2_counts=None, motor_counts=None, q2d_source="true")
"""Torque mode with ideal sensors and an ideal actuator: the thesis's simulations (Chs. 4-6)."""


class SensorParams(NamedTuple):
    """Traced sensor and observer numbers (a pytree; ``vmap``/``grad`` flow into them)."""

    imu_offset: jax.Array | float = 0.0  # rad, (): constant error added to the IMU's q1 (4.32)
    com_bias: jax.Array | float = 0.0  # m, (): error of the controller's CoM estimate (c_x_hat - c_x, 7.8)
    observer_T: jax.Array | float = obs.T_OBSERVER  # s, (): observers' low-pass time constant (1 rad/s)


class Trajectory(NamedTuple):
    t: jax.Array  # (N,) s, control instants
    y: jax.Array  # (N, 2) rad, true [q1, q2] at each control instant (before the update)
    yd: jax.Array  # (N, 2) rad/s, true rates
    y_ctrl: jax.Array  # (N, 2) rad, what the controller was given (measured, offset-corrected)
    yd_ctrl: jax.Array  # (N, 2) rad/s
    tau: jax.Array  # (N,) N m, joint torque on the plant (mean over the period's plant steps)
    qdd: jax.Array  # (N,) rad/s^2, controller's acceleration output
    voltage: jax.Array  # (N,) V, servo voltage command at the period's last plant step (torque mode: 0)
    max_abs_voltage: jax.Array  # (N,) V, max |servo voltage command| over the period (before saturation)
    current: jax.Array  # (N,) A, motor current at the period's last plant step
    demand_current: jax.Array  # (N,) A, max |motor current| asked of the driver over the period
    demand_voltage: jax.Array  # (N,) V, max |voltage| asked of the battery over the period
    w_cmd: jax.Array  # (N,) rad/s, motor-velocity command
    q_o: jax.Array  # (N,) rad, balance-offset observer's estimate applied (0 without observer)
    cx_o: jax.Array  # (N,) m, CoM observer's estimate applied (0 without observer)
    qc: jax.Array  # (N,) rad, command
    u: jax.Array  # (N,) rad, controller input (4.19)
    qt: jax.Array  # (N,) rad, theoretical response (4.21)
    cx: jax.Array  # (N,) m, controller's (corrected) CoM x
    D: jax.Array  # (N,) D of eq. 6.23
    lean: jax.Array  # (N,) rad, true angle of the CoM about the contact point from the vertical
    contact_gap: jax.Array  # (N,) m, the MJX plant's rolling-contact residual (plants.contact_gap; ideal: 0)


class Metrics(NamedTuple):
    rms_error: jax.Array  # rad, true q2 vs q_t over the whole run
    max_error: jax.Array  # rad
    max_abs_torque: jax.Array  # N m, joint torque (motor mode: after the slip clip)
    max_abs_voltage: jax.Array  # V, servo voltage command before the battery saturation (0 in torque mode)
    max_abs_current: jax.Array  # A
    max_abs_q1: jax.Array  # rad
    balanced: jax.Array  # bool: never fell (|lean| < fall_angle), never diverged (finite)
    within_limits: jax.Array  # bool: every actuator limit of the model file held (LIMITS)
    torque_within_slip: jax.Array  # bool: |joint torque| < actuator.slip_torque (capstan slip)
    voltage_within_battery: jax.Array  # bool: the voltage asked never exceeded actuator.battery
    current_within_limit: jax.Array  # bool: the current asked never exceeded the driver's limit
    diverged: jax.Array  # bool: the state went non-finite, past DIVERGED_RATE or the contact past CONTACT_GAP_TOL (then balanced, within_limits False)


def motor_from_params(p: Params) -> mot.DCMotor:
    """The crossbar actuator of Chs. 4-6 (:func:`motor.dcx22l_capstan`) with every number from
    the model file's ``[actuator]`` (traced leaves): gear, battery, slip limit, kt, R, rotor
    inertia, friction, efficiency, current limit."""
    a = p.actuator
    return mot.dcx22l_capstan(gear=a.gear, battery_voltage=a.battery, current_limit=a.current_limit,
                              R=a.R, slip_torque=a.slip_torque, kt=a.kt, rotor_inertia=a.rotor_inertia,
                              viscous_friction=a.viscous_friction, static_friction=a.static_friction,
                              stiction_velocity=a.stiction_velocity, efficiency=a.efficiency)


def armature_dof(model: DPModel) -> int:
    """Index of the q2 dof in ``model`` (tree: 3; pinned plant: 1; free plant: 3)."""
    jid = mujoco.mj_name2id(model.mj, mujoco.mjtObj.mjOBJ_JOINT, "q2")
    return int(model.mj.jnt_dofadr[jid])


def with_armature(model: DPModel, p: Params, arm):
    """``apply_params(model, p)`` with ``arm`` (kg m^2, traced) added to the q2 dof's armature."""
    mx = apply_params(model, p)
    i = armature_dof(model)
    return mx.replace(dof_armature=mx.dof_armature.at[i].add(jnp.asarray(arm, mx.dof_armature.dtype)))


def plant_step(plant: pl.Plant, p: Params, s, tau2, arm=None):
    """One plant step of ``p.sim.dt`` with joint torque ``tau2`` (N m) and q2 armature ``arm``
    (kg m^2, traced; the exact reflected rotor inertia, module docstring). ``arm=None`` is
    ``plant.step`` (no rotor)."""
    if arm is None:
        return plant.step(plant.model, p, s, tau2)
    if plant.kind == "ideal":
        tree = plant.model
        mx = with_armature(tree, p, arm)
        return pl.rk4_step(lambda y, yd: pl.dp_ideal_accel(tree, p, y, yd, tau2, mx=mx), s, p.sim.dt)
    if plant.kind == "mjx":
        mx = with_armature(plant.model, p, arm)
        d = s.replace(ctrl=jnp.reshape(tau2, (1,)).astype(s.ctrl.dtype))
        return pl.mjx_or_planar_step(plant.model, p, mx, d)
    raise ValueError(f"plant kind {plant.kind!r} is unknown: must be 'ideal' or 'mjx'")


class _Carry(NamedTuple):
    s: object  # plant state
    imu: filters.DelayState  # delayed [q1 + offset, q1d]
    vel: filters.VelocityEstimatorState  # motor-velocity estimator
    w_est: jax.Array  # rad/s, last motor-velocity estimate
    integ: mot.IntegratorState  # joint-velocity command
    off_obs: obs.ObserverState
    com_obs: obs.ObserverState
    q_o: jax.Array  # rad, offset estimate applied
    cx_o: jax.Array  # m, CoM-offset estimate applied
    flt: flt.FaultState | None = None  # the faults' memory (None: no faults)


def closed_loop(plant: pl.Plant, tree: DPModel, p: Params, ctrl_params: Params, contact: str,
                qc, dqc, ddqc, y0=None, *, sensors: SensorParams = SensorParams(),
                motor: mot.DCMotor | None = None, options: LoopOptions = LoopOptions(),
                law: Callable = general_control_law, substeps: int = 5,
                control_dt: float = 1e-3, faults: flt.Faults | None = None) -> Trajectory:
    """Closed loop with sensors, observers and (``options.actuation``) motor or torque actuation.

    Args:
      plant: ``plants.make_plant(p, "ideal" | "mjx")``. tree: the controller's tree
        (``mjcf.build_tree``). p: the plant's parameters; ctrl_params, contact: the controller's
        model (``controller.controller_params``).
      qc, dqc, ddqc: (N,) command at the control rate (rad, rad/s, rad/s^2).
      y0: initial true [q1, q2] (rad); default: balanced lean at ``qc[0]``, at rest.
      sensors: traced sensor numbers (:class:`SensorParams`). motor: the actuator
        (default :func:`motor_from_params`). options: static options (:class:`LoopOptions`).
      law: ``dp.control.control_law`` or ``rwp.control_law`` (same signature).
      substeps: plant (and servo) steps per control period (static; 5 = 5 kHz at 1 kHz).
      control_dt: controller period, s (static).
      faults: sensor faults of thesis Ch. 3 (:class:`skippy_jax.signals.faults.Faults`, traced
        sizes): the IMU's offset, pitch drift (between ``drift_t0`` and ``drift_t1``) and extra
        latency on q1 and q1d; band-limited position error and the CRC-error hold (Table 3.2,
        from a knock of ``knock_g`` at ``knock_t``) on the absolute encoder's q2; missed counts on
        the motor encoder; on the motor (motor mode): the extra friction/stiction ``friction``
        on its shaft and the battery's sag ``battery_sag`` (ohm) in the driver's voltage clip
        (:func:`skippy_jax.signals.faults.friction_profile`, :func:`~skippy_jax.signals.faults.
        battery_at_full_duty`). ``None`` (default): the loop without them (all sizes 0 gives the
        same numbers to rounding: tests/test_faults.py).
    Returns:
      :class:`Trajectory` at the control rate.
    """
    opt = options
    dtype = jnp.result_type(p.contact.radius)
    motor = motor_from_params(p) if motor is None else motor
    gear = motor.gear
    Kp = mot.servo_gain(p.actuator)  # V/(rad/s) (Kp_units: 'V' or PWM 'duty' x battery)
    servo_dt = control_dt / substeps
    Ts = tc_star(tree, ctrl_params, contact)
    lam23 = jnp.where(ctrl_params.control.lambda23 < 0, ctrl_params.control.lambda23, -1.0 / Ts)
    a1, a2 = filters.feedforward_gains(lam23, lam23)
    u = filters.leaning_input(qc, control_dt, Ts, a1, a2, dqc=dqc, ddqc=ddqc)
    qt = filters.theoretical_response(qc, control_dt, ctrl_params.control.lambda4)
    mxc = apply_params(tree, ctrl_params)
    if opt.offset_observer == "rwp":
        rwc = dyn.rwp_constants(tree, ctrl_params)
    g = ctrl_params.sim.gravity
    m_ctrl = dyn.total_mass(mxc)
    arm = mot.reflected_inertia(motor) if (opt.actuation == "motor" and opt.armature) else None

    if y0 is None:
        lean = dyn.dp_balanced_lean(tree, p, qc[0])
        y0 = jnp.stack([lean, jnp.asarray(qc[0], lean.dtype)])
    s0 = plant.init(p, y0[0], y0[1])

    imu_f = filters.delay_line(opt.imu_latency)
    vel_f = filters.velocity_estimator(fs=1.0 / servo_dt, cutoff_rad_s=opt.velocity_cutoff)
    integ_f = mot.acceleration_integrator(control_dt)
    servo_f = mot.velocity_servo()
    off_f = obs.rwp_offset_observer() if opt.offset_observer == "rwp" else obs.balance_offset_observer()
    com_f = obs.com_observer()
    servo0 = servo_f.init((), dtype)
    needs_estimate = opt.actuation == "motor" or opt.q2d_source == "motor"

    def q2_meas(q2):
        return q2 if opt.q2_counts is None else filters.quantise(q2, opt.q2_counts)

    def qm_meas(q2):
        qm = gear * q2  # rigid transmission: motor angle from the joint angle
        return qm if opt.motor_counts is None else filters.quantise(qm, opt.motor_counts)

    y_init, yd_init = plant.observe(plant.model, s0)
    zero = jnp.zeros((), dtype)
    fz = faults
    imu_off0 = sensors.imu_offset if fz is None else sensors.imu_offset + fz.imu_offset
    imu_x0 = jnp.stack([y_init[0] + imu_off0, yd_init[0]]).astype(dtype)
    n_steps = qc.shape[0]
    if fz is not None:
        xd_init, xd_update = flt.traced_delay(int(np.ceil(flt.MAX_EXTRA_LATENCY / control_dt - 1e-9)))
        key = flt._key(fz)
        f_xs = (flt.band_noise(jax.random.fold_in(key, 1), n_steps, control_dt, fz.encoder_noise,
                               fz.noise_hz).astype(dtype),
                flt.uniform_draws(fz, n_steps, 2).astype(dtype), jnp.arange(n_steps))
        fstate0 = flt.FaultState(held=jnp.asarray(q2_meas(y_init[1]), dtype), hold_until=jnp.asarray(-1.0, dtype),
                                 imu=xd_init(imu_x0), drift=zero, count_err=zero,
                                 prev=jnp.asarray(y_init[1], dtype))
    else:
        f_xs, fstate0 = None, None
    carry0 = _Carry(
        s=s0,
        imu=imu_f.init(imu_x0),
        vel=vel_f.init(qm_meas(y_init[1]).astype(dtype)),
        w_est=zero,
        integ=integ_f.init(jnp.asarray(yd_init[1], dtype)),
        off_obs=off_f.init(zero), com_obs=com_f.init(zero), q_o=zero, cx_o=zero, flt=fstate0)

    def sensor_faults(fs: flt.FaultState, y, q1x, fx):
        """Ch. 3's faults on the measurements (module doc of skippy_jax.signals.faults): the
        IMU's drift and extra latency on [q1, q1d] (its offset is in ``q1x`` already), the
        position error and the CRC-error hold on q2, the missed counts' update."""
        noise_k, u_k, k = fx
        t = k * control_dt
        q1x = q1x.at[0].add(fs.drift)
        imu_b, q1m = xd_update(fs.imu, q1x, fz.imu_latency / control_dt)
        shock = jnp.where(jnp.abs(t - fz.knock_t) < 0.5 * control_dt, fz.knock_g, 0.0)  # the period nearest knock_t
        q2s, held, until = flt.hold_step(fs.held, fs.hold_until, q2_meas(y[1] + noise_k), t,
                                         flt.crc_error_duration(shock, fz.crc_scale))
        growing = (t >= fz.drift_t0) & (t < fz.drift_t1)
        drift = flt.drift_step(fs.drift, growing, fz.imu_drift, control_dt)
        turns = gear * (y[1] - fs.prev) / (2.0 * np.pi)
        cerr = flt.missed_counts_step(fs.count_err, turns, u_k, fz.missed_counts,
                                      opt.motor_counts or filters.ENX16_COUNTS)
        return flt.FaultState(held=held, hold_until=until, imu=imu_b, drift=drift, count_err=cerr,
                              prev=jnp.asarray(y[1], fs.prev.dtype)), q1m, q2s

    def period(c: _Carry, xs):
        uk, fx = xs if fz is not None else (xs, None)
        y, yd = plant.observe(plant.model, c.s)
        # 1. sensors
        if fz is None:
            imu, q1m = imu_f.update(c.imu, jnp.stack([y[0] + sensors.imu_offset, yd[0]]))
            q2s, fstate = q2_meas(y[1]), None
        else:
            imu, q1x = imu_f.update(c.imu, jnp.stack([y[0] + imu_off0, yd[0]]))
            fstate, q1m, q2s = sensor_faults(c.flt, y, q1x, fx)
        q2d_m = c.w_est / gear if opt.q2d_source == "motor" else yd[1]
        y_c = jnp.stack([q1m[0] - c.q_o, q2s])
        yd_c = jnp.stack([q1m[1], q2d_m])
        # 2-3. controller (the CoM error enters as a wrong model CoM: cx_hat = cx + com_bias)
        out = law(tree, ctrl_params, y_c, yd_c, uk, Ts, contact=contact, mx=mxc, lam23=lam23,
                  cx_offset=c.cx_o - sensors.com_bias)
        ok = jnp.isfinite(out.tau) & jnp.isfinite(out.qdd)
        tau_c = jnp.where(ok, out.tau, 0.0)
        qdd_c = jnp.where(ok, out.qdd, 0.0)
        # observers: new estimates are applied from the next period on
        off_obs, q_o = c.off_obs, c.q_o
        if opt.offset_observer == "general":
            k = obs.ld_q1_sensitivity(tree, ctrl_params, y_c, contact=contact, mx=mxc)
            off_obs, q_o = off_f.update(c.off_obs, out.L, out.Ld, c.q_o, k, sensors.observer_T, control_dt)
        elif opt.offset_observer == "rwp":
            off_obs, q_o = off_f.update(c.off_obs, q1m[0], yd_c[0], yd_c[1], rwc.Tc, rwc.G_omega,
                                        sensors.observer_T, control_dt)
        com_obs, cx_o = c.com_obs, c.cx_o
        if opt.com_observer:
            # Ld was computed with cx_offset = cx_o - com_bias subtracted; the observer's "applied"
            # is its own estimate cx_o (the bias is the unknown it must find).
            com_obs, cx_o = com_f.update(c.com_obs, out.L, out.Ld, c.cx_o, m_ctrl, g,
                                         sensors.observer_T, control_dt)
        q_o = jnp.where(jnp.isfinite(q_o), q_o, 0.0)
        cx_o = jnp.where(jnp.isfinite(cx_o), cx_o, 0.0)

        # 4. actuation over the period's plant steps (the encoders are read at every step)
        if opt.actuation == "torque":
            integ, w_cmd = c.integ, zero
        else:
            integ, w_cmd = integ_f.update(c.integ, qdd_c, gear)

        def sub(sc, _):
            s, vel, w_est = sc
            ys, yds = plant.observe(plant.model, s)
            if needs_estimate:
                qm = qm_meas(ys[1]) if fz is None else qm_meas(ys[1]) + fstate.count_err
                vel, w_est = vel_f.update(vel, qm)
            if opt.actuation == "torque":
                tau, V, cur = tau_c, zero, zero
                # what the model's motor would have to give for this ideal torque (quasi-static)
                i_dem, v_dem = _torque_demand(motor, tau, gear * yds[1])
            else:
                _, V = servo_f.update(servo0, w_cmd, w_est, motor, Kp=Kp)
                if fz is None:
                    mo = mot.motor_outputs(motor, V, gear * yds[1])
                else:  # friction/stiction added on the shaft, the battery's clip sagging with the current
                    wm = gear * yds[1]
                    vb = flt.battery_at_full_duty(motor.battery_voltage, fz.battery_sag, motor.R,
                                                  jnp.where(V >= 0, 1.0, -1.0) * motor.ke * wm,
                                                  motor.current_limit, motor.clip_width)
                    fr = flt.friction_profile(fz.friction, motor.static_friction, motor.viscous_friction, wm)
                    mo = mot.motor_outputs(motor, V, wm, battery=vb, extra_friction=fr)
                tau, cur = mo.torque, mo.current
                i_dem, v_dem = mo.current, V
            s = plant_step(plant, p, s, tau, arm)
            return (s, vel, w_est), (tau, V, cur, jnp.abs(i_dem), jnp.abs(v_dem))

        (s, vel, w_est), (taus, vs, cur, idem, vdem) = jax.lax.scan(sub, (c.s, c.vel, c.w_est), None,
                                                                   length=substeps)
        rec = (y, yd, y_c, yd_c, jnp.mean(taus), qdd_c, vs[-1], jnp.max(jnp.abs(vs)), cur[-1],
               jnp.max(idem), jnp.max(vdem), w_cmd, c.q_o, c.cx_o, out.cx, out.D, pl.contact_gap(plant, p, c.s))
        return _Carry(s=s, imu=imu, vel=vel, w_est=w_est, integ=integ, off_obs=off_obs,
                      com_obs=com_obs, q_o=q_o, cx_o=cx_o, flt=fstate), rec

    _, rec = jax.lax.scan(jax.checkpoint(period), carry0, u if fz is None else (u, f_xs))
    (y, yd, y_c, yd_c, tau, qdd, V, Vmax, cur, idem, vdem, w_cmd, q_o, cx_o, cx, D, gap) = rec
    t = jnp.arange(qc.shape[0]) * control_dt
    lean = jax.vmap(lambda yk: true_lean(tree, p, yk))(y)
    return Trajectory(t=t, y=y, yd=yd, y_ctrl=y_c, yd_ctrl=yd_c, tau=tau, qdd=qdd, voltage=V,
                           max_abs_voltage=Vmax, current=cur, demand_current=idem,
                      demand_voltage=vdem, w_cmd=w_cmd, q_o=q_o, cx_o=cx_o,
                           qc=jnp.asarray(qc), u=u, qt=qt, cx=cx, D=D, lean=lean, contact_gap=gap)


def true_lean(tree: DPModel, p: Params, y) -> jax.Array:
    """The CoM's angle (rad) about the contact point from the vertical at the plant state ``y``
    (the fall indicator of :func:`metrics`: q1 is no measure of falling on a wheel)."""
    mx = apply_params(tree, p)
    geo = dp_geometry(p)
    q, _ = dyn.dp_full_q(geo.r, y, jnp.zeros_like(y))
    c = planar.tree_com(mx, q)  # mjx.kinematics' CoM in closed form (physics.planar)
    r = geo.r * y[0]
    return jnp.arctan2(c[0] + r * jnp.cos(geo.alpha), c[1] + r * jnp.sin(geo.alpha))


def _torque_demand(motor: mot.DCMotor, tau, motor_velocity):
    """(current A, voltage V) the motor needs to give joint torque ``tau`` (N m) at
    ``motor_velocity`` (rad/s): i = tau / (eta G kt), V = R i + ke w (quasi-static, no friction)."""
    i = tau / (motor.efficiency * motor.gear * motor.kt)
    return i, motor.R * i + motor.ke * motor_velocity


LIMITS = {
    "torque_within_slip": ("actuator.slip_torque", "N m"),
    "voltage_within_battery": ("actuator.battery", "V"),
    "current_within_limit": ("actuator.current_limit", "A"),
}
"""Each limit flag of :class:`Metrics`: (the model value it checks, its unit)."""


DIVERGED_RATE = 1e3
"""rad/s: a joint rate beyond this counts as divergence (:func:`metrics`): ten times the fastest the
crossbar motor can drive the joint (DCX22L, 10,800 rpm = 1131 rad/s through 12.5:1 = 90 rad/s);
a run past it has left the physics it models, so it is reported as diverged, never as a number."""

CONTACT_GAP_TOL = 1e-3
"""m: the MJX plant's rolling-contact residual (:func:`plants.contact_gap`, the foot's distance
from the plane less its radius) beyond which a run counts as diverged: a foot 1 mm off the plane
has left the rolling contact that the controller's model (and the ideal plant) assume, and 1 mm
sunk in is ~250 times the contact's static compression (a few micrometres), a broken contact
solve. The ideal plant's residual is 0 by construction."""


def metrics(tr: Trajectory, motor: mot.DCMotor | None = None, fall_angle: float = 1.0,
            t_from: float = 0.0) -> Metrics:
    """Run metrics (DESIGN.md ``skippy simulate`` keys). ``t_from`` (s, static) skips an initial
    transient in the error metrics (0: the whole run, the contract's definition).

    ``motor`` (the run's actuator, :func:`motor_from_params`) gives the limits: the joint torque
    against the capstan's slip torque, the voltage and current asked of the battery and the driver
    (motor mode: the servo's command and the motor current; torque mode: what the model's motor
    would need for the ideal torque at the joint's speed). A limit counts as broken when the
    demand reached it (motor mode: the clip or the saturation was active). ``motor=None``: no
    limits (all flags True).
    """
    sel = tr.t >= t_from
    e = jnp.where(sel, tr.y[:, 1] - tr.qt, 0.0)
    finite = (jnp.all(jnp.isfinite(tr.y)) & jnp.all(jnp.isfinite(tr.yd)) & jnp.all(jnp.isfinite(tr.tau))
              & jnp.all(jnp.isfinite(tr.max_abs_voltage)))
    diverged = (~finite | ~(jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.yd), tr.yd, 0.0))) < DIVERGED_RATE)
                | ~(jnp.max(jnp.abs(tr.contact_gap)) < CONTACT_GAP_TOL))
    e = jnp.where(jnp.isfinite(e), e, 0.0)
    n = jnp.maximum(jnp.sum(sel), 1)
    max_q1 = jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.y[:, 0]), tr.y[:, 0], jnp.inf)))
    max_lean = jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.lean), tr.lean, jnp.inf)))
    max_tau = jnp.max(jnp.abs(tr.tau))
    yes = jnp.ones((), bool)
    if motor is None:
        slip_ok = volt_ok = cur_ok = yes
    else:
        tol = 1.0 - 1e-6  # a clip at the limit counts as reaching it
        slip = motor.output_torque_limit
        slip_ok = yes if slip is None else ~(max_tau >= tol * slip)
        volt_ok = ~(jnp.max(tr.demand_voltage) >= tol * motor.battery_voltage)
        cur_ok = ~(jnp.max(tr.demand_current) >= tol * motor.current_limit)
    nan = jnp.asarray(jnp.nan, tr.y.dtype)

    def number(x):  # a diverged run's numbers are NaN (JSON null), never a finite-looking value
        return jnp.where(diverged, nan, x)

    return Metrics(rms_error=number(jnp.sqrt(jnp.sum(e**2) / n)), max_error=number(jnp.max(jnp.abs(e))),
                   max_abs_torque=number(max_tau),
                   max_abs_voltage=number(jnp.max(tr.max_abs_voltage)),
                   max_abs_current=number(jnp.max(jnp.abs(tr.current))), max_abs_q1=number(max_q1),
                   balanced=~diverged & (max_lean < fall_angle),
                   within_limits=~diverged & slip_ok & volt_ok & cur_ok, torque_within_slip=slip_ok,
                   voltage_within_battery=volt_ok, current_within_limit=cur_ok, diverged=diverged)


def json_value(v):
    """One metric as JSON: a number, a bool, or a list per batch element; NaN and infinities become
    None (JSON null): a non-finite value never reaches a metrics file as a number."""
    a = np.asarray(v)
    if not np.issubdtype(a.dtype, np.floating):  # bools, integers, strings: as they are
        return a.tolist()
    f = a.astype(float).tolist()
    if a.ndim == 0:
        return f if np.isfinite(f) else None
    return np.where(np.isfinite(a), np.asarray(f, dtype=object), None).tolist()


def json_clean(v):
    """A JSON document with every non-finite float (Python or NumPy) replaced by None, recursively."""
    if isinstance(v, dict):
        return {k: json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def diverged_elements(m) -> list[int]:
    """The batch elements (indices) whose run diverged (``m.diverged``); ``[0]`` or ``[]`` for one run."""
    return np.flatnonzero(np.atleast_1d(np.asarray(m.diverged))).tolist()


def metrics_dict(m) -> dict:
    """Any metrics NamedTuple as JSON numbers (lists per batch element; non-finite: None)."""
    return {k: json_value(v) for k, v in m._asdict().items()}


# --------------------------------------------------------------------------------------------
# One jitted rollout per structure
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """The static description of a closed-loop run; equal specs (by value) share one compilation.

    plant, tree: the plant's and the controller's MJCF models (:class:`DPModel`, hash by XML);
    plant_kind: "ideal" | "mjx"; controller: "point" | "rolling" | "slope" | "rwp"; options:
    :class:`LoopOptions`; substeps, control_dt: plant steps per control period, period (s);
    sweep: the dotted keys a batch varies (empty: one run).
    """

    plant: DPModel
    tree: DPModel
    plant_kind: str
    controller: str
    options: LoopOptions = TORQUE
    substeps: int = 5
    control_dt: float = 1e-3
    sweep: tuple[str, ...] = ()


def _law(controller: str):
    if controller == "rwp":
        from skippy_jax.dp import rwp

        return rwp.control_law
    return general_control_law


def _one(spec: LoopSpec, p: Params, qc, dqc, ddqc, sensors: SensorParams):
    plant = pl.plant_from_model(spec.plant_kind, spec.plant)
    pc, contact = controller_params(p, spec.controller)
    motor = motor_from_params(p)
    tr = closed_loop(plant, spec.tree, p, pc, contact, qc, dqc, ddqc, sensors=sensors, motor=motor,
                     options=spec.options, law=_law(spec.controller), substeps=spec.substeps,
                     control_dt=spec.control_dt)
    return tr, metrics(tr, motor), tc_star(spec.tree, pc, contact)


@functools.partial(jax.jit, static_argnames=("spec",))
def run(spec: LoopSpec, p: Params, qc, dqc, ddqc, sensors: SensorParams = SensorParams(), sweep=None):
    """(Trajectory, Metrics, Tc*) of one run, or of a batch: ``sweep`` (B, K) holds the values of
    ``spec.sweep``'s K dotted keys per batch element (one vmapped call). Jitted once per spec."""
    if not spec.sweep:
        return _one(spec, p, qc, dqc, ddqc, sensors)

    def element(v):
        pp = p
        for i, k in enumerate(spec.sweep):
            pp = pp.set(k, v[i])
        return _one(spec, pp, qc, dqc, ddqc, sensors)

    return jax.vmap(element)(sweep)
