"""Thesis Ch. 3's fault models (skippy_jax.signals.faults) in the closed loops, and ``skippy robustness``.

Most tests share ONE jitted function: idp's motor-mode loop (ideal plant, 5 ms static IMU
latency, no observer) on a 0.3 s hold, of the traced (params, Faults): each fault's effect on what
the controller is given (``Trajectory.y_ctrl``, ``yd_ctrl``) is compared with the true state
(``Trajectory.y``, ``yd``) shifted, offset or held by the stated amount, computed here
independently in numpy. The Skippy side is tested on its pure measurement function (no plant
compile: the file's CPU budget is 90 s).
"""

import json
import math
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.dp import control as controller
from skippy_jax.dp import loop as ml
from skippy_jax.dp import model as mjcf
from skippy_jax.dp import plants as pl
from skippy_jax.signals import commands, filters
from skippy_jax.signals import faults as F

N_LAT = 5  # static IMU latency, samples (5 ms)
BASE = "cd0982d"  # main just before the fault models were merged: "today's loop" (planar controller model)


@pytest.fixture(scope="module")
def idp():
    p = sj.load("models/idp.toml")
    tree = mjcf.build_tree(p)
    plant = pl.make_plant(p, "ideal")
    pc, contact = controller.controller_params(p, "point")
    c = commands.get_command("hold", 1e-3, duration=0.3)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    opts = ml.LoopOptions(actuation="motor", imu_latency=N_LAT)
    # a small initial lean so that q1 moves (a shifted signal is then distinguishable)
    y0 = jnp.array([0.02, 0.0])
    f = jax.jit(lambda p, fz: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc, y0,
                                             options=opts, faults=fz))
    f0 = jax.jit(lambda p: ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc, y0, options=opts))
    return dict(p=p, f=f, f0=f0, args=(plant, tree, pc, contact, qc, dqc, ddqc, y0), opts=opts)


def _same(a, b):
    for k in a._fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)), err_msg=k)


def test_default_path_is_todays_loop(idp, tmp_path, monkeypatch):
    """``faults=None`` (the default) against the loop of commit cd0982d (main before this change,
    read with ``git show`` and imported as its own module): every Trajectory field bit-identical
    (the same program). Skipped where the repository's history is not at hand."""
    try:
        src = subprocess.run(["git", "show", f"{BASE}:skippy_jax/dp/loop.py"], capture_output=True, text=True,
                             check=True, cwd=Path(__file__).parent).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"git history with {BASE} not available")
    import importlib.util

    path = tmp_path / "loop_base.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("loop_base", path)
    old = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(__import__("sys").modules, "loop_base", old)  # dataclasses look the module up
    spec.loader.exec_module(old)
    plant, tree, pc, contact, qc, dqc, ddqc, y0 = idp["args"]
    opts = old.LoopOptions(actuation="motor", imu_latency=N_LAT)
    a = jax.jit(lambda p: old.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc, y0, options=opts))(idp["p"])
    _same(a, idp["f0"](idp["p"]))


def test_zero_faults_match_the_default_path(idp):
    """Every fault size 0 against ``faults=None``: the fault path adds x + 0.0, a hold that never
    holds, a delay of 0 samples (returning its input itself), so the arithmetic is the same; XLA
    compiles a different program for it, whose fusion changes the last bits (measured: relative
    8e-10 at most on 300 steps, on the controller's qdd), hence rtol 1e-7, atol 1e-8, not bitwise. Also: the same key gives bit-identical
    results (deliverable 6), on the faulty path with every random fault on."""
    p = idp["p"]
    a, b = idp["f0"](p), idp["f"](p, F.Faults())
    for k in a._fields:
        np.testing.assert_allclose(np.asarray(getattr(b, k)), np.asarray(getattr(a, k)), rtol=1e-7, atol=1e-8,
                                   err_msg=k)
    fz = F.Faults(key=jax.random.PRNGKey(3), encoder_noise=0.0073, missed_counts=0.01, imu_offset=0.01)
    _same(idp["f"](p, fz), idp["f"](p, fz))


