"""Tests of skippy_jax.physics.motor against closed forms of the DC-motor equations.

The smooth clips deviate from a hard clip by at most ``w exp(-d/w)`` at a distance ``d`` from a
limit (``w`` = 1 % of the limit): every tolerance below is either that bound, evaluated, or
round-off where the operating point is far from every limit.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings, strategies as st

from skippy_jax.physics import motor as M


@pytest.fixture
def capstan():
    return M.dcx22l_capstan()


@pytest.fixture
def screw():
    return M.dcx32l_ballscrew()


def test_constructors_and_numbers(capstan, screw):
    """The data-sheet numbers: kt from 350 rpm/V is 27.28 mN m/A (the quoted 27.3 to 1e-3),
    ke = kt in SI, rotor inertias 72.8 and 9.82 g cm^2, gears 12.5 (12 in Ch.6) and 2 pi/4 mm,
    the 3 N m slip limit, no limit on the screw, and L/R = 0.034 mH/0.35 ohm < the 0.2 ms step."""
    assert screw.kt == pytest.approx(0.0273, rel=1e-3)
    assert screw.ke == screw.kt and capstan.ke == capstan.kt
    assert screw.rotor_inertia == pytest.approx(72.8e-7) and capstan.rotor_inertia == pytest.approx(9.82e-7)
    assert capstan.gear == 12.5 and M.dcx22l_capstan(gear=12).gear == 12
    assert screw.gear == pytest.approx(2 * math.pi / 0.004)
    assert capstan.output_torque_limit == 3.0 and screw.output_torque_limit is None
    assert capstan.current_limit == 30.0  # Pololu G2 24v13 default limit
    assert 0.034e-3 / screw.R < 2e-4


def test_reflected_mass_of_the_ball_screw_is_about_18_kg(screw, capstan):
    """J G^2 = 7.28e-6 kg m^2 (2 pi/0.004 m)^2 = 17.96 kg (DESIGN.md: ~18 kg); the capstan's
    9.82e-7 * 12.5^2 = 1.53e-4 kg m^2. Closed forms, round-off tolerance."""
    m = float(M.reflected_inertia(screw))
    assert m == pytest.approx(7.28e-6 * (2 * math.pi / 0.004) ** 2, rel=1e-12)
    assert 17.9 < m < 18.0
    assert float(M.reflected_inertia(capstan)) == pytest.approx(9.82e-7 * 156.25, rel=1e-12)


def test_stall_torque(capstan):
    """At zero speed, far from every limit (6 V -> 8.6 A < 30 A; 1.5 N m < 3 N m):
    tau = G eta kt V/R, friction 0 (tanh(0)). Smooth-clip deviations are < 0.3 e^-71: round-off."""
    V = 6.0
    out = M.motor_outputs(capstan, V, 0.0)
    i = V / capstan.R
    np.testing.assert_allclose(out.current, i, rtol=1e-12)
    np.testing.assert_allclose(out.torque, capstan.gear * capstan.efficiency * capstan.kt * i,
                               rtol=1e-12)
    np.testing.assert_allclose(M.motor_torque(capstan, -V, 0.0), -out.torque, rtol=1e-12)


def test_no_load_speed(screw):
    """Unloaded steady state, kt i = b w + tau_s tanh(w/w_s) with i = (V - ke w)/R, solved by
    scipy brentq on motor_outputs(...).motor_torque, vs the closed form
    w0 = (kt V/R - tau_s)/(kt ke/R + b) (tanh = 1 to e^-1600 at w0 ~ 800 rad/s): rtol 1e-10.
    It is V/ke minus a friction droop of under 2 %."""
    V = 12.0  # current at no load is small: far from the current limit and the battery
    w = scipy.optimize.brentq(lambda x: float(M.motor_outputs(screw, V, x).motor_torque),
                              1.0, 2 * V / screw.ke, xtol=1e-13, rtol=1e-15)
    kt, ke, R, b, ts = screw.kt, screw.ke, screw.R, screw.viscous_friction, screw.static_friction
    w0 = (kt * V / R - ts) / (kt * ke / R + b)
    assert w == pytest.approx(w0, rel=1e-10)
    assert 0.98 * V / ke < w < V / ke


def test_voltage_saturation(screw):
    """The driver applies at most the battery voltage: a 40 V or 100 V command acts as 24 V
    (16 V past the 0.24 V-wide corner: deviation 0.24 e^-67, round-off), and a command well
    inside (10 V; 14 V from the limit: 0.24 e^-58) passes unchanged. At a speed where the current
    stays below its limit, so only the voltage limit acts."""
    w = 800.0  # rad/s: (24 - ke w)/R = 6.2 A
    for V in (40.0, 100.0):
        out = M.motor_outputs(screw, V, w)
        np.testing.assert_allclose(out.voltage, 24.0, atol=1e-12)
        np.testing.assert_allclose(out.current, (24.0 - screw.ke * w) / screw.R, rtol=1e-12)
        np.testing.assert_allclose(M.motor_outputs(screw, -V, -w).voltage, -24.0, atol=1e-12)
    np.testing.assert_allclose(M.applied_voltage(screw, 10.0), 10.0, atol=1e-12)


def test_current_limit(screw):
    """Stall at 24 V: V/R = 68.6 A is held at the driver's 50 A (18.6 A past the 0.5 A-wide
    corner: round-off), so the nut force is G eta kt 50 A = 1.93 kN; at 3 V (8.6 A) no limit."""
    out = M.motor_outputs(screw, 24.0, 0.0)
    np.testing.assert_allclose(out.current, 50.0, rtol=1e-12)
    np.testing.assert_allclose(out.torque, screw.gear * screw.efficiency * screw.kt * 50.0, rtol=1e-12)
    np.testing.assert_allclose(M.motor_outputs(screw, 3.0, 0.0).current, 3.0 / screw.R, rtol=1e-12)
    # Regenerative direction: driven backwards hard, the current is limited too.
    np.testing.assert_allclose(M.motor_outputs(screw, 0.0, 2000.0).current, -50.0, rtol=1e-12)


def test_slip_limit(capstan):
    """Capstan slip at 3 N m (Sec. 4.4.1): the DCX22L at stall on 18 V (on a 24 V supply, so the
    voltage limit is 6 V away: 0.24 e^-25) would give 12.5 * 0.95 * kt * 25.7 A = 4.46 N m at the
    wheel; it is held at +-3 N m (1.46 N m past the 0.03 N m-wide corner: round-off). Without the
    limit (None or inf) the raw value comes back, to 2e-8 relative: its 25.7 A are 4.3 A from the
    30 A current limit, whose 0.3 A-wide corner takes 0.3 e^-14.3 = 2e-7 A (7e-9 relative)."""
    m = capstan.replace(battery_voltage=24.0)
    raw = m.gear * m.efficiency * m.kt * 18.0 / m.R
    assert raw > 4.0
    np.testing.assert_allclose(M.motor_torque(m, 18.0, 0.0), 3.0, rtol=1e-12)
    np.testing.assert_allclose(M.motor_torque(m, -18.0, 0.0), -3.0, rtol=1e-12)
    np.testing.assert_allclose(M.motor_torque(m.replace(output_torque_limit=None), 18.0, 0.0), raw,
                               rtol=2e-8)
    np.testing.assert_allclose(M.motor_torque(m.replace(output_torque_limit=math.inf), 18.0, 0.0),
                               raw, rtol=2e-8)
    # Well inside the limit (1.5 N m) the torque is not touched.
    np.testing.assert_allclose(M.motor_torque(m, 6.0, 0.0), raw / 3.0, rtol=1e-12)


def test_gradients_survive_the_limits(capstan):
    """d tau/dV by jax.grad vs a central difference (h = 1e-6 V: relative error ~1e-9) at
    the voltage corner, the current corner and the slip corner; all finite and nonzero."""
    f = jax.grad(lambda V, w: M.motor_torque(capstan, V, w))
    for V, w in ((18.0, 900.0), (12.0, 0.0), (10.3, 0.0), (-5.0, 30.0)):
        g = float(f(V, w))
        fd = (float(M.motor_torque(capstan, V + 1e-6, w))
              - float(M.motor_torque(capstan, V - 1e-6, w))) / 2e-6
        assert np.isfinite(g) and g != 0.0
        assert g == pytest.approx(fd, rel=1e-6)
    # Gradient w.r.t. a motor parameter (R) flows through the pytree.
    gR = jax.grad(lambda R: M.motor_torque(capstan.replace(R=R), 6.0, 0.0))(0.7)
    assert gR == pytest.approx(-capstan.gear * capstan.efficiency * capstan.kt * 6.0 / 0.7**2, rel=1e-10)


def test_friction_opposes_motion(screw):
    """b w + tau_s tanh(w/w_s): odd, 0 at rest, tau_s + b w at speed (tanh = 1 to e^-200)."""
    assert float(M.friction_torque(screw, 0.0)) == 0.0
    np.testing.assert_allclose(M.friction_torque(screw, 100.0),
                               screw.static_friction + screw.viscous_friction * 100.0, rtol=1e-12)
    np.testing.assert_allclose(M.friction_torque(screw, -3.0), -M.friction_torque(screw, 3.0))


def test_pytree_jit_vmap(capstan, screw):
    """DCMotor is a pytree: jit compiles once per structure (a second call with other numbers does
    not retrace), vmap over a batch of R equals separate calls, None limits are empty subtrees."""
    f = jax.jit(M.motor_torque)
    a = f(capstan, 6.0, 10.0)
    b = f(capstan.replace(R=0.5, kt=0.015), 6.0, 10.0)
    assert f._cache_size() == 1 and a != b
    f(screw, 6.0, 10.0)  # different structure (limit None): one more trace
    assert f._cache_size() == 2
    Rs = jnp.array([0.3, 0.35, 0.4])
    tv = jax.vmap(lambda R: M.motor_torque(screw.replace(R=R), 20.0, 100.0))(Rs)
    for i, R in enumerate(Rs):
        np.testing.assert_allclose(tv[i], M.motor_torque(screw.replace(R=R), 20.0, 100.0), rtol=1e-14)
    assert len(jax.tree_util.tree_leaves(screw)) == len(jax.tree_util.tree_leaves(capstan)) - 1


def test_velocity_servo_output(capstan):
    """V = Kp (w_cmd - w_meas) + ke w_cmd exactly (Sec. 4.4.4, Kp = 0.008 V/(rad/s)); a traced Kp
    overrides the default, dV/dKp = w_cmd - w_meas, and vmap over Kp works."""
    servo = M.velocity_servo()
    s = servo.init()
    s, V = servo.update(s, 300.0, 250.0, capstan)
    assert float(V) == pytest.approx(0.008 * 50.0 + capstan.ke * 300.0, rel=1e-14)
    assert float(s.voltage) == float(V)
    g = jax.grad(lambda Kp: servo.update(s, 300.0, 250.0, capstan, Kp)[1])(0.01)
    assert float(g) == pytest.approx(50.0, rel=1e-14)
    Vs = jax.vmap(lambda Kp: servo.update(s, 300.0, 250.0, capstan, Kp)[1])(jnp.array([0.0, 0.01]))
    np.testing.assert_allclose(Vs, [capstan.ke * 300.0, 0.5 + capstan.ke * 300.0], rtol=1e-14)


def test_acceleration_integrator(capstan):
    """Forward Euler at 1 kHz: 100 steps of 2 rad/s^2 give 0.2 rad/s at the joint and
    G * 0.2 = 2.5 rad/s at the motor (exact up to round-off); a traced dt overrides the default."""
    integ = M.acceleration_integrator(1e-3)

    def step(s, qdd):
        return integ.update(s, qdd, capstan.gear)

    s, w = jax.lax.scan(step, integ.init(), jnp.full(100, 2.0))
    assert float(s.qd_cmd) == pytest.approx(0.2, rel=1e-12)
    assert float(w[-1]) == pytest.approx(12.5 * 0.2, rel=1e-12)
    _, w2 = integ.update(integ.init(1.0), 2.0, capstan.gear, dt=jnp.asarray(0.01))
    assert float(w2) == pytest.approx(12.5 * 1.02, rel=1e-12)


def test_servo_and_motor_reach_the_closed_form_steady_state(capstan):
    """Chain check: velocity servo + motor on an inertia (rotor + a 0.008 kg m^2 crossbar reflected)
    at 5 kHz, explicit Euler, 2 s. With the back-EMF feed-forward, the steady state has
    kt (Kp + ke) e / R = friction, so e = (b w + tau_s) R / (kt (Kp + ke)) (3.2 rad/s at 100 rad/s).
    The loop's time constant J R/(kt (kt + Kp)) = 0.11 s, so after 2 s the transient is e^-18:
    relative tolerance 1e-6."""
    servo = M.velocity_servo()
    J = capstan.rotor_inertia + 0.008 / capstan.gear**2
    dt, w_cmd, Kp = 2e-4, 100.0, 0.008

    def step(carry, _):
        s, w = carry
        s, V = servo.update(s, w_cmd, w, capstan)
        tau_m = M.motor_outputs(capstan, V, w).motor_torque
        return (s, w + dt * tau_m / J), w

    (_, w_end), _ = jax.lax.scan(step, (servo.init(), 0.0), None, length=10000)
    e = (capstan.viscous_friction * w_end + capstan.static_friction) * capstan.R / (
        capstan.kt * (Kp + capstan.ke))
    assert float(w_cmd - w_end) == pytest.approx(float(e), rel=1e-6)
    assert 2.0 < float(e) < 5.0


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-1e4, 1e4), limit=st.floats(1e-2, 1e3))
def test_smooth_clip_properties(x, limit):
    """Property (hypothesis): the smooth clip lies within [-limit, limit] (round-off: 1e-12
    relative) and within w log 2 (w = 1 % of the limit, the corner's worst case) of a hard clip;
    an infinite limit passes x through with a gradient of 1, not NaN."""
    y = float(M.smooth_clip(x, limit))
    assert abs(y) <= limit * (1 + 1e-12)
    assert abs(y - min(max(x, -limit), limit)) <= 0.01 * limit * math.log(2) * (1 + 1e-9)
    assert float(M.smooth_clip(x, math.inf)) == x
    assert float(jax.grad(lambda v: M.smooth_clip(v, jnp.inf))(x)) == 1.0
