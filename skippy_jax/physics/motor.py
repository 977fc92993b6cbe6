"""The `motor` actuation chain (Sec. 4.4.4) as pure pieces: DC motor, velocity servo, integrator.

The chain, as run on the robots' Brain: the 1 kHz balance controller outputs the joint
acceleration; :func:`acceleration_integrator` integrates it to a joint-velocity command and
multiplies by the gear ratio to a motor-velocity command; the 5 kHz :func:`velocity_servo` turns
the velocity error into a voltage (``Kp = 0.008 V/(rad/s)`` plus back-EMF feed-forward); the
driver applies it, saturated at the battery voltage and current-limited; :func:`motor_torque`
gives the torque at the joint. The rollout that wires these together lives elsewhere.

Gear convention
---------------
``gear`` is the motor displacement per unit of joint displacement, ``G = dq_m / dq_joint``:
``q_m = G q_joint``, ``dq_m = G dq_joint`` (Sec. 4.4.4: "multiplied by the gear ratio G to
transform it into motor velocity"), ``tau_joint = G eta tau_motor`` and the reflected inertia is
``J_rotor G^2``. For the capstan drives ``G = 12.5`` (Ch.4-5) or 12 (Ch.6), rad/rad; for
Skippy's 4 mm-lead ball screw ``G = 2 pi / lead = 1570.8 rad/m``, so the nut force is in N, the
nut position in m and the reflected inertia is a mass in kg (about 18 kg). (The inverse,
joint displacement per motor radian, is 1/12.5 rad/rad or lead/2 pi = 0.637 mm/rad.)

Units of the DCMotor fields are SI, at the motor shaft unless said otherwise.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from skippy_jax.signals.filters import Filter

Array = jax.Array
ArrayLike = Any

__all__ = [
    "servo_gain",
    "DCMotor",
    "MotorOutputs",
    "ServoState",
    "IntegratorState",
    "dcx22l_capstan",
    "dcx32l_ballscrew",
    "screw_gear",
    "rpm_per_volt_to_kt",
    "smooth_clip",
    "applied_voltage",
    "motor_outputs",
    "motor_torque",
    "friction_torque",
    "reflected_inertia",
    "motor_velocity",
    "velocity_servo",
    "acceleration_integrator",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DCMotor:
    """A brushed DC motor, its driver and its transmission (numbers are traced pytree leaves).

    ``output_torque_limit = None`` means no limit (the ball screw); ``clip_width`` is a static
    option: the smoothing width of the saturations as a fraction of each limit.
    """

    kt: ArrayLike  # N m/A, (): torque constant
    ke: ArrayLike  # V s/rad, (): back-EMF constant (= kt in SI units)
    R: ArrayLike  # ohm, (): terminal resistance
    rotor_inertia: ArrayLike  # kg m^2, (): rotor (+ capstan/screw) inertia at the motor shaft
    viscous_friction: ArrayLike  # N m s/rad, (): at the motor shaft
    static_friction: ArrayLike  # N m, (): Coulomb/stiction level at the motor shaft
    stiction_velocity: ArrayLike  # rad/s, (): motor speed over which friction reaches its level
    battery_voltage: ArrayLike  # V, (): the driver saturates the voltage at +-this
    current_limit: ArrayLike  # A, (): the driver's active current limit
    gear: ArrayLike  # motor rad per joint rad (capstan) or per nut m (screw), ()
    efficiency: ArrayLike  # 1, (): transmission efficiency (0, 1]
    output_torque_limit: ArrayLike | None = None  # N m (N for the screw), (): e.g. capstan slip
    clip_width: float = dataclasses.field(default=0.01, metadata=dict(static=True))

    def replace(self, **kw) -> "DCMotor":
        return dataclasses.replace(self, **kw)


def rpm_per_volt_to_kt(kn_rpm_per_v: float) -> float:
    """Torque constant (N m/A = V s/rad) from a speed constant (rpm/V): ``kt = 60/(2 pi kn)``."""
    return 60.0 / (2.0 * math.pi * kn_rpm_per_v)


def screw_gear(lead):
    """Motor rad per nut m of a ball screw, ``G = 2 pi / lead`` (rad/m; lead in m, traced or not)."""
    return 2.0 * math.pi / lead


def dcx22l_capstan(gear: float = 12.5, battery_voltage: float = 18.0,
                   current_limit: float = 30.0, R: float = 0.70,
                   slip_torque: float = 3.0, *, kt: float = 0.0146, rotor_inertia: float = 9.82e-7,
                   viscous_friction: float = 1e-7, static_friction: float = 1.5e-3,
                   stiction_velocity: float = 1.0, efficiency: float = 0.95) -> DCMotor:
    """Crossbar actuator of Chs. 4-6: Maxon DCX22L GB KL 18 V, friction capstan, Pololu G2 24v13.

    The double-pendulum model files hold these numbers in ``[actuator]`` (with these notes) and
    :func:`skippy_jax.dp.loop.motor_from_params` passes them all in; the defaults here are
    the same numbers, for use without a model file (tests/test_model_data.py checks they agree).

    Numbers and sources:

    * rotor inertia 9.82 g cm^2 = 9.82e-7 kg m^2: maxon data sheet as quoted by a public project
      (DESIGN.md table); nominal torque 32.2 mN m, nominal speed 10,800 rpm (same source; used
      only to estimate kt and R below).
    * kt = ke = 14.6 mN m/A (speed constant ~654 rpm/V): ESTIMATE, not found publicly. An 18 V
      winding reaching ~11,800 rpm no-load (nominal speed + ~1000 rpm droop at nominal torque,
      typical of this size) gives 11,800/18 = 654 rpm/V.
    * R = 0.70 ohm: ESTIMATE, from a speed/torque gradient of ~30 rpm/mN m typical of DCX22L:
      ``R = gradient * kt^2 = 3142 rad/s/(N m) * 0.0146^2 = 0.67 ohm``. A parameter.
    * friction: static 1.5 mN m (no-load current ~0.1 A * kt), viscous 1e-7 N m s/rad:
      ESTIMATES (motor + capstan).
    * gear 12.5 (Sec. 4.4.1, Chs. 4-5), 12 in Ch.6 (Sec. 6.1.6). Capstan efficiency 0.95:
      ESTIMATE (rolling friction drive).
    * slip limit 3 N m at the drive wheel (120 N pressing force, Sec. 4.4.1).
    * driver: Pololu G2 24v13, 13 A continuous, 30 A default active current limit (vendor page).
    * battery 18 V: the thesis does not give the Head's supply; the motor's nominal voltage is
      used. A parameter.
    * inductance not known; a motor of this size has L/R ~ 0.1 ms, below the 0.2 ms physics step,
      which is why the electrical model is quasi-static.
    """
    return DCMotor(
        kt=kt,
        ke=kt,
        R=R,
        rotor_inertia=rotor_inertia,
        viscous_friction=viscous_friction,
        static_friction=static_friction,
        stiction_velocity=stiction_velocity,
        battery_voltage=battery_voltage,
        current_limit=current_limit,
        gear=gear,
        efficiency=efficiency,
        output_torque_limit=slip_torque,
    )


def dcx32l_ballscrew(lead: float = 0.004, battery_voltage: float = 24.0,
                     current_limit: float = 50.0, R: float = 0.35) -> DCMotor:
    """Skippy's main actuator (Sec. 7.1.8): Maxon DCX32L GB KL 24 V on a 4 mm-lead ball screw.

    Numbers and sources:

    * speed constant 350 rpm/V -> kt = ke = 27.3 mN m/A; rotor inertia 72.8 g cm^2 =
      7.28e-6 kg m^2; nominal current 4.12 A; terminal inductance 0.034 mH: maxon data sheet as
      quoted by a public project (DESIGN.md table; good).
    * R: that source quotes 0.108 ohm, which implies a 222 A stall current at 24 V; 0.3-0.4 ohm is
      typical of this size. Default 0.35 ohm (UNCERTAIN: a parameter; show its effect).
      L/R = 0.034 mH / 0.35 ohm = 0.1 ms < the 0.2 ms physics step: inductance neglected.
    * ball screw Misumi BSSC1004, 10 mm diameter, 4 mm lead (Sec. 7.1.8): ``gear = 2 pi/lead =
      1570.8 rad/m``; efficiency 0.9 (ESTIMATE, typical of ball screws); no slip limit (None).
    * friction: static 5 mN m at the motor (no-load current ~0.1 A plus the screw and coupler;
      ESTIMATE: the thesis names the main motor's stiction as significant, Sec. 7.4); viscous
      2e-6 N m s/rad (ESTIMATE).
    * driver: Pololu G2 24v21 (Sec. 7.1.8), 21 A continuous; its default current limit of 50 A is
      an UNVERIFIED ESTIMATE (the 24v13's is 30 A, vendor page). A parameter.
    * battery 24 V nominal (the motor's winding voltage; a 6S LiPo is 22.2-25.2 V). A parameter.

    Reflected inertia ``J G^2 = 7.28e-6 * 1570.8^2 = 17.96 kg`` at the nut (DESIGN.md: ~18 kg).
    """
    kt = rpm_per_volt_to_kt(350.0)  # 0.02728 N m/A
    return DCMotor(
        kt=kt,
        ke=kt,
        R=R,
        rotor_inertia=7.28e-6,
        viscous_friction=2e-6,
        static_friction=5e-3,
        stiction_velocity=1.0,
        battery_voltage=battery_voltage,
        current_limit=current_limit,
        gear=screw_gear(lead),
        efficiency=0.9,
        output_torque_limit=None,
    )


# --------------------------------------------------------------------------------------------
# Electrical and mechanical model
# --------------------------------------------------------------------------------------------


def smooth_clip(x: ArrayLike, limit: ArrayLike, width: float = 0.01) -> Array:
    """Clip ``x`` to ``[-limit, limit]`` with softplus corners ``width * limit`` wide.

    ``x - sp(x - limit) + sp(-x - limit)``, ``sp(z) = w log(1 + exp(z/w))``: odd, strictly increasing,
    strictly inside ``(-limit, limit)``, within ``w log 2`` of a hard clip everywhere, and equal
    to ``x`` inside and to ``+-limit`` outside up to ``w exp(-d/w)`` at a distance ``d`` from the
    corner; its gradient is never exactly 0 near the corner (unlike ``jnp.clip``). ``logaddexp``
    keeps it free of overflow and NaN gradients. An infinite limit passes ``x`` through (the
    arithmetic runs on a finite stand-in so that no inf/inf NaN reaches the gradient).

    Args: x (any unit, any shape); limit (> 0, unit of x, broadcastable; may be inf); width
    (static, fraction of the limit).
    """
    x = jnp.asarray(x)
    limit = jnp.asarray(limit)
    finite = jnp.isfinite(limit)
    lim = jnp.where(finite, limit, 1.0)
    w = width * lim

    def sp(z):
        return w * jnp.logaddexp(0.0, z / w)

    # x - sp(x - lim) = lim - sp(lim - x) (sp(z) - sp(-z) = z). Written so that the large terms
    # never cancel: for x >= 0 the big one is sp(lim - x) -> 0 as x grows, mirrored for x < 0
    # (else |x| >> lim loses eps*|x| of absolute accuracy). Both branches are finite everywhere,
    # so the where is gradient-safe.
    pos = lim - sp(lim - x) + sp(-x - lim)
    neg = -lim + sp(lim + x) - sp(x - lim)
    clipped = jnp.where(x >= 0, pos, neg)
    return jnp.where(finite, clipped, x)


def applied_voltage(motor: DCMotor, voltage: ArrayLike) -> Array:
    """Driver output voltage: the command saturated at +-battery voltage (V)."""
    return smooth_clip(voltage, motor.battery_voltage, motor.clip_width)


def friction_torque(motor: DCMotor, motor_velocity: ArrayLike) -> Array:
    """Friction at the motor shaft opposing motion, N m: ``b w + tau_s tanh(w / w_s)``.

    Smooth Coulomb friction: below ``stiction_velocity`` it acts as a stiff damper
    ``tau_s/w_s`` (N m s/rad), which approximates sticking without a discontinuity (true
    stick-slip needs the applied torque and is left to the plant). With the defaults the damper is
    ``<= 5e-3`` N m s/rad, stable for an explicit 0.2 ms step down to a motor-side inertia of
    ``c dt / 2 = 5e-7 kg m^2``.
    """
    w = jnp.asarray(motor_velocity)
    return motor.viscous_friction * w + motor.static_friction * jnp.tanh(w / motor.stiction_velocity)


class MotorOutputs(NamedTuple):
    torque: Array  # N m at the joint (N at the nut), shape of the inputs: what drives the plant
    current: Array  # A: motor current after the driver's limit
    voltage: Array  # V: voltage applied by the driver (saturated command)
    motor_torque: Array  # N m at the motor shaft: kt i - friction (before gear and efficiency)


def motor_outputs(motor: DCMotor, voltage: ArrayLike, motor_velocity: ArrayLike, *,
                  battery: ArrayLike | None = None, extra_friction: ArrayLike | None = None) -> MotorOutputs:
    """Quasi-static DC-motor model with driver and transmission (Sec. 4.4.4).

    1. ``V_a = clip(V, +-V_battery)``  (PWM duty limited to 100 %);
    2. ``i = clip((V_a - ke w)/R, +-i_max)``  (driver's active current limit);
       inductance neglected: ``L/R ~ 0.1 ms`` is below the 0.2 ms physics step;
    3. ``tau_m = kt i - b w - tau_s tanh(w/w_s)``  (at the motor shaft);
    4. ``tau = clip(G eta tau_m, +-tau_max)``  (at the joint; capstan slip limit, none for the
       screw). Efficiency multiplies in both power directions (a simplification).

    Clips are :func:`smooth_clip` (gradients survive the limits).

    Args:
      motor: :class:`DCMotor`.
      voltage: commanded voltage, V, any shape.
      motor_velocity: motor shaft speed, rad/s (``= gear * joint velocity``), same shape.
      battery: the voltage limit of step 1 (V) instead of ``motor.battery_voltage`` (a sagging
        battery: :func:`skippy_jax.signals.faults.battery_at_full_duty`); None: the motor's.
      extra_friction: N m at the motor shaft, subtracted in step 3 besides the motor's own
        (:func:`skippy_jax.signals.faults.friction_profile`); None: none.
    """
    w = jnp.asarray(motor_velocity)
    if battery is None:
        va = applied_voltage(motor, voltage)
    else:
        va = smooth_clip(voltage, battery, motor.clip_width)
    i = smooth_clip((va - motor.ke * w) / motor.R, motor.current_limit, motor.clip_width)
    tau_m = motor.kt * i - friction_torque(motor, w)
    if extra_friction is not None:
        tau_m = tau_m - extra_friction
    tau = motor.gear * motor.efficiency * tau_m
    if motor.output_torque_limit is not None:  # None: no limit (an empty pytree leaf)
        tau = smooth_clip(tau, motor.output_torque_limit, motor.clip_width)
    return MotorOutputs(torque=tau, current=i, voltage=va, motor_torque=tau_m)


def motor_torque(motor: DCMotor, voltage: ArrayLike, motor_velocity: ArrayLike) -> Array:
    """Torque at the joint (N m; N at Skippy's nut) for a commanded voltage (V) and motor speed
    (rad/s): ``motor_outputs(...).torque``."""
    return motor_outputs(motor, voltage, motor_velocity).torque


def reflected_inertia(motor: DCMotor) -> Array:
    """Rotor inertia reflected to the joint, ``J_rotor G^2``: kg m^2 at a revolute joint, kg at
    the nut (for ``dof_armature``). DCX32L through a 4 mm lead: 17.96 kg."""
    return jnp.asarray(motor.rotor_inertia) * jnp.asarray(motor.gear) ** 2


def motor_velocity(motor: DCMotor, joint_velocity: ArrayLike) -> Array:
    """Motor shaft speed, rad/s, from the joint velocity (rad/s, or m/s at the nut)."""
    return jnp.asarray(motor.gear) * jnp.asarray(joint_velocity)


# --------------------------------------------------------------------------------------------
# Servo and integrator
# --------------------------------------------------------------------------------------------


class ServoState(NamedTuple):
    voltage: Array  # V, (...): the last voltage command (held between servo ticks)


def servo_gain(actuator) -> Array:
    """The velocity servo's voltage gain (V/(rad/s)) from a model's ``[actuator]`` section.

    ``Kp_units = "V"``: ``Kp`` is already V/(rad/s). ``Kp_units = "duty"``: ``Kp`` is the PWM duty
    cycle per motor rad/s and the voltage gain is ``Kp * battery``. Why the second reading exists:
    Sec. 4.4.4 writes "Kp = 0.008 V/(rad/s)" but also says "the low-level controller output
    consists of the proportional PWM signal and the motor's direction of rotation": the firmware's
    servo output is a duty cycle. Read as a voltage gain, 0.008 gives the estimated DCX22L
    (:func:`dcx22l_capstan`) a velocity stiffness of only 0.070 N m s/rad at the crossbar and the
    Ch.5 robot falls with 5 ms of IMU latency (tests/test_motor_loop.py); read as a duty gain on a
    24 V battery it is 0.192 V/(rad/s), which balances the whole Ch.5 trajectory. The
    double-pendulum model files use "duty"; skippy2d keeps "V" (the thesis gives no Ch.7 gain).
    """
    Kp = actuator.Kp
    units = actuator.get("Kp_units", "V")
    if units == "duty":
        return Kp * actuator.battery
    if units == "V":
        return Kp
    raise ValueError(f"actuator.Kp_units = {units!r} is not valid: one of 'V', 'duty'")


def velocity_servo(Kp: float = 0.008) -> Filter:
    """Motor velocity servo of Sec. 4.4.4: ``V = Kp (w_cmd - w_meas) + ke w_cmd``.

    A proportional controller on the motor speed (``Kp = 0.008 V/(rad/s)`` at the motor, the
    thesis value) plus the back-EMF feed-forward ``ke w_cmd`` (the thesis's ``tau_c dq_m``: kt = ke
    in SI units). It runs at 5 kHz; the output is the voltage *command* (the driver's saturation
    is in :func:`motor_outputs`).

    Args:
      Kp: default gain, V/(rad/s). To differentiate or vmap over the gain, pass ``Kp`` to
        ``update`` as an array instead (the default is only used when ``Kp=None``).
    Returns:
      ``Filter(init, update)``: ``init(shape=()) -> ServoState`` (0 V) and
      ``update(state, w_cmd, w_meas, motor, Kp=None) -> (state, V)``: ``w_cmd``, ``w_meas`` motor
      speeds (rad/s), ``motor`` the :class:`DCMotor` (its ``ke``), ``V`` the command (V).
    """
    Kp_default = float(Kp)

    def init(shape=(), dtype=None) -> ServoState:
        return ServoState(voltage=jnp.zeros(shape, dtype))

    def update(state: ServoState, w_cmd: ArrayLike, w_meas: ArrayLike, motor: DCMotor,
               Kp: ArrayLike | None = None):
        gain = Kp_default if Kp is None else Kp
        w_cmd = jnp.asarray(w_cmd)
        v = gain * (w_cmd - jnp.asarray(w_meas)) + motor.ke * w_cmd
        return ServoState(voltage=v), v

    return Filter(init, update)


class IntegratorState(NamedTuple):
    qd_cmd: Array  # joint velocity command, rad/s (m/s for q10), (...)


def acceleration_integrator(dt: float = 1e-3) -> Filter:
    """Integrate the balance controller's joint acceleration to a motor-velocity command (Sec. 4.4.4).

    ``qd_cmd[k+1] = qd_cmd[k] + qdd[k] dt`` (forward Euler, at the controller's 1 kHz), output
    ``w_cmd = G qd_cmd[k+1]``: "numerically integrated to obtain the crossbar velocity, which is
    then multiplied by the gear ratio G to transform it into motor velocity".

    Args:
      dt: default controller period, s (static; ``update`` takes a traced ``dt`` too).
    Returns:
      ``Filter(init, update)``: ``init(qd0=0.0) -> IntegratorState`` and
      ``update(state, qdd, gear, dt=None) -> (state, w_cmd)``: ``qdd`` joint acceleration
      (rad/s^2, m/s^2), ``gear`` motor rad per joint unit (``motor.gear``), ``w_cmd`` rad/s.
    """
    dt_default = float(dt)

    def init(qd0: ArrayLike = 0.0) -> IntegratorState:
        qd0 = jnp.asarray(qd0)
        if not jnp.issubdtype(qd0.dtype, jnp.floating):
            qd0 = qd0.astype(jnp.result_type(float))
        return IntegratorState(qd_cmd=qd0)

    def update(state: IntegratorState, qdd: ArrayLike, gear: ArrayLike,
               dt: ArrayLike | None = None):
        h = dt_default if dt is None else dt
        qd = state.qd_cmd + jnp.asarray(qdd) * h
        return IntegratorState(qd_cmd=qd), jnp.asarray(gear) * qd

    return Filter(init, update)
