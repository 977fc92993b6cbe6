"""Motor-mode closed loop (Sec. 4.4.4): wiring, rotor inertia, and the Ch.5 trajectory in motor mode.

Servo gain. The thesis gives "Kp = 0.008 V/(rad/s)" (Sec. 4.4.4) and says the servo's output
is "the proportional PWM signal". The model files read the 0.008 as PWM duty per motor rad/s
(``actuator.Kp_units = "duty"``, :func:`skippy_jax.physics.motor.servo_gain`): 0.192 V/(rad/s) on the
24 V battery. Read literally as a voltage gain, with the DCX22L numbers of motor.dcx22l_capstan
(kt = 14.6 mN m/A, R = 0.70 ohm: estimates, the data sheet was not found) the P servo with
back-EMF feed-forward gives the crossbar a velocity stiffness eta G^2 kt (Kp + ke) / R =
0.070 N m s/rad, a ~0.13 s time constant on idp's crossbar (0.009 kg m^2 effective), far slower
than the balance loop (lambda4 = -20 1/s): the Ch.5 robot falls with 5 ms of IMU latency
(:func:`test_literal_voltage_reading_of_kp_falls` shows it; measured before: it falls at 0.008,
0.02, 0.05 and 0.06 V/(rad/s), balances from 0.08). The duty reading's 0.192 V/(rad/s) gives a
~15 ms servo time constant.

IMU latency. With the IMU's q1, q1d delayed 5 ms but q2d exact, even the torque-mode loop is
unstable (the momentum L = H11 q1d + H12 q2d mixes samples 5 ms apart, an algebraic loop through
q2dd with gain ~kL Y2 H12 d ~ 0.8); the thesis's motor-velocity estimate (incremental encoder,
400 rad/s Butterworth, ~3.5 ms group delay) delays q2d by about as much, which is why the loop
tolerates the latency. The tests use that estimate (``q2d_source="motor"``, the default).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.signals import commands
from skippy_jax.dp import control as controller
from skippy_jax.dp import dynamics as dyn
from skippy_jax.dp import model as mjcf
from skippy_jax.physics import motor as mot
from skippy_jax.dp import loop as ml
from skippy_jax.dp import plants as pl
from skippy_jax.dp import loop as ro



def test_options_are_checked_before_compiling():
    with pytest.raises(ValueError, match="actuation"):
        ml.LoopOptions(actuation="voltage")
    with pytest.raises(ValueError, match="imu_latency"):
        ml.LoopOptions(imu_latency=-1)
    with pytest.raises(ValueError, match="q2d_source"):
        ml.LoopOptions(q2d_source="gyro")
    with pytest.raises(ValueError, match="one error"):
        ml.LoopOptions(offset_observer="general", com_observer=True)
    with pytest.raises(ValueError, match="counts"):
        ml.LoopOptions(motor_counts=0)


def test_reflected_rotor_inertia_is_exact_armature():
    """The rotor's J G^2 = 9.82e-7 * 12.5^2 = 1.53e-4 kg m^2 on q2 (Sec. 4.4.4 chain).

    ideal plant: the accelerations of dp_ideal_accel with the armature-carrying tree model equal
    (G^T H G + diag(0, J G^2))^-1 G^T (tau - C) computed from the plain H and C (round-off);
    mjx plant: one plant_step of the pinned RWP equals MuJoCo C's mj_step on the same MJCF with
    dof_armature set in the MjModel (no contact: the two agree to round-off, 1e-12), and the
    armature's effect on that step is resolved (>1e-9 rad/s, i.e. >> the tolerance)."""
    p = sj.load("models/idp.toml")
    motor = ml.motor_from_params(p)
    arm = float(mot.reflected_inertia(motor))
    assert arm == pytest.approx(9.82e-7 * 12.5**2, rel=1e-12)
    tree = mjcf.build_tree(p)
    y, yd, tau = jnp.array([0.05, -0.4]), jnp.array([0.3, -1.0]), 0.7

    def accel(p):
        mx = ml.with_armature(tree, p, arm)
        got = pl.dp_ideal_accel(tree, p, y, yd, tau, mx=mx)
        q, qd = dyn.dp_full_q(0.0, y, yd)
        H, C, _ = dyn.tree_H_C(mjcf.apply_params(tree, p), q, qd)
        G = dyn.dp_G(jnp.asarray(0.0))[:, 1:]
        HG = G.T @ H @ G + jnp.diag(jnp.array([0.0, arm]))
        ref = jnp.linalg.solve(HG, G.T @ (jnp.zeros(4).at[3].set(tau) - C))
        return got, ref

    got, ref = jax.jit(accel)(p)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)

    pr = sj.load("models/rwp.toml")
    plant = pl.make_plant(pr, "mjx")
    assert ml.armature_dof(plant.model) == 1 and ml.armature_dof(tree) == 3
    d0 = jax.jit(lambda p: plant.init(p, 0.03, 0.2, 0.1, -2.0))(pr)
    step = jax.jit(lambda p, d, a: ml.plant_step(plant, p, d, 0.5, a))
    d1 = step(pr, d0, arm)
    d1_plain = step(pr, d0, 0.0)
    mj = plant.model.mj
    mj.dof_armature[1] = arm  # restored below (the static model is shared)
    try:
        dc = mujoco.MjData(mj)
        dc.qpos[:], dc.qvel[:], dc.ctrl[:] = np.asarray(d0.qpos), np.asarray(d0.qvel), 0.5
        mujoco.mj_step(mj, dc)
    finally:
        mj.dof_armature[1] = 0.0
    np.testing.assert_allclose(np.asarray(d1.qvel), dc.qvel, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d1.qpos), dc.qpos, atol=1e-12)
    assert float(jnp.max(jnp.abs(d1.qvel - d1_plain.qvel))) > 1e-9