def test_imu_offset_and_latency_shift_q1_exactly(idp):
    """The IMU's q1 the controller is given is the true q1 delayed by the static 5 samples plus the
    traced extra latency, plus the offset: 2 extra samples exactly (array equality: a pure delay and
    one addition); 2.5 samples: the mean of the samples 7 and 8 periods back (interpolation,
    rounding only: 1e-15). The IMU's rate gets the delay and no offset."""
    p, f = idp["p"], idp["f"]
    tr = f(p, F.Faults(imu_offset=0.01, imu_latency=0.002))
    y, yc = np.asarray(tr.y), np.asarray(tr.y_ctrl)
    d = N_LAT + 2
    np.testing.assert_array_equal(yc[d:, 0], y[:-d, 0] + 0.01)
    np.testing.assert_array_equal(np.asarray(tr.yd_ctrl)[d:, 0], np.asarray(tr.yd)[:-d, 0])
    tr = f(p, F.Faults(imu_latency=0.0025))
    y, yc = np.asarray(tr.y), np.asarray(tr.y_ctrl)
    np.testing.assert_allclose(yc[8:, 0], 0.5 * (y[1:-7, 0] + y[:-8, 0]), rtol=0, atol=1e-15)
    assert np.max(np.abs(np.diff(y[:, 0]))) > 1e-5  # q1 moves: the shifts are visible


def test_imu_drift_grows_then_recovers_at_the_stated_rates(idp):
    """Drift 0.01 rad/s for the first 0.1 s, then back to 0 at 2.2 x the rate (Sec. 3.2.3 as read,
    ``DRIFT_RECOVERY_RATIO``): the controller's q1 minus the true q1 (5 samples back) against the
    piecewise-linear drift computed here (1e-3 rad at 0.1 s, zero again 45.5 ms later). Rounding
    of the accumulated sums only: 1e-12."""
    p, f = idp["p"], idp["f"]
    tr = f(p, F.Faults(imu_drift=0.01, drift_t0=0.0, drift_t1=0.1))
    y, yc = np.asarray(tr.y), np.asarray(tr.y_ctrl)
    k = np.arange(y.shape[0])
    want = np.where(k <= 100, 1e-5 * k, np.maximum(0.0, 1e-3 - F.DRIFT_RECOVERY_RATIO * 1e-5 * (k - 100)))
    np.testing.assert_allclose(yc[N_LAT:, 0] - y[:-N_LAT, 0], want[N_LAT:], rtol=0, atol=1e-12)
    assert F.DRIFT_RECOVERY_RATIO == pytest.approx(55.0 / 25.0)


@pytest.mark.parametrize("g, n_held", [(128.0, 46), (93.0, 10), (110.5, 28), (30.0, 0)])
def test_encoder_held_for_table_3_2_duration(idp, g, n_held):
    """A knock of ``g`` at t = 0.1 s: the absolute encoder's q2 the controller sees stays at its
    last valid (pre-knock) sample for every period starting within Table 3.2's CRC-error duration
    (128 g: 45.6 ms -> 46 samples at 1 kHz; 93 g: 9.7 ms -> 10; 110.5 g: midway, 27.65 ms -> 28;
    30 g: none), then reads the true q2 again (quantised to 19 bits, as without faults)."""
    p, f = idp["p"], idp["f"]
    tr = f(p, F.Faults(crc_scale=1.0, knock_g=g, knock_t=0.1))
    y, yc = np.asarray(tr.y), np.asarray(tr.y_ctrl)
    q2m = np.asarray(filters.quantise(jnp.asarray(y[:, 1]), filters.AKSIM2_19BIT))
    k0 = 100
    np.testing.assert_array_equal(yc[k0:k0 + n_held, 1], q2m[k0 - 1])
    np.testing.assert_array_equal(yc[:k0, 1], q2m[:k0])
    np.testing.assert_array_equal(yc[k0 + n_held:, 1], q2m[k0 + n_held:])
    assert np.any(q2m[k0:k0 + n_held] != q2m[k0 - 1]) or n_held == 0  # the true q2 did move meanwhile


