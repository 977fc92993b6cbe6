"""Sensor faults and model errors measured in thesis Ch. 3, as small pure functions of traced sizes.

Every fault is a traced number of :class:`Faults` (a pytree: ``vmap`` over trials, one compile);
zero is "no fault". The closed loops take ``faults=None`` (the default: today's loop, untouched)
or a :class:`Faults`; with every size zero the faulty path gives bit-identical results to the
default one (``tests/test_faults.py``). Random parts (noise, missed counts, per-body model errors)
come from ``Faults.key`` (a ``jax.random.PRNGKey``), so a seed reproduces a trial bit for bit.

The faults, what they act on, and where their numbers come from (read from the thesis text,
``shared/seed``; "as read" marks a number taken off the text's description of a figure):

* **Encoder data lost** (Sec. 3.1.3, Table 3.2): during a shock the AksIM-2 absolute encoder's
  BiSS-C packets fail their CRC for a duration that grows with the shock's peak acceleration:
  45.6 ms at 128 g, 9.7 at 93 g, 7.5 at 65 g, 4.8 at 45 g, none at 30 g (and below).
  :func:`crc_error_duration` interpolates Table 3.2 linearly (constant 45.6 ms above 128 g: the
  thesis measured no harder shock). The firmware holds the last valid value
  (:func:`hold_step`): the measurement is the pre-shock sample for every controller period that
  starts within the duration (so a 9.7 ms loss holds 10 samples at 1 kHz). ``crc_scale``
  multiplies the durations (1 = as measured). The shock's acceleration: Skippy's touchdowns from
  the simulation (the CoM's acceleration over each 1 ms period, a lower bound of the local peak
  at the joints); the double pendulums never reach 30 g by themselves, so ``knock_g`` (g) at
  ``knock_t`` (s) adds an external knock (both loops).
* **Encoder position error** (Sec. 3.1.3, Table 3.3): absolute minus incremental encoder, RMSE
  0.0073 rad (0.0072 after the shock), peak to peak 0.033 rad, dominated by a ~128 Hz vibration.
  :func:`band_noise`: Gaussian noise band-limited to ``noise_hz`` +- ``NOISE_BW_HZ / 2`` with
  the expected RMS ``encoder_noise`` (rad); the 10 Hz band gives a mean peak to peak over 0.5 s of
  0.034 rad at 0.0073 rad RMS, Table 3.3's 0.033 (checked in the tests; 5 Hz: 0.030, 20 Hz: 0.038). Added to the absolute encoders'
  positions (the rates in these loops are not differentiated from them).
* **Missed counts** (Sec. 3.1.3): the incremental encoder's index latch read 4091 instead of 4095
  on 12 of 7700 turns (0.16 %): 4 counts lost on a turn with probability ``missed_counts`` per
  turn (:func:`missed_counts_step`); the motor-encoder position then lags by 4 counts per miss
  (4096 counts per turn, the ENX 16 EASY).
* **IMU latency** (Sec. 4.4.3: "4-5.6 ms"): the loops' own static latency (whole samples) plus a
  traced extra ``imu_latency`` (s, fractional: linear interpolation between samples) in a static
  buffer of ``MAX_EXTRA_LATENCY`` (:func:`traced_delay`).
* **IMU offset** (Sec. 4.3, eq. 4.32): ``imu_offset`` (rad) added to the IMU's angle.
* **IMU pitch drift** (Sec. 3.2.3, Figs. 3.15, 3.21, 3.27; 3.2.5): the VN100's pitch error grows
  while bouncing and returns at a constant rate once the motion stops ("a constant recovery rate,
  with a recovery time depending on the error size"). As read for the 8 g experiment: E_Pitch
  reaches the 0.0175 rad accuracy limit after ~55 s of bouncing (~3.2e-4 rad/s) and is back
  inside it ~25 s after the motion stops (~7e-4 rad/s): recovery ``DRIFT_RECOVERY_RATIO`` = 55/25
  = 2.2 times the growth rate. ``imu_drift`` (rad/s, signed) is the growth rate
  (:func:`drift_step`); Skippy drifts from the push until the controller re-engages (the hop),
  the double pendulums between ``drift_t0`` and ``drift_t1`` (s).
* **Model errors** (issue 11): ``mass_err`` (fraction: each body's mass times 1 + mass_err u,
  u ~ U(-1, 1) per body), ``com_err`` (m: each body's CoM x and y shifted by com_err u),
  ``f25_err`` (fraction: each leaf spring's F25 times 1 + f25_err u; Skippy only), applied to the
  plant's parameters through ``Params.set`` (:func:`perturb_params`); the controller keeps the
  nominal model.
* **Motor friction and stiction** (Sec. 7.4: the main motor's stiction is "the most significant"
  cause of Skippy's balancing oscillation; Fig. 7.14: the motor "is still for about 0.1 s" under
  a small velocity command; Sec. 4.4.1: the capstan has "a reduced stiction coefficient"). The
  thesis gives no friction numbers, so the friction profile is the motor's no-load friction from
  the data the code already has (:mod:`skippy_jax.physics.motor`, ESTIMATES there): Coulomb
  ``tau_c`` = kt I0 (DCX22L: 1.5 mN m, the double pendulums' ``actuator.static_friction``;
  DCX32L + ball screw: 5 mN m, :func:`skippy_jax.physics.motor.dcx32l_ballscrew`), viscous ``b``
  (1e-7 / 2e-6 N m s/rad), and a stiction band (ESTIMATES, not in any source): a breakaway torque
  ``STICTION_RATIO`` = 1.5 x tau_c below ``STICTION_SPEED`` = 5 rad/s (48 rpm) of the motor.
  :func:`friction_profile`: ``size (b w + tanh(w / w_t) (tau_c + (r - 1) tau_c exp(-(w/w_s)^2)))``,
  smooth (tanh over ``FRICTION_TANH_SPEED`` = 1 rad/s, the motor model's own stiction_velocity,
  so rollouts stay differentiable). ``friction`` (1) is the size: that profile *added* on the
  motor shaft (1: the double pendulums' friction doubled; Skippy, whose plant has none, gets the
  data-sheet friction), opposing the motor's speed; on the double pendulums inside the motor
  model (before the gear and the capstan's slip clip), on Skippy as a force ``G eta tau`` on
  the nut (:func:`skippy_jax.skippy.control.motor_substeps`).
* **Battery sag**: the thesis gives no battery data (Sec. 7.1.8 names the 24 V motor and the
  Pololu G2 driver only). ``battery_sag`` (ohm) is the battery's internal resistance R_int:
  the driver's voltage clip is ``+-V_b(I)`` with ``V_b = V_nom - R_int |I|`` instead of the fixed
  ``V_nom`` (:func:`sagged_battery`). The clip binds only at full duty, where the battery's
  current is the motor's, so I is solved with it: ``I = clip((V_nom - e) / (R + R_int), +-i_max)``
  (e the back-EMF in the command's direction) satisfies ``I = (V_b - e) / R`` exactly while the
  motor draws current (the Thevenin source of battery and winding in series); regenerating
  (e > V_nom) it still lowers V_b by R_int |I| (the |I| of the model: never above V_nom).
  Below the clip an ideal PWM driver delivers the commanded voltage whatever the battery's.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.physics.motor import smooth_clip

__all__ = ["Faults", "TABLE_3_2_G", "TABLE_3_2_MS", "TABLE_3_3_RMSE", "TABLE_3_3_PTPE", "NOISE_HZ",
           "NOISE_BW_HZ", "MISSED_COUNTS", "MISSED_PER_EVENT", "IMU_LATENCY_S", "MAX_EXTRA_LATENCY",
           "DRIFT_RATE_8G", "DRIFT_RECOVERY_RATIO", "crc_error_duration", "hold_step", "band_noise",
           "missed_counts_step", "traced_delay", "drift_step", "perturb_params", "model_error_keys",
           "FaultState", "uniform_draws", "skippy_sensor_faults", "skippy_fault_state", "STICTION_RATIO",
           "STICTION_SPEED", "FRICTION_TANH_SPEED", "SKIPPY_FRICTION", "friction_profile", "sagged_battery",
           "battery_at_full_duty"]

# Table 3.2 (Sec. 3.1.3): peak acceleration (g) -> CRC error duration (ms), average of 3 slams.
TABLE_3_2_G = (30.0, 45.0, 65.0, 93.0, 128.0)
TABLE_3_2_MS = (0.0, 4.8, 7.5, 9.7, 45.6)
TABLE_3_3_RMSE = 0.0073  # rad, Table 3.3 before the impact (0.0072 after)
TABLE_3_3_PTPE = 0.033  # rad, Table 3.3 before the impact (0.035 after)
NOISE_HZ = 128.0  # Hz, the error's main component (Sec. 3.1.3: shaft misalignment vibration)
NOISE_BW_HZ = 10.0  # Hz, band width (chosen: mean PTP over 0.5 s 0.034 rad at Table 3.3's RMS; Table: 0.033)
MISSED_COUNTS = 12.0 / 7700.0  # per turn (Sec. 3.1.3: 12 of 7700 turns, "0.16 %")
MISSED_PER_EVENT = 4  # counts lost per miss (latch 4091 instead of 4095)
IMU_LATENCY_S = (0.004, 0.0056)  # s, the VN-100's latency (Sec. 4.4.3)
MAX_EXTRA_LATENCY = 0.01  # s, the traced extra IMU latency's static buffer (10 samples at 1 kHz)
DRIFT_RATE_8G = 0.0175 / 55.0  # rad/s, as read: E_Pitch at the accuracy limit after ~55 s (8 g)
DRIFT_RECOVERY_RATIO = 55.0 / 25.0  # recovery rate / growth rate (8 g: back inside in ~25 s)
STICTION_RATIO = 1.5  # breakaway / Coulomb friction, ESTIMATE (the thesis gives none)
STICTION_SPEED = 5.0  # rad/s at the motor: the stiction band's width, ESTIMATE
FRICTION_TANH_SPEED = 1.0  # rad/s: the Coulomb term's tanh smoothing (motor.py's stiction_velocity)
SKIPPY_FRICTION = (5e-3, 2e-6)  # (N m, N m s/rad) at the motor: motor.dcx32l_ballscrew's estimates
G0 = 9.80665  # m/s^2 per g


class Faults(NamedTuple):
    """Fault sizes (traced scalars, shape ()); every default is "no fault". See the module doc."""

    key: jax.Array | None = None  # PRNGKey (uint32 (2,)): noise, missed counts, model errors; None: PRNGKey(0)
    crc_scale: jax.Array | float = 0.0  # 1, x Table 3.2's CRC-error durations (Sec. 3.1.3)
    knock_g: jax.Array | float = 0.0  # g, peak acceleration of an external knock (0: none)
    knock_t: jax.Array | float = 0.0  # s, the knock's time
    encoder_noise: jax.Array | float = 0.0  # rad RMS, absolute encoders' position error (Table 3.3: 0.0073)
    noise_hz: jax.Array | float = NOISE_HZ  # Hz, the band's centre (Sec. 3.1.3: ~128 Hz)
    missed_counts: jax.Array | float = 0.0  # per turn, probability of a 4-count miss (Sec. 3.1.3: 0.0016)
    imu_latency: jax.Array | float = 0.0  # s, extra IMU latency (0 .. MAX_EXTRA_LATENCY; Sec. 4.4.3)
    imu_offset: jax.Array | float = 0.0  # rad, constant IMU angle error (eq. 4.32)
    imu_drift: jax.Array | float = 0.0  # rad/s, IMU pitch drift rate while hopping (Sec. 3.2.3)
    drift_t0: jax.Array | float = 0.0  # s, double pendulums: the drift grows from drift_t0 ...
    drift_t1: jax.Array | float = jnp.inf  # s, ... to drift_t1, then recovers (Sec. 3.2.3)
    mass_err: jax.Array | float = 0.0  # 1, relative body-mass error bound (+-5 %)
    com_err: jax.Array | float = 0.0  # m, body CoM error bound (+-5 mm)
    f25_err: jax.Array | float = 0.0  # 1, relative spring F25 error bound (+-10 %; Skippy)
    friction: jax.Array | float = 0.0  # 1, x the motor's no-load friction profile, added (Sec. 7.4)
    battery_sag: jax.Array | float = 0.0  # ohm, the battery's internal resistance (V_b = V_nom - R_int |I|)


def _key(f: Faults):
    return jax.random.PRNGKey(0) if f.key is None else f.key


def crc_error_duration(peak_g, scale=1.0):
    """Table 3.2 (Sec. 3.1.3): the absolute encoder's CRC-error duration (s) after a shock of peak
    acceleration ``peak_g`` (g), linear between the table's rows, 0 at and below 30 g, 45.6 ms at
    and above 128 g; times ``scale``."""
    ms = jnp.interp(jnp.asarray(peak_g), jnp.asarray(TABLE_3_2_G), jnp.asarray(TABLE_3_2_MS))
    return scale * ms * 1e-3


def hold_step(held, hold_until, fresh, t, duration):
    """The firmware's hold of the last valid encoder sample (Sec. 3.1.3: the CRC-failed packets
    are discarded). At time ``t`` (s) a shock starting a loss of ``duration`` (s, 0: none) extends
    the loss to ``t + duration``; while ``t < hold_until`` the measurement is ``held`` (the last
    valid sample), else ``fresh`` (which becomes the held value). Returns (measurement, held,
    hold_until). Shapes: ``held``/``fresh`` any (the same), ``t``/``duration``/``hold_until`` ()."""
    hold_until = jnp.where(duration > 0, jnp.maximum(hold_until, t + duration), hold_until)
    lost = t < hold_until - 1e-12
    out = jax.tree_util.tree_map(lambda h, x: jnp.where(lost, h, x), held, fresh)
    return out, out, hold_until


def band_noise(key, n: int, dt: float, rms, f0=NOISE_HZ, bw=NOISE_BW_HZ):
    """(n,) Gaussian noise sampled every ``dt`` s, band-limited to ``f0 +- bw/2`` Hz, with expected
    mean square ``rms**2`` (Table 3.3's position error: rms 0.0073 rad, ~128 Hz). Built in the
    frequency domain (complex normal coefficients on the band's rfft bins, ``irfft``), scaled by the
    band's bin count so that E[mean x^2] = rms^2 exactly; one realisation's RMS scatters by about
    1 / (2 sqrt(bins)) relative. ``n``, ``dt`` static; ``rms``, ``f0``, ``bw`` traced."""
    f = np.fft.rfftfreq(n, dt)
    kr, ki = jax.random.split(key)
    c = jax.random.normal(kr, f.shape) + 1j * jax.random.normal(ki, f.shape)
    inner = (f > 0) & (f < 0.5 / dt)  # DC and Nyquist bins excluded (real coefficients there)
    band = jnp.asarray(inner) & (jnp.abs(jnp.asarray(f) - f0) <= 0.5 * bw)
    m = jnp.maximum(jnp.sum(band), 1)
    x = jnp.fft.irfft(jnp.where(band, c, 0.0), n)
    # irfft: x_k = (1/n) sum over +-bins; E|c|^2 = 2 per bin, two conjugate terms: E[x^2] = 4 m / n^2
    return rms * x * (n / (2.0 * jnp.sqrt(m)))


def missed_counts_step(err, turns, u, p_miss, counts: int = 4096, per_event: int = MISSED_PER_EVENT):
    """The incremental encoder's accumulated error (rad of the encoder shaft) after a sample
    interval in which the shaft turned ``turns`` (signed, revolutions): a miss of ``per_event``
    counts happens with probability ``p_miss * |turns|`` (``p_miss`` per turn, Sec. 3.1.3: 0.16 %;
    ``u`` ~ U(0, 1) the draw), losing travel in the direction of motion."""
    miss = u < p_miss * jnp.abs(turns)
    return err - jnp.where(miss, jnp.sign(turns) * per_event * 2.0 * math.pi / counts, 0.0)


class DelayBuffer(NamedTuple):
    buffer: jax.Array  # (L, ...) the last L inputs
    index: jax.Array  # int32 (), where the next input goes


def traced_delay(max_delay_samples: int):
    """A latency of a traced, fractional number of samples ``d`` in [0, ``max_delay_samples``]
    (static buffer): ``update(state, x, d)`` returns x delayed by d samples (linear interpolation
    between the two nearest; d = 0 gives ``x`` itself, bit for bit). ``init(x0)`` fills the buffer
    with ``x0``. Returns ``(init, update)``."""
    L = int(max_delay_samples) + 2

    def init(x0):
        x0 = jnp.asarray(x0)
        return DelayBuffer(buffer=jnp.broadcast_to(x0, (L,) + x0.shape).copy(), index=jnp.zeros((), jnp.int32))

    def update(state: DelayBuffer, x, d):
        x = jnp.asarray(x)
        buf = state.buffer.at[state.index].set(x.astype(state.buffer.dtype))
        d = jnp.clip(d, 0.0, float(max_delay_samples))
        i0 = jnp.floor(d).astype(jnp.int32)
        w = (d - i0).astype(buf.dtype)
        a = buf[(state.index - i0) % L]
        b = buf[(state.index - i0 - 1) % L]
        y = jnp.where(w > 0, (1.0 - w) * a + w * b, a)
        return DelayBuffer(buffer=buf, index=(state.index + 1) % L), y

    return init, update


def drift_step(drift, growing, rate, dt, recovery_ratio=DRIFT_RECOVERY_RATIO):
    """The IMU's pitch drift (rad) after ``dt`` s (Sec. 3.2.3): it grows at ``rate`` (rad/s,
    signed) while ``growing`` (bool: the robot bounces), else returns toward 0 at the constant rate
    ``recovery_ratio * |rate|`` (never overshooting)."""
    back = jnp.minimum(jnp.abs(drift), recovery_ratio * jnp.abs(rate) * dt)
    return jnp.where(growing, drift + rate * dt, drift - jnp.sign(drift) * back)


class FaultState(NamedTuple):
    """The faults' memory in a loop's carry (shapes () unless noted)."""

    held: object  # the held encoder sample (pytree)
    hold_until: jax.Array  # s
    imu: DelayBuffer  # the extra IMU latency
    drift: jax.Array  # rad
    count_err: jax.Array  # rad (motor shaft): the motor encoder's missed travel
    prev: jax.Array  # the motor encoder's previous reading (turn count for missed counts)
    v_prev: object = None  # Skippy: the CoM velocity (2,) m/s at the previous period (the shock's acceleration)


def skippy_sensor_faults(f: Faults, fs: FaultState, meas, fx, t, vcom, growing, dt: float, lead,
                         counts: int = 4096, kine=None):
    """Ch. 3's faults on Skippy's measurement (:class:`skippy_jax.skippy.control.Measurement`, the
    true one from ``measure``) for the controller period at ``t`` (s):

    * the IMU (the torso's absolute angle q4 + q5 + q67 and its rate) delayed by the extra latency,
      plus the offset and the drift (``growing``: the hop is under way);
    * the AksIM-2 absolute encoders (ankle q5, hip q67; q10_hip through the 4-bar) with the
      band-limited position error on q5 and q67 (with ``kine``, the firmware's 4-bar, the hip's
      error reaches q10_hip too, to first order: n67 / (dq67/dq10) at the hip's q10, the loop
      kinematics' G[5, 4] + G[6, 4]: 16.8 rad/m at the reference, so 0.0073 rad RMS is 0.44 mm), all held
      (with their rates) for Table 3.2's
      duration at the peak acceleration: the CoM's over the last period, |v(t) - v(t - dt)| / dt,
      or a knock (``knock_g`` at ``knock_t``), whichever is larger;
    * the motor encoder's nut travel (q10, nut) behind by the missed counts (``lead`` m per turn).

    The foot angle q4 the controller sees is the IMU's torso angle minus the encoders' q5 and q67
    (Sec. 7.1.9). ``fx`` = (noise q5, noise q67, U(0,1)) for this period. Returns (measurement
    seen, new state)."""
    n5, n67, u_k = fx
    torso = meas.q4 + meas.q5 + meas.q67
    torso_d = meas.q4d + meas.q5d + meas.q67d
    imu_b, imu = traced_delay(int(np.ceil(MAX_EXTRA_LATENCY / dt - 1e-9)))[1](
        fs.imu, jnp.stack([torso, torso_d]), f.imu_latency / dt)
    th = imu[0] + f.imu_offset + fs.drift
    accel = jnp.sqrt(jnp.sum((vcom - fs.v_prev) ** 2)) / dt / G0
    knock = jnp.where(jnp.abs(t - f.knock_t) < 0.5 * dt, f.knock_g, 0.0)  # the period nearest knock_t
    dur = crc_error_duration(jnp.maximum(accel, knock), f.crc_scale)
    n10 = 0.0
    if kine is not None:
        from skippy_jax.skippy.kinematics import hopper_gq_checked

        zq = jnp.zeros(10, meas.q10_hip.dtype)
        G = hopper_gq_checked(zq.at[9].set(meas.q10_hip), zq, kine)[2]
        n10 = n67 / (G[5, 4] + G[6, 4])
    fresh = (meas.q5 + n5, meas.q67 + n67, meas.q10_hip + n10, meas.q5d, meas.q67d, meas.q10d_hip)
    enc, held, until = hold_step(fs.held, fs.hold_until, fresh, t, dur)
    q5, q67, q10h, q5d, q67d, q10dh = enc
    turns = (meas.nut - fs.prev) / lead
    cerr = missed_counts_step(fs.count_err, turns, u_k, f.missed_counts, counts)
    dn = cerr * lead / (2.0 * math.pi)
    seen = meas._replace(q4=th - q5 - q67, q4d=imu[1] - q5d - q67d, q5=q5, q67=q67, q5d=q5d, q67d=q67d,
                         q10_hip=q10h, q10d_hip=q10dh, q10=meas.q10 + dn, nut=meas.nut + dn)
    drift = drift_step(fs.drift, growing, f.imu_drift, dt)
    return seen, FaultState(held=held, hold_until=until, imu=imu_b, drift=drift, count_err=cerr,
                            prev=meas.nut, v_prev=vcom)


def skippy_fault_state(f: Faults, meas, vcom, dt: float) -> FaultState:
    """The faults' memory at the start of a Skippy run (at the measurement ``meas``, CoM velocity
    ``vcom``): nothing held, the IMU's buffer at the current torso angle and rate, no drift."""
    z = jnp.zeros((), meas.q4.dtype)
    x0 = jnp.stack([meas.q4 + meas.q5 + meas.q67, meas.q4d + meas.q5d + meas.q67d])
    held = (meas.q5, meas.q67, meas.q10_hip, meas.q5d, meas.q67d, meas.q10d_hip)
    return FaultState(held=held, hold_until=jnp.asarray(-1.0, z.dtype),
                      imu=traced_delay(int(np.ceil(MAX_EXTRA_LATENCY / dt - 1e-9)))[0](x0), drift=z,
                      count_err=z, prev=meas.nut, v_prev=jnp.asarray(vcom, z.dtype))


def uniform_draws(f: Faults, n: int, salt: int):
    """(n,) U(0, 1) draws from the fault key (``salt`` separates the streams)."""
    return jax.random.uniform(jax.random.fold_in(_key(f), salt), (n,))


# Model errors: the dotted keys each family perturbs (plant side only).
_DP_MASS = ("body1.mass", "body2.mass")
_DP_COM = ("body1.com_x", "body1.com_y", "body2.com_x", "body2.com_y")
_SK_BODIES = ("foot", "leg", "lever", "torso")
_SK_MASS = tuple(f"dyn.{b}_m" for b in _SK_BODIES)
_SK_COM = tuple(f"dyn.{b}_{c}" for b in _SK_BODIES for c in ("cx", "cy"))
_SK_F25 = ("springs.main_F25", "springs.ankle_F25")


def model_error_keys(kind: str) -> dict[str, tuple[str, ...]]:
    """The model keys :func:`perturb_params` changes for a family (``p.kind``)."""
    if kind == "skippy2d":
        return {"mass_err": _SK_MASS, "com_err": _SK_COM, "f25_err": _SK_F25}
    return {"mass_err": _DP_MASS, "com_err": _DP_COM, "f25_err": ()}


def perturb_params(p, f: Faults):
    """The plant's parameters with the model errors of ``f``: each mass times (1 + mass_err u),
    each CoM coordinate plus com_err u, each spring's F25 times (1 + f25_err u), one
    u ~ U(-1, 1) per key from ``f.key`` (salted apart from the sensor noise). With every error
    zero the values are unchanged bit for bit (x * 1.0, x + 0.0)."""
    keys = model_error_keys(p.kind)
    k = jax.random.fold_in(_key(f), 7)
    i = 0
    for name, scale_kind in (("mass_err", "rel"), ("com_err", "abs"), ("f25_err", "rel")):
        size = getattr(f, name)
        for key in keys[name]:
            u = 2.0 * jax.random.uniform(jax.random.fold_in(k, i)) - 1.0
            i += 1
            v = _get(p, key)
            u = u.astype(jnp.result_type(v))
            p = p.set(key, v * (1.0 + size * u) if scale_kind == "rel" else v + size * u)
    return p


def _get(p, dotted: str):
    sec, key = dotted.split(".", 1)
    return getattr(getattr(p, sec), key)


# Motor friction/stiction and battery sag (module doc): the plant side of the actuator.


def friction_profile(size, tau_c, b, w, ratio=STICTION_RATIO, w_s=STICTION_SPEED, w_t=FRICTION_TANH_SPEED):
    """Extra friction torque at the motor shaft (N m, opposing ``w``): ``size (b w + tanh(w / w_t)
    (tau_c + (ratio - 1) tau_c exp(-(w / w_s)^2)))``: viscous ``b`` (N m s/rad), Coulomb ``tau_c``
    (N m), a breakaway of ``ratio tau_c`` below about ``w_s`` (rad/s; Stribeck), the Coulomb term
    smoothed over ``w_t`` (rad/s). Odd in ``w``; 0 at ``size`` = 0 (bit for bit: 0 x finite)."""
    w = jnp.asarray(w)
    band = tau_c * (1.0 + (ratio - 1.0) * jnp.exp(-(w / w_s) ** 2))
    return size * (b * w + jnp.tanh(w / w_t) * band)


def sagged_battery(v_nom, r_int, current):
    """The battery's terminal voltage (V) at the current drawn (A): ``V_nom - R_int |I|``."""
    return v_nom - r_int * jnp.abs(current)


def battery_at_full_duty(v_nom, r_int, R, back_emf, i_max, width=0.01):
    """The driver's voltage limit (V) with a battery of internal resistance ``r_int`` (ohm): at full
    duty the battery's current is the motor's, ``I = clip((v_nom - e) / (R + r_int), +-i_max)``
    (``e`` V: the back-EMF in the command's direction, ``R`` ohm the winding, ``i_max`` A the
    driver's limit; smooth clip of ``width``), and the limit is ``sagged_battery(v_nom, r_int, I)``:
    ``I = (V_b - e) / R`` holds exactly while the motor draws current (I > 0, below the limit)."""
    i = smooth_clip((v_nom - back_emf) / (R + r_int), i_max, width)
    return sagged_battery(v_nom, r_int, i)