def test_torque_mode_with_exact_sensors_is_the_plain_control_loop():
    """With :data:`loop.TORQUE` (actuation="torque", no latency, no quantisation, true q2d) the
    one closed loop must be the plain sampled-data loop of the thesis's simulations: evaluate
    the controller on the plant's state, hold its torque over the period's 5 plant steps. The
    reference here is that loop written out in Python (a for loop over periods, each period one
    jitted controller call and 5 jitted plant steps), independent of the scan, the delay line,
    the observers and the motor branch of :func:`loop.closed_loop`. Same arithmetic, so the
    trajectories agree to round-off (1e-12 rad). Rolling DP, r = 0.03 m, a 0.2 rad step in
    0.4 s (short: the comparison is structural). Torque mode asks nothing of the motor model
    but its limits: the servo voltage is 0 and the demand stays below the battery."""
    p = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.03})
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "ideal")
    pc, contact = controller.controller_params(p, "rolling")
    c = commands.smooth_step(1e-3, amplitude=0.2, t_step=0.05, rise=0.2, duration=0.4)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    motor = ml.motor_from_params(p)
    a = jax.jit(lambda p, pc: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc,
                                             options=ml.TORQUE, motor=motor))(p, pc)
    # the reference: the same controller input u (4.19) and initial state, looped by hand
    Ts = controller.tc_star(tree, pc, contact)

    @jax.jit
    def period(s, uk):
        y, yd = plant.observe(plant.model, s)
        out = controller.control_law(tree, pc, y, yd, uk, Ts, contact=contact, lam23=pc.control.lambda23
                                     if float(pc.control.lambda23) < 0 else -1.0 / Ts)
        for _ in range(5):
            s = plant.step(plant.model, p, s, out.tau)
        return s, y, out.tau

    s = plant.init(p, a.y[0, 0], a.y[0, 1])
    ys, taus = [], []
    for uk in np.asarray(a.u):
        s, y, tau = period(s, uk)
        ys.append(np.asarray(y))
        taus.append(float(tau))
    assert float(jnp.max(jnp.abs(a.y[:, 1] - a.y[0, 1]))) > 0.05  # it moved
    np.testing.assert_allclose(np.asarray(a.y), np.array(ys), atol=1e-12)
    np.testing.assert_allclose(np.asarray(a.tau), np.array(taus), atol=1e-12)
    m = ml.metrics(a, motor)
    assert float(m.max_abs_voltage) == 0.0
    assert bool(m.within_limits)


@pytest.fixture(scope="module")
def ch5_motor():
    """The Ch.5 trajectory on idp's ideal plant in motor mode with 5 ms IMU latency, one jitted
    function of the (traced) parameters, shared by the tests below."""
    p = sj.load("models/idp.toml")
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "ideal")
    pc, contact = controller.controller_params(p, "rolling")
    c = commands.get_command("ch5", 1e-3)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    opts = ml.LoopOptions(actuation="motor", imu_latency=5)
    f = jax.jit(lambda p, pc: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc,
                                             options=opts))
    return p, pc, qc, f