def test_table_3_2_interpolation():
    """crc_error_duration at Table 3.2's rows (exact), between them (linear), below 30 g (0) and
    above 128 g (held at 45.6 ms), times the scale."""
    got = np.asarray(F.crc_error_duration(jnp.array([128.0, 93.0, 65.0, 45.0, 30.0, 10.0, 200.0, 79.0])))
    np.testing.assert_allclose(got * 1e3, [45.6, 9.7, 7.5, 4.8, 0.0, 0.0, 45.6, 8.6], rtol=0, atol=1e-12)
    assert float(F.crc_error_duration(93.0, 2.0)) == pytest.approx(0.0194)


def test_encoder_noise_has_table_3_3_rms_and_peak_to_peak(idp):
    """band_noise at Table 3.3's 0.0073 rad: the RMS over 64 keys x 5 s is 0.0073 within sampling
    error (64 x 51 band bins: relative sd of the RMS 1/(2 sqrt(3264)) = 0.9 %; bound 4 %), the
    mean peak to peak over 0.5 s windows 0.033 rad within 10 % (Table 3.3: 0.033; the 10 Hz band
    was chosen for it), and all power at 128 +- 5 Hz. In the loop: the controller's q2 is the true
    q2 plus that key's noise, quantised (within one 19-bit LSB, 1.2e-5 rad)."""
    keys = jax.random.split(jax.random.PRNGKey(1), 64)
    x = np.asarray(jax.vmap(lambda k: F.band_noise(k, 5000, 1e-3, F.TABLE_3_3_RMSE))(keys))
    assert np.sqrt(np.mean(x**2)) == pytest.approx(F.TABLE_3_3_RMSE, rel=0.04)
    w = x.reshape(64, 10, 500)
    assert np.mean(w.max(-1) - w.min(-1)) == pytest.approx(F.TABLE_3_3_PTPE, rel=0.10)
    spec = np.abs(np.fft.rfft(x, axis=1)) ** 2
    fr = np.fft.rfftfreq(5000, 1e-3)
    assert np.sum(spec[:, np.abs(fr - 128.0) > 5.0 + 1e-9]) < 1e-20 * np.sum(spec)
    p, f = idp["p"], idp["f"]
    key = jax.random.PRNGKey(5)
    tr = f(p, F.Faults(key=key, encoder_noise=F.TABLE_3_3_RMSE))
    n = np.asarray(F.band_noise(jax.random.fold_in(key, 1), tr.y.shape[0], 1e-3, F.TABLE_3_3_RMSE))
    y, yc = np.asarray(tr.y), np.asarray(tr.y_ctrl)
    np.testing.assert_allclose(yc[:, 1], y[:, 1] + n, rtol=0, atol=2 * np.pi / 2**19)
    assert np.std(yc[:, 1] - y[:, 1]) > 0.003


def test_missed_counts_rate_and_size():
    """missed_counts_step: a miss loses exactly 4 counts (4 x 2 pi / 4096 rad) against the motion;
    over 2e5 one-turn intervals at Sec. 3.1.3's 12/7700 per turn the misses per turn are 12/7700
    within 4 binomial sd (sd = sqrt(p / n) = 8.8e-5)."""
    lsb = 2 * np.pi / 4096
    assert float(F.missed_counts_step(0.0, 0.5, 0.1, 1.0)) == pytest.approx(-4 * lsb)
    assert float(F.missed_counts_step(0.0, -0.5, 0.1, 1.0)) == pytest.approx(4 * lsb)
    assert float(F.missed_counts_step(0.0, 0.5, 0.6, 1.0)) == 0.0
    u = jax.random.uniform(jax.random.PRNGKey(0), (200000,))
    err = np.asarray(jax.vmap(lambda ui: F.missed_counts_step(0.0, 1.0, ui, F.MISSED_COUNTS))(u))
    rate = np.mean(err != 0)
    assert abs(rate - 12 / 7700) < 4 * math.sqrt(12 / 7700 / 2e5)
    np.testing.assert_allclose(err[err != 0], -4 * lsb)


