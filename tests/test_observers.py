"""The balance-offset observer (Sec. 4.3, eqs. 4.32-4.35) and the CoM observer (Sec. 7.3, 7.5-7.9).

Three levels, each against something independent:

* the observer as a pure function on a synthetic signal that satisfies the RWP's M' = q1 exactly
  (4.28): its estimate must be the 1 rad/s low-pass step response of the true offset (closed
  form), and its gradient in the traced time constant must match finite differences;
* the general derivation (observers module docstring) against the thesis's literal RWP form 4.35,
  in closed loop on the RWP: the two estimates must agree to the small-angle order that separates
  them (sin q1 vs q1);
* closed loop on idp in motor mode with the sensor chain (5 ms IMU latency, quantised encoders,
  Butterworth motor-velocity estimate): a 0.02 rad IMU offset and a 5 mm CoM-estimate error are
  found and removed. Each run is vmapped over the observer's time constant T = 1 s (the thesis's
  1 rad/s) and T = 1e9 s (observer effectively off) so one compilation shows both the error the
  offset causes and its removal.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.signals import commands
from skippy_jax.dp import control as controller
from skippy_jax.dp import model as mjcf
from skippy_jax.signals import observers as ob
from skippy_jax.dp import loop as ml
from skippy_jax.dp import plants as pl
from skippy_jax.dp import rwp

DT = 1e-3  # s: the controller rate the observers run at


def _synthetic_rwp(n=6001, Tc=0.182, Gw=-0.071, q_o=0.02):
    """Signals with M' = q1, M'' = q1d exactly (4.27-4.28): M = A sin(w t) + B sin(w2 t)."""
    t = np.arange(n) * DT
    A, w, B, w2 = 2e-3, 7.0, 1e-3, 19.0
    M = A * np.sin(w * t) + B * np.sin(w2 * t)
    q1 = A * w * np.cos(w * t) + B * w2 * np.cos(w2 * t)
    q1d = -A * w**2 * np.sin(w * t) - B * w2**2 * np.sin(w2 * t)
    q2d = (q1d - M / Tc**2) / Gw  # inverts M = Tc^2 (q1d - Gw q2d)
    return t, q1 + q_o, q1d, q2d


def _run_rwp_observer(T, q1_hat, q1d, q2d, Tc=0.182, Gw=-0.071, centred=True):
    f = ob.rwp_offset_observer(centred)

    def step(s, x):
        s, e = f.update(s, x[0], x[1], x[2], Tc, Gw, T, DT)
        return s, e

    xs = jnp.stack([jnp.asarray(q1_hat), jnp.asarray(q1d), jnp.asarray(q2d)], 1)
    return jax.lax.scan(step, f.init(0.0), xs)[1]


def test_rwp_observer_is_the_low_pass_step_response_of_the_offset():
    """On signals obeying M' = q1 exactly, q1_hat - dM/dt = q_o up to the centred difference's
    -(dt^2/12) d3M/dt3 (~1e-8 rad here), so the estimate is the LPF's response to a step of q_o
    applied at the first difference (t = dt): q_o (1 - exp(-(t - dt)/T)), up to the first-order
    hold's half-sample ramp into that first sample, q_o dt/(2T) = 1e-5 rad (measured 1.0e-5).
    Bound 2e-5 rad. The literal, uncentred form (q1_hat[k] - (M[k] - M[k-1])/dt) carries an extra
    (dt/2) d2M/dt2 of up to 1e-4 rad that the 1 rad/s low-pass attenuates at these 7 and 19 rad/s:
    measured 2.0e-5, bound 3e-5 rad."""
    q_o, T = 0.02, 1.0
    t, q1h, q1d, q2d = _synthetic_rwp(q_o=q_o)
    est = np.asarray(jax.jit(_run_rwp_observer)(T, q1h, q1d, q2d))
    ref = q_o * (1 - np.exp(-np.maximum(t - DT, 0.0) / T))
    assert np.max(np.abs(est - ref)) < 2e-5
    assert abs(est[-1] - q_o) < q_o * math.exp(-6.0) + 2e-5  # residual after 6 s: 5e-5 rad
    lit = np.asarray(_run_rwp_observer(T, q1h, q1d, q2d, centred=False))
    assert np.max(np.abs(lit - ref)) < 3e-5