def test_ch5_trajectory_in_motor_mode_on_idp(ch5_motor):
    """The whole Ch.5 trajectory (commands ch5: slow 3 pi/4 sine, 2 Hz sines about 0 and -pi/2,
    three pi/2 ramps in 0.35 s; 24.75 s) on idp's ideal plant in motor mode: 1 kHz controller ->
    integrated acceleration -> 5 kHz velocity servo (the model file's Kp = 0.008 duty/(rad/s) = 0.192 V/(rad/s)) -> DCX22L with 24 V battery, 30 A
    limit, friction, 3 N m slip clip, rotor inertia; 5 ms IMU latency; 19-bit q2, 4096-count
    motor encoder, Butterworth velocity estimate.

    Measured (ideal plant; at 0.192 V/(rad/s), `skippy reproduce ch5`): RMS(q2 - q_t) = 0.067 rad,
    max |V| = 6.9 V; at 0.2 V/(rad/s) before: 0.066 rad, max 0.27 rad, 6.8 V, max |tau| = 1.45 N m,
    max |q1| = 0.13 rad, balanced throughout. The error budget: torque mode
    with exact sensors gives 0.024 rad (the configuration dependence of Y1, Y2, Tc over the
    +-3 pi/4 motion), the sensor chain 0.053 rad in torque mode (5 ms latency and the ~3.5 ms lag
    of the Butterworth q2d at 2 Hz: 0.52 rad * 12.6 rad/s * 5 ms = 0.033 rad by itself), the
    finite servo stiffness the rest. Bounds: RMS < 0.1 rad (2.1 % of the 4.71 rad motion, 1.5x the
    measured value), max < 0.4 rad; the voltage command never reaches the battery (no
    saturation) and the torque stays below the capstan's 3 N m slip limit."""
    p, pc, qc, f = ch5_motor
    assert float(mot.servo_gain(p.actuator)) == pytest.approx(0.192)  # 0.008 duty/(rad/s) x 24 V
    tr = f(p, pc)
    m = ml.metrics(tr)
    motion = float(jnp.max(qc) - jnp.min(qc))
    assert motion == pytest.approx(1.5 * np.pi)
    assert bool(m.balanced)
    assert float(m.rms_error) < 0.1
    assert float(m.max_error) < 0.4
    assert float(m.max_abs_voltage) < float(p.actuator.battery)
    assert float(m.max_abs_torque) < float(p.actuator.slip_torque)
    assert float(m.max_abs_current) < 30.0  # the driver's limit is never reached either
    assert abs(float(tr.y[-1, 1])) < 0.02  # back upright at the end


def test_literal_voltage_reading_of_kp_falls(ch5_motor):
    """The other reading of Sec. 4.4.4's gain: Kp = 0.008 V/(rad/s) literally (here as
    0.008/24 duty/(rad/s), the same voltage gain through the same compiled function). With the
    estimated DCX22L the servo is too soft and idp falls on the Ch.5 trajectory with 5 ms latency:
    the finding that makes the model files use the duty reading (module doc)."""
    p, pc, qc, f = ch5_motor
    lit = p.set("actuator.Kp", 0.008 / 24.0)
    assert float(mot.servo_gain(lit.actuator)) == pytest.approx(0.008)
    m = ml.metrics(f(lit, pc))
    assert not bool(m.balanced)


def test_motor_mode_on_the_mjx_plant():
    """A -0.5 rad smooth step of idp's crossbar (0.35 s rise at 1.2 s, 2.5 s) on the mjx plant
    (foot contact with friction, Euler at 0.2 ms, armature through mx.replace(dof_armature)) in
    motor mode with the same sensor chain. Measured: RMS(q2 - q_t) = 0.022 rad (the ideal plant:
    0.021; the difference is the soft contact), max |V| = 1.5 V, final q2 = -0.4945 rad (the
    P servo's slow settling under the crossbar's gravity load). Bounds: RMS < 6 % of the step,
    within 0.01 rad of the command at 2.5 s, no voltage saturation, balanced."""
    p = sj.load("models/idp.toml")
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "mjx")
    pc, contact = controller.controller_params(p, "rolling")
    step = -0.5
    c = commands.smooth_step(1e-3, amplitude=step, t_step=1.2, rise=0.35, duration=2.5)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    opts = ml.LoopOptions(actuation="motor", imu_latency=5)
    tr = jax.jit(lambda p, pc: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc,
                                              options=opts))(p, pc)
    m = ml.metrics(tr)
    assert bool(m.balanced)
    assert float(m.rms_error) < 0.06 * abs(step)
    assert abs(float(tr.y[-1, 1]) - step) < 0.01
    assert float(m.max_abs_voltage) < float(p.actuator.battery)