def test_model_errors_within_bounds():
    """perturb_params: every mass within +-5 %, every CoM coordinate within +-5 mm, F25 within
    +-10 % (skippy2d), not all the same draw; zero errors leave every value bit-identical."""
    p = sj.load("models/idp.toml")
    pp = F.perturb_params(p, F.Faults(key=jax.random.PRNGKey(2), mass_err=0.05, com_err=0.005))
    r = [float(pp.body1.mass / p.body1.mass) - 1, float(pp.body2.mass / p.body2.mass) - 1]
    assert all(0 < abs(x) <= 0.05 for x in r) and r[0] != r[1]
    for b in ("body1", "body2"):
        for c in ("com_x", "com_y"):
            assert 0 < abs(float(getattr(getattr(pp, b), c) - getattr(getattr(p, b), c))) <= 0.005
    same = F.perturb_params(p, F.Faults(key=jax.random.PRNGKey(2)))
    assert float(same.body1.mass) == float(p.body1.mass) and float(same.body2.com_y) == float(p.body2.com_y)
    ps = sj.load("models/skippy2d.toml")
    pk = F.perturb_params(ps, F.Faults(key=jax.random.PRNGKey(2), f25_err=0.1))
    for k in ("main_F25", "ankle_F25"):
        assert 0 < abs(float(getattr(pk.springs, k) / getattr(ps.springs, k)) - 1) <= 0.1


def test_skippy_measurement_faults():
    """Skippy's faulty measurement (skippy_sensor_faults, pure; no plant compile) on a synthetic
    Measurement: the IMU's torso angle q4 + q5 + q67 gets the offset, the encoders' q5, q67 the
    noise sample, and q4 seen = torso seen - q5 seen - q67 seen (Sec. 7.1.9); a 128 g shock (a
    velocity change of 128 g x 1 ms) holds q5, q67, q10_hip for 46 periods; missed counts move the
    nut by 4 counts x lead / 4096."""
    from skippy_jax.skippy.control import Measurement

    z = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    m = Measurement(q4=z(0.1), q5=z(0.2), q10=z(0.048), q67=z(0.3), q4d=z(0.0), q5d=z(0.0), q67d=z(0.0),
                    q10d=z(0.0), q10_hip=z(0.048), q10d_hip=z(0.0), nut=z(0.048), nutd=z(0.0), toe_z=z(0.0))
    lead = 0.004
    f = F.Faults(imu_offset=0.01, crc_scale=1.0, missed_counts=1.0)
    fs = F.skippy_fault_state(f, m, jnp.zeros(2), 1e-3)
    seen, fs = F.skippy_sensor_faults(f, fs, m, (z(0.001), z(-0.002), z(0.0)), 0.0, jnp.zeros(2), True, 1e-3, lead)
    assert float(seen.q4 + seen.q5 + seen.q67) == pytest.approx(0.6 + 0.01, abs=1e-15)
    assert float(seen.q5) == pytest.approx(0.201) and float(seen.q67) == pytest.approx(0.298)
    # with the firmware's 4-bar the hip's error reaches q10_hip: n67 / (dq67/dq10), against the
    # 4-bar's own inverse (kinematics.q10_at_hip, Newton to machine precision) at q67 + n67
    # (first order in 2 mrad: the curvature's share, measured, is < 1e-3 of it)
    from skippy_jax.skippy import kinematics as K

    kine = sj.load("models/skippy2d.toml").kine
    q67 = K.hip_angle(z(0.048), kine)
    mk = m._replace(q67=q67)
    fk = F.skippy_fault_state(f, mk, jnp.zeros(2), 1e-3)
    seen_k, _ = F.skippy_sensor_faults(f, fk, mk, (z(0.0), z(-0.002), z(0.0)), 0.0, jnp.zeros(2), True, 1e-3, lead,
                                       kine=kine)
    exact = float(K.q10_at_hip(q67 - 0.002, kine)) - 0.048
    assert float(seen_k.q10_hip) - 0.048 == pytest.approx(exact, rel=1e-3) and abs(exact) > 5e-5
    assert float(seen.q10_hip) == 0.048  # without the 4-bar (the DP-style call): the true q10
    # a shock: the velocity jumps by 128 g over one period; the next measurement moves but is held
    v = jnp.array([0.0, 128.0 * F.G0 * 1e-3])
    m2 = m._replace(q5=z(0.25), q67=z(0.35), q10_hip=z(0.05), nut=z(0.048 + lead / 2))
    n_held = 0
    for k in range(1, 60):
        seen2, fs = F.skippy_sensor_faults(f, fs, m2, (z(0.0), z(0.0), z(0.0)), k * 1e-3, v if k == 1 else v,
                                           False, 1e-3, lead)
        n_held += float(seen2.q5) == pytest.approx(0.201)
        if k == 1:
            assert float(seen2.nut - m2.nut) == pytest.approx(-4 * lead / 4096)
    assert n_held == 46