def test_observer_gradient_in_T_matches_finite_differences_and_scan_does_not_retrace():
    """d(estimate at 2 s)/dT by reverse mode vs a central difference (h = 1e-4 s): the map is
    smooth (exp(-t/T)), so the difference's error is O(h^2) ~1e-10 relative; rtol 1e-6. A second
    call with a new T reuses the compiled scan (T is traced)."""
    t, q1h, q1d, q2d = _synthetic_rwp(n=2001)
    traces = []

    def final(T):
        traces.append(1)
        return _run_rwp_observer(T, q1h, q1d, q2d)[-1]

    f = jax.jit(final)
    g = jax.jit(jax.grad(final))(1.0)
    h = 1e-4
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    n = len(traces)
    f(0.7)
    assert len(traces) == n  # no retrace for a new value of the design parameter
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    # closed form of the step response's derivative: -q_o (t/T^2) exp(-t/T) at t = 2 s - dt
    tt = 2.0 - DT
    np.testing.assert_allclose(g, -0.02 * tt * math.exp(-tt), rtol=2e-3)


def test_general_observer_matches_the_rwp_form_4_35_in_closed_loop():
    """RWP (models/rwp.toml), ideal plant, RWP controller, torque mode, exact encoders: a 0.02 rad
    IMU offset removed by (a) the literal 4.35 and (b) the general derivation with the general
    controller-model quantities (L, Ld = m c g sin(q1_hat - a), k = dLd/dq1 from MJX). They differ
    by the sin q1 ~ q1 of 4.28 at |q1| < 0.02 rad, i.e. ~1e-4 of the estimate: bound 1e-5 rad on
    the estimates (measured < 1e-6). Both reach |q_o_hat - 0.02| < 2 mrad after 5 s (measured
    0.13 mrad: the LPF's exp(-5) = 0.13 mrad); the wheel returns to its command (|q2| < 0.02 rad
    at 6 s) once the offset is known."""
    p = sj.load("models/rwp.toml")
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "ideal")
    pc, contact = controller.controller_params(p, "rwp")
    c = commands.hold(DT, 0.0, duration=6.0)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    sens = ml.SensorParams(imu_offset=0.02)

    def run(p, pc, kind):
        opts = ml.LoopOptions(actuation="torque", q2d_source="true", q2_counts=None,
                              motor_counts=None, offset_observer=kind)
        law = rwp.make_control_law(rwp.constants(tree, pc))
        return ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc, options=opts, law=law,
                              sensors=sens)

    a, b = jax.jit(lambda p, pc: (run(p, pc, "rwp"), run(p, pc, "general")))(p, pc)
    assert float(jnp.max(jnp.abs(a.q_o - b.q_o))) < 1e-5
    for tr in (a, b):
        assert bool(ml.metrics(tr).balanced)
        assert float(jnp.max(jnp.abs(tr.q_o[5000:] - 0.02))) < 2e-3
        assert abs(float(tr.y[-1, 1])) < 0.02


@pytest.fixture(scope="module")
def idp():
    p = sj.load("models/idp.toml")  # Kp 0.008 duty/(rad/s): tests/test_motor_loop.py
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "ideal")
    pc, contact = controller.controller_params(p, "rolling")
    c = commands.hold(DT, 0.0, duration=6.0)
    return p, tree, plant, pc, contact, tuple(map(jnp.asarray, (c.q, c.dq, c.ddq)))


def _still_run(idp, options, sensors_of_T):
    p, tree, plant, pc, contact, (qc, dqc, ddqc) = idp
    f = jax.jit(jax.vmap(lambda T: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc,
                                                  options=options, sensors=sensors_of_T(T))))
    tr = f(jnp.array([ob.T_OBSERVER, 1e9]))
    return [jax.tree_util.tree_map(lambda x: x[i], tr) for i in range(2)]