def test_friction_profile_closed_form():
    """friction_profile against its closed form evaluated here in numpy (independent code):
    odd in w, 0 at rest; far above the stiction band (w = +-200 rad/s >> 5 rad/s, tanh(200) = 1
    and exp(-1600) = 0 in float64) it is size (tau_c + b |w|) with the sign of w; its viscous
    slope there (central difference) is size b; its peak (the breakaway, at ~2 rad/s) lies
    between tau_c and STICTION_RATIO tau_c (1.41 tau_c here: the tanh smoothing keeps it below
    the 1.5 x bound). And in the motor model: the joint torque falls by G eta x the extra friction
    (no clip binding), rounding only (1e-15)."""
    tau_c, b, s = 1.5e-3, 1e-7, 3.0
    w = np.array([-200.0, -7.0, -2.0, -0.3, 0.0, 0.3, 2.0, 7.0, 200.0])
    got = np.asarray(F.friction_profile(s, tau_c, b, jnp.asarray(w)))
    want = s * (b * w + np.tanh(w / 1.0) * tau_c * (1 + 0.5 * np.exp(-(w / 5.0) ** 2)))
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
    np.testing.assert_array_equal(got, -got[::-1])
    assert got[4] == 0.0
    assert got[-1] == pytest.approx(s * (tau_c + b * 200.0), rel=1e-14)
    h = 1e-3
    slope = (F.friction_profile(s, tau_c, b, 200.0 + h) - F.friction_profile(s, tau_c, b, 200.0 - h)) / (2 * h)
    assert float(slope) == pytest.approx(s * b, rel=1e-6)
    grid = np.asarray(F.friction_profile(1.0, tau_c, b, jnp.linspace(0.0, 20.0, 20001)))
    assert 1.35 * tau_c < grid.max() < F.STICTION_RATIO * tau_c and 1.5 < np.argmax(grid) * 1e-3 < 2.5
    from skippy_jax.physics import motor as M

    m = M.dcx22l_capstan()
    a = M.motor_outputs(m, 5.0, 100.0)
    fx = F.friction_profile(s, tau_c, b, 100.0)
    c = M.motor_outputs(m, 5.0, 100.0, extra_friction=fx)
    assert float(a.torque - c.torque) == pytest.approx(float(12.5 * 0.95 * fx), rel=1e-12)
    assert float(c.current) == float(a.current)


def test_sagged_battery_clip_binds_at_v_nom_minus_r_int_current():
    """battery_at_full_duty on a case where the clip binds (40 V asked of a 24 V battery, the
    DCX22L at 100 rad/s, R_int 0.5 ohm): the motor model's applied voltage equals
    V_nom - R_int |I| with I its own current (the brief's sag law, self-consistent), I the closed
    form (V_nom - ke w) / (R + R_int) = 18.77 A, below the 30 A limit (smooth-clip corner error
    w exp(-d/w) < 1e-30 here: rtol 1e-12); the same mirrored for -40 V at -100 rad/s; R_int = 0
    gives the nominal 24 V exactly; and below the clip the command passes unchanged."""
    from skippy_jax.physics import motor as M

    m = M.dcx22l_capstan(battery_voltage=24.0)
    for sgn in (1.0, -1.0):
        w = sgn * 100.0
        vb = F.battery_at_full_duty(24.0, 0.5, m.R, sgn * m.ke * w, m.current_limit)
        mo = M.motor_outputs(m, sgn * 40.0, w, battery=vb)
        i_cf = (24.0 - m.ke * 100.0) / (m.R + 0.5)
        assert float(sgn * mo.current) == pytest.approx(i_cf, rel=1e-12)
        assert float(sgn * mo.voltage) == pytest.approx(float(F.sagged_battery(24.0, 0.5, mo.current)), rel=1e-12)
        assert float(sgn * mo.voltage) == pytest.approx(24.0 - 0.5 * i_cf, rel=1e-12)
    assert float(F.battery_at_full_duty(24.0, 0.0, m.R, 1.46, m.current_limit)) == 24.0
    vb = F.battery_at_full_duty(24.0, 0.5, m.R, 1.46, m.current_limit)
    assert float(M.motor_outputs(m, 5.0, 100.0, battery=vb).voltage) == pytest.approx(5.0, rel=1e-12)


def test_battery_sag_in_the_loop_limits_the_current(idp):
    """In the shared idp loop with the battery lowered to 3 V and the servo gain raised (traced
    values: no recompile) so that the clip binds from the first plant step, where the crossbar is
    at rest (back-EMF 0): the period's largest current (``Trajectory.demand_current[0]``, the
    first step's) is V_nom / R = 4.286 A without sag and V_nom / (R + R_int) = 2.5 A with
    R_int = 0.5 ohm, i.e. the battery gave V_nom - R_int I = 1.75 V (smooth-clip corners only:
    rtol 1e-9)."""
    p = idp["p"].set("actuator.battery", 3.0).set("actuator.Kp", 1.0)
    R = float(p.actuator.R)
    for r_int in (0.0, 0.5):
        tr = idp["f"](p, F.Faults(battery_sag=r_int))
        assert float(tr.max_abs_voltage[0]) > 4.0  # the command is beyond the battery: the clip binds
        assert float(tr.demand_current[0]) == pytest.approx(3.0 / (R + r_int), rel=1e-9)


def test_friction_in_the_loop_lowers_the_torque_by_the_profile(idp):
    """In the shared idp loop with friction = 20 (the no-load friction profile x 20 added): the
    joint torque of each period is G eta (kt i - f_nom(w) - f_x(w)) with i the recorded current
    and w = G q2' at the period's end, over the last 0.1 s (slow motion: the period-mean torque
    against its last step's current then differs by <= 0.01 N m, the friction-free run's own
    residual, measured); with the extra profile f_x subtracted the residual stays below 0.05 N m
    while f_x's torque reaches 0.4 N m, which without it would be unexplained."""
    p = idp["p"]
    m = ml.motor_from_params(p)
    G, eta, kt = float(m.gear), float(m.efficiency), float(m.kt)

    def resid(tr, s):
        w = G * np.asarray(tr.yd[1:, 1])
        fn = float(m.viscous_friction) * w + float(m.static_friction) * np.tanh(w / float(m.stiction_velocity))
        fx = G * eta * np.asarray(F.friction_profile(s, float(m.static_friction), float(m.viscous_friction), w))
        r = np.asarray(tr.tau[:-1]) - G * eta * (kt * np.asarray(tr.current[:-1]) - fn) + fx
        return np.max(np.abs(r[-100:])), np.max(np.abs(fx[-100:]))

    r0, _ = resid(idp["f"](p, F.Faults()), 0.0)
    tr = idp["f"](p, F.Faults(friction=20.0))
    r, fx = resid(tr, 20.0)
    r_without, _ = resid(tr, 0.0)
    assert r0 < 0.015 and r < 0.05 and fx > 0.4 and r_without > 0.4