def test_balance_offset_observer_removes_a_0_02_rad_imu_offset_on_idp(idp):
    """idp balancing still (q_c = 0) in motor mode with 5 ms IMU latency, 19-bit / 4096-count
    encoders and the Butterworth velocity estimate; the IMU reads q1 + 0.02 rad. The robot starts
    truly balanced with the observer at 0.

    * without the observer (T = 1e9 s) the controller balances with the crossbar displaced to
      q2 = -1.37 rad (measured): it balances the wrong CoM, so the crossbar must carry the error;
    * with it (T = 1 s) the estimate converges as the low-pass step response: residual
      |q_o_hat - 0.02| < 2 mrad over 5-6 s (issue 3; measured 0.13 mrad = 0.02 exp(-5), the
      filter's own residual), and q2 returns to the command (|q2| < 0.02 rad at 6 s, measured
      6 mrad, still converging with the estimate)."""
    opts = ml.LoopOptions(imu_latency=5, offset_observer="general")
    on, off = _still_run(idp, opts, lambda T: ml.SensorParams(imu_offset=0.02, observer_T=T))
    assert bool(ml.metrics(on).balanced) and bool(ml.metrics(off).balanced)
    assert float(jnp.max(jnp.abs(on.q_o[5000:] - 0.02))) < 2e-3
    assert abs(float(on.y[-1, 1])) < 0.02
    assert float(jnp.max(jnp.abs(off.q_o))) < 1e-6  # T = 1e9 s: the observer does not move
    assert abs(float(off.y[-1, 1])) > 1.0  # the uncompensated offset costs more than 1 rad of q2
    assert float(ml.metrics(on).max_abs_voltage) < float(idp[0].actuator.battery)


def test_com_observer_removes_a_5_mm_com_estimate_error_on_idp(idp):
    """idp balancing still in motor mode (sensors as above); the controller's CoM estimate is
    5 mm off (``com_bias``: c_x_hat = c_x + 5 mm, eq. 7.8). The CoM observer (7.9) must find it:
    residual |c_xo_hat - 5 mm| < 0.5 mm over 5-6 s (measured 0.04 mm: the low-pass's
    5 mm exp(-5) = 0.034 mm plus sensor noise). Without it the crossbar balances the wrong CoM at
    q2 = 1.27 rad (measured); with it q2 returns to 0 (|q2| < 0.02 rad at 6 s, measured 5 mrad).
    The thesis's robot compensated only half of the error (Sec. 7.3, attributed to stiction and
    parameter errors); this model's friction is the smooth tanh law of motor.friction_torque, with
    no stick-slip, and its model is exact, so the full error is found."""
    opts = ml.LoopOptions(imu_latency=5, com_observer=True)
    on, off = _still_run(idp, opts, lambda T: ml.SensorParams(com_bias=0.005, observer_T=T))
    assert bool(ml.metrics(on).balanced) and bool(ml.metrics(off).balanced)
    assert float(jnp.max(jnp.abs(on.cx_o[5000:] - 0.005))) < 5e-4
    assert abs(float(on.y[-1, 1])) < 0.02
    assert abs(float(off.y[-1, 1])) > 1.0


def test_ld_sensitivity_is_m_g_h():
    """k = dLd/dq1 = m g h (h: CoM height above the contact) for a point foot, from MJX by forward
    mode: idp upright, h = c_y = (m1 c1y + m2 (l1 + c2)) / m; the RWP, m c g for every wheel angle
    (its CoM does not move with q2). Closed forms, round-off tolerance."""
    p = sj.load("models/idp.toml")
    t = mjcf.build_tree(p)
    m = 1.41 + 0.44
    h = (1.41 * 0.254 + 0.44 * (0.28 + 0.109)) / m
    k = jax.jit(lambda p: ob.ld_q1_sensitivity(t, p, jnp.zeros(2), contact="point"))(p)
    np.testing.assert_allclose(k, m * 9.81 * h, rtol=1e-12)
    pr = sj.load("models/rwp.toml")
    tr = mjcf.build_tree(pr)
    kr = jax.jit(jax.vmap(lambda q2: ob.ld_q1_sensitivity(tr, pr, jnp.stack([0.0 * q2, q2]),
                                                          contact="point")))(jnp.array([0.0, 1.0, -2.5]))
    np.testing.assert_allclose(kr, 0.55 * 9.81, rtol=1e-8)  # mc = 0.55 kg m (Table 4.1)