def _cli(args, capsys):
    from skippy_jax.app import cli

    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_robustness_command_small_batch_and_reproducible(tmp_path, capsys):
    """``skippy robustness idp`` on 8 trials of a 0.3 s hold with two faults: metrics.json carries
    success_rate, ci95 (Wilson: 8/8 gives [0.676, 1]) per group (none, each fault, all) and the
    failure modes; trials.csv one row per rollout; outcomes.png. The same seed twice gives
    bit-identical trials.csv and metrics (deliverable 6); another seed other draws."""
    from skippy_jax.app import robustness as R

    args = ["robustness", "idp", "--command", "hold", "--duration", "0.3", "--trials", "8", "--fault",
            "imu_offset=0.01", "--fault", "encoder_noise=0.0073", "--quiet"]
    outs = []
    for seed, name in ((0, "a"), (0, "b"), (1, "c")):
        rc, out, err = _cli(args + ["--seed", str(seed), "--out", str(tmp_path / name)], capsys)
        assert rc == 0, err
        outs.append(tmp_path / name)
    doc = json.loads((outs[0] / "metrics.json").read_text())
    assert set(doc["groups"]) == {"none", "imu_offset", "encoder_noise", "all"}
    for g in doc["groups"].values():
        assert {"success_rate", "ci95", "n", "failures"} <= set(g)
        assert set(g["failures"]) == {"fell", "limit_broken", "diverged"}
        lo, hi = g["ci95"]
        assert lo <= g["success_rate"] <= hi
    assert doc["groups"]["all"]["n"] == 8 and doc["success_rate"] == doc["groups"]["all"]["success_rate"]
    assert R.wilson(8, 8)[0] == pytest.approx(0.6756, abs=1e-4)
    assert (outs[0] / "outcomes.png").stat().st_size > 1000
    rows = (outs[0] / "trials.csv").read_text()
    assert rows.count("\n") == 1 + 1 + 3 * 8
    assert rows == (outs[1] / "trials.csv").read_text()
    b = json.loads((outs[1] / "metrics.json").read_text())
    assert {k: v for k, v in doc.items() if k != "seconds"} == {k: v for k, v in b.items() if k != "seconds"}
    assert rows != (outs[2] / "trials.csv").read_text()


@pytest.mark.parametrize("extra, needle", [
    (["--fault", "gremlins=1"], "--fault 'gremlins' is unknown"),
    (["--fault", "imu_offset=-0.1"], "imu_offset = -0.1 rad is out of range"),
    (["--fault", "mass=nan"], "mass = nan 1 is out of range"),
    (["--fault", "friction=-1"], "friction = -1 x no-load friction is out of range"),
    (["--fault", "friction=nan"], "friction = nan x no-load friction is out of range"),
    (["--fault", "battery_sag=-0.1"], "battery_sag = -0.1 ohm is out of range"),
    (["--fault", "battery_sag=nan"], "battery_sag = nan ohm is out of range"),
    (["--fault", "spring_f25=0.1"], "spring_f25 applies to skippy2d only"),
    (["--fault", "imu_latency"], "expected NAME=VALUE"),
    (["--trials", "0"], "--trials = 0 is out of range"),
])
def test_robustness_bad_input_refused_before_compiling(tmp_path, capsys, compile_counter, extra, needle):
    """Bad faults and trial counts: ``skippy: error: ...`` naming the fault, its value, unit and
    range, exit status 2, nothing compiled, nothing written."""
    args = ["robustness", "idp", "--command", "hold", "--trials", "4", "--out", str(tmp_path / "o"), "--quiet"]
    if extra[0] == "--trials":
        args[args.index("--trials") + 1] = extra[1]
        extra = []
    with compile_counter as cc:
        rc, out, err = _cli(args + extra, capsys)
    assert rc == 2
    assert err.startswith("skippy: error: ") and needle in err, err
    assert cc.compiles == 0
    assert not (tmp_path / "o").exists()
