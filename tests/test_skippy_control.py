"""Tests of skippy_jax.skippy.control: Skippy's balance controller (Secs. 7.2-7.4) on the MJX plant.

What each test compares against:

* pole placement on the controller's own model: the law 4.16 closed around the rigid-ankle
  model it assumes must put the linearised poles exactly at lambda1 = -1/Tc, lambda2 = lambda3 =
  -4.5 and lambda4 = -6 1/s (an independent check of 7.1-7.6, 4.17-4.18 and 4.22);
* the CoM observer (7.9) against its closed form on synthetic signals obeying L' = -m g c_x;
* the MJX plant (contact, loops, springs, DC motor) for the 10 s motor-mode balance with a 5 ms
  IMU latency and a 5 mm CoM-estimate offset (the must-show), and the loop closure residual;
* the balance loop written out in the test (measure, controller update, motor substeps) for
  ``balance_rollout``, the hop's closed loop on its no-push schedule;
* a linearisation of the controller on the tree with the ankle free on a torsional spring of the
  plant's stiffness, which shows why the law reads the ankle's measured rate (and the simulation
  agrees).

Finding (reported, not hidden). With Table 7.2's ankle spring on Table 7.3's P8/P9 the plant's
ankle is soft: 67 N m/rad at the operating point (3.6 cm lever arm; q5 = 0.189 rad under load).
Eq. 7.1's literal law (q5' = 0 in its momenta, ``BalanceConfig(ankle_rate=False)``) with the
thesis's poles is unstable on it: a growing 0.8 Hz oscillation (linearised pair 1.6 +- 4.9j 1/s);
in an earlier measurement of this suite the plant fell after ~3.5 s with the 5 mm offset. The
default law adds the measured ankle rate (the AksIM-2 on the ankle) to its momenta L and m c_x'
(skippy_control's module doc); its linearisation is stable with the same poles, and the
balance tests here run it on the nominal spring, as the must-show asks.

Numerics: float64 (conftest). One jitted balance rollout (``config`` and the plant static, the
parameters traced) serves every simulation here; compile time dominates on 2 CPU cores.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import plant as SP
from skippy_jax.physics import springs as S
from skippy_jax.physics.planar import rotate
from skippy_jax.skippy.kinematics import hopper_gq_checked
from skippy_jax.skippy.model import skippy_H_C

Q10 = 0.048  # m: the thesis's leg-angle command (Sec. 7.4)
T_BALANCE = 10.0  # s
OFFSET = 0.005  # m: CoM-estimate offset


@pytest.fixture(scope="module")
def p_nominal():
    return skippy_jax.load("models/skippy2d.toml")


@pytest.fixture(scope="module")
def p(p_nominal):
    return p_nominal  # Table 7.2's ankle spring (F25 = 955 N)


@pytest.fixture(scope="module")
def plant(p_nominal):
    return SP.build_skippy_plant(p_nominal)


@pytest.fixture(scope="module")
def tree(p_nominal):
    return SC.build_controller_tree(p_nominal)


CONFIG = SC.BalanceConfig(imu_latency=0.005, observer=True)


@pytest.fixture(scope="module")
def rollout(plant, tree):
    """The 10 s balance, jitted once; its start (the static equilibrium at q10 = 0.048 m) comes
    from :func:`SC.reference_state`'s own compiled function (nothing here differentiates)."""
    f = jax.jit(lambda p, u, off, ref: SC.balance_rollout(plant, tree, p, u, cx_offset=off, config=CONFIG, ref=ref))
    n = int(round(T_BALANCE / CONFIG.control_dt))
    return lambda p, off, u=None: f(p, jnp.full(n, Q10) if u is None else u, jnp.asarray(off),
                                    SC.reference_state(plant, p, Q10))


@pytest.fixture(scope="module")
def balanced_run(rollout, p):
    return rollout(p, OFFSET)


@pytest.fixture(scope="module")
def ref(plant, p):
    """The reference state at q10 = 0.048 m (equilibrium, its q4 and holding voltage):
    :func:`SC.reference_state`'s own compiled function, the one the rollout fixture uses."""
    return SC.reference_state(plant, p, Q10)


@pytest.fixture(scope="module")
def eq(ref):
    """The plant's static equilibrium at q10 = 0.048 m: the reference state's qpos
    (:func:`SP.skippy_init` sets it from :func:`SP.static_equilibrium`; ``mjx.forward`` leaves
    qpos as it is)."""
    return ref.d


def _value_and_jacobian(f):
    """x -> (f(x), aux, df/dx) of ``f(x) -> (y, aux)`` in one jitted function (forward mode:
    jax.linearize, then the JVP over the basis), so a Newton loop and its Jacobian compile once."""
    def fj(x):
        y, jvp, aux = jax.linearize(f, x, has_aux=True)
        return y, aux, jax.vmap(jvp, out_axes=1)(jnp.eye(x.shape[0], dtype=x.dtype))

    return jax.jit(fj)


# --------------------------------------------------------------------------------------------
# The law on its own model, the observer
# --------------------------------------------------------------------------------------------


def test_law_places_the_poles_on_its_own_model(p, tree, eq):
    """Closed around the rigid-ankle model it assumes (q10'' imposed, q4'' from the q4 row of
    7.3), the law's linearisation at the balanced state has eigenvalues -1/Tc(q), -4.5, -4.5, -6
    (1/s). Tolerance 1e-3 1/s: the double pole at -4.5 splits by sqrt(round-off) (~3e-5 seen)."""
    pc = SC.controller_params(p)
    q5 = eq.qpos[3]

    def f(x):
        y, yd = x[:2], x[2:]
        out = SC.control_law(tree, pc, y, yd, q5, Q10)
        q, qd, _ = SC.controller_q(pc, y, yd, q5)
        cm = skippy_jax.skippy.info.skippy_controller_model(tree, pc, q, qd)
        H, C = cm.bal.HX, cm.CG
        q4dd = (-C[1] - H[1, 2] * out.qdd) / H[1, 1]
        return jnp.concatenate([yd, jnp.stack([q4dd, out.qdd])]), out.Tc

    fj = _value_and_jacobian(f)
    x = jnp.array([float(eq.qpos[2]), Q10, 0.0, 0.0])
    for _ in range(4):  # Newton on q4: the rigid model's own balance (c_x = 0)
        F, _, J = fj(x)
        x = x.at[0].add(-F[2] / J[2, 0])
    _, Tc, J = fj(x)
    Tc = float(Tc)
    ev = np.sort(np.linalg.eigvals(np.asarray(J)).real)
    np.testing.assert_allclose(ev, np.sort([-1 / Tc, -4.5, -4.5, -6.0]), atol=1e-3)


def test_controller_model_from_the_law_s_own_loops_equals_solving_them_again(p, tree):
    """``control_law`` hands the controller model the loops' G and velocity-product terms g it
    solved for its consistent (q, qd) (``skippy_controller_model(..., gq=...)``) instead of
    solving the loops again. Compared against solving them again (``gq=None``): every output (H_G,
    C_G, mass, CoM, balance quantities) at 12 random states (q4 +-0.1 rad, q10 30-70 mm, q5
    +-0.05 rad, rates up to ~1 rad/s and 0.1 m/s). Tolerance 1e-11 relative: solving again adds
    the Baumgarte terms (q_n - q) / T^2 with T = 0.02 s of two equal solutions, round-off times
    2500 (1.9e-13 seen)."""
    pc = SC.controller_params(p)
    model = jax.jit(lambda y, yd, q5: (lambda q, qd, G, g, _: (
        skippy_jax.skippy.info.skippy_controller_model(tree, pc, q, qd, gq=(G, g)),
        skippy_jax.skippy.info.skippy_controller_model(tree, pc, q, qd)))(*SC._controller_gq(pc, y, yd, q5)))
    rng = np.random.default_rng(7)
    Y = np.stack([rng.uniform(-0.1, 0.1, 12), rng.uniform(0.03, 0.07, 12)], 1)
    YD = rng.normal(size=(12, 2)) * [1.0, 0.1]
    Q5 = rng.uniform(-0.05, 0.05, 12)
    a, b = jax.vmap(model)(jnp.asarray(Y), jnp.asarray(YD), jnp.asarray(Q5))
    for la, lb in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), rtol=1e-11, atol=1e-11 * np.max(np.abs(lb)))


def test_com_observer_closed_form():
    """7.9 on synthetic signals: c_x = A sin(w t), L = (m g A / w) cos(w t) (so L' = -m g c_x
    exactly) and c_x_hat = c_x + offset. The input c_x_hat + (dL/dt)/(m g) is then the offset up
    to the backward difference's error (m g A w dt / 2 over m g: A w dt / 2 = 1.5e-5 m here), so
    the estimate follows offset (1 - exp(-t/T)) of the zero-order-hold low-pass. Tolerance
    5e-5 m: that error filtered, plus nothing else."""
    obs = SC.com_observer(1.0)
    m, g, dt, A, w, off = 5.47, 9.81, 1e-3, 0.01, 3.0, 0.005
    t = np.arange(1, 5001) * dt
    cx = A * np.sin(w * t)
    L = m * g * A / w * np.cos(w * t)
    s = obs.init(jnp.asarray(m * g * A / w))

    def step(s, xs):
        return obs.update(s, xs[0], xs[1], m, g, dt)

    _, cxo = jax.lax.scan(step, s, (jnp.asarray(cx + off), jnp.asarray(L)))
    expect = off * (1 - np.exp(-t))
    np.testing.assert_allclose(np.asarray(cxo), expect, atol=5e-5)


# --------------------------------------------------------------------------------------------
# The must-show: 10 s in motor mode on the MJX plant with latency and a CoM offset
# --------------------------------------------------------------------------------------------


def test_balances_10s_with_latency_and_offset_removed_by_observer(balanced_run, plant, p):
    """skippy2d (Table 7.2's ankle spring) balances 10 s at q10 = 0.048 m in motor mode
    (1 kHz law -> integrated velocity -> 5 kHz servo -> DC motor in the MJX plant) with a 5 ms IMU
    latency and a 5 mm CoM-estimate offset that the observer removes. Checks:

    * balanced: never fell (|q4 - q4_ref| < 0.5 rad), toe never left the ground, loops closed;
    * the observer's estimate ends within 0.3 mm of the offset plus the model's own c_x error
      (the plant's 1 g follower/rocker/nut, absent from the controller's tree, put the true CoM
      ~0.05 mm from the model's: a real offset the observer sees too; measured end: 5.052 mm);
    * the c_x the law uses ends within 0.1 mm of the true c_x (mean over the last second;
      measured ~2 um): the offset is removed;
    * q10 ends within 1 mm of the command (mean over the last second; without the observer a
      5 mm offset holds it ~30 mm away);
    * the servo never saturates (max |V| < 24 V).
    Tolerances are a few times the settled values: the observer is still converging (1 s time
    constant) from the start transient."""
    tr, m = balanced_run
    assert bool(m.balanced), m
    model_offset = float(np.mean(np.asarray(tr.cx_ctrl - tr.cx_true - OFFSET + tr.cxo)[:50]))
    assert abs(model_offset) < 2e-4  # the controller's tree vs the plant (1 g bodies)
    assert abs(float(m.final_cxo) - (OFFSET + model_offset)) < 3e-4, (float(m.final_cxo), model_offset)
    assert abs(float(m.final_cx_error)) < 1e-4, float(m.final_cx_error)
    assert abs(float(m.final_q10_error)) < 1e-3, float(m.final_q10_error)
    assert float(m.max_abs_voltage_cmd) < 24.0  # the servo never saturates
    print(f"\nresidual CoM offset after 10 s: law c_x - true c_x = {float(m.final_cx_error) * 1e3:.4f} mm; "
          f"observer {float(m.final_cxo) * 1e3:.4f} mm for {OFFSET * 1e3} mm + model {model_offset * 1e3:.4f} mm; "
          f"max |q4 - q4_ref| {float(m.max_q4_error):.4f} rad; max |V| {float(m.max_abs_voltage_cmd):.2f} V commanded")


def test_settled_start_is_where_the_observer_converges(balanced_run, plant, tree, p, ref):
    """The hop's settled start (``init(settled=True)``, HopConfig.settled_start: the firmware
    stands balanced before it hops) puts the observer's estimate at its fixed point at rest at the
    reference state, the law's c_x there plus the CoM-estimate offset. Compared against the 10 s
    closed-loop balance above, whose observer starts at 0 and converges on the MJX plant (10 time
    constants: e^-10 of the 5 mm left): its final estimate. Tolerance 1e-4 m: the closed loop
    ends a few um off the rest state (the latency's and the servo's small motion, the 1 g bodies
    the tree lacks: measured in the output); a wrong sign or a missed offset is off by 5-10 mm.
    The law then starts at c_x = 0 (its own output at the start, to round-off)."""
    tr, m = balanced_run
    ctrl = SC.balance_controller(tree, CONFIG)
    mxc = SC.apply_controller_params(tree, p)
    meas = SC.measure(plant, p, ref.d)

    @jax.jit
    def settled(q4_err):
        s = ctrl.init(p, meas._replace(q4=meas.q4 + q4_err), Q10, mx=mxc, settled=True, cx_offset=OFFSET)
        _, st = ctrl.update(s, p, meas._replace(q4=meas.q4 + q4_err), Q10, OFFSET, mx=mxc)
        return s.cxo, st.out.cx

    cxo, cx0 = (float(v) for v in settled(0.0))
    cxo_imu, cx0_imu = (float(v) for v in settled(0.0175))  # the VN100's 1 deg offset (Table 3.4)
    print(f"\nsettled estimate {cxo * 1e3:.4f} mm, the 10 s balance's final {float(m.final_cxo) * 1e3:.4f} mm; "
          f"law's c_x at the start {cx0:.1e} m; with a 17.5 mrad IMU offset {cxo_imu * 1e3:.3f} mm, c_x {cx0_imu:.1e} m")
    assert abs(cxo - float(m.final_cxo)) < 1e-4, (cxo, float(m.final_cxo))
    assert abs(cx0) < 1e-9 and abs(cx0_imu) < 1e-9
    assert abs(cxo_imu - cxo) > 5e-3  # the IMU's offset moves the estimate (~0.58 m x 17.5 mrad)


def test_settled_observer_holds_its_estimate_past_the_observer_delay(plant, tree, p, ref):
    """A settled start, at rest at the reference state with a 5 mm CoM-estimate offset, under the
    hop's config (the observer held for ``observer_delay`` = 0.3 s after the start): the estimate
    stays at its settled value through the hold and after it, where the observer's low-pass takes
    over (at rest its input is the fixed point itself). Until 2026-12-22 the low-pass started at 0
    while the estimate started settled: at 0.3 s the estimate dropped by the whole offset (4.06 ->
    0 mm) and relearned it over ~1 s, in every hop and every landing's restart. Tolerance 1e-7 m: at
    rest the only change is the low-pass's round-off over 400 periods (an error is mm-sized)."""
    from skippy_jax.skippy import hop as H

    cfg = H.HopConfig.from_params(p).balance
    assert cfg.observer_delay == pytest.approx(0.3)
    ctrl = SC.balance_controller(tree, cfg)
    mxc = SC.apply_controller_params(tree, p)
    meas = SC.measure(plant, p, ref.d)

    @jax.jit
    def run():
        s0 = ctrl.init(p, meas, Q10, mx=mxc, settled=True, cx_offset=OFFSET)
        _, cxo = jax.lax.scan(lambda s, _: (lambda r: (r[0], r[1].cxo))(ctrl.update(s, p, meas, Q10, OFFSET, mx=mxc)),
                              s0, None, length=400)
        return s0.cxo, cxo

    cxo0, cxo = run()
    cxo = np.asarray(cxo)
    assert abs(float(cxo0)) > 4e-3  # the offset is in the settled estimate
    assert np.max(np.abs(cxo - float(cxo0))) < 1e-7, (float(cxo0), cxo[295:305])


def test_imu_calibration_recovers_the_imu_offset(plant, tree, p, ref):
    """HopConfig.imu_calibration (:func:`skippy.hop.settled_imu_correction`): standing balanced at
    the reference state, the correction the firmware computes from the IMU's reading is the IMU's
    offset, compared against the offset injected: 0, -17.5 and +17.5 mrad (Table 3.4's VN100) and
    a drifted 5 mrad. Tolerance 3e-4 rad: what the controller's own model error (the plant's 1 g
    bodies it lacks: a 0.06 mm fixed point, test above) looks like as an angle at the CoM's ~0.5 m
    height, ~1e-4 rad, the same for every offset (checked: the corrections minus the offsets agree
    to 2e-6 rad); a wrong sign is off by 35 mrad. After the correction the settled observer's
    fixed point is 0 to 1e-9 m (Newton's 3 steps converged), where without it it is the offset's
    ~10 mm."""
    from skippy_jax.skippy import hop as H

    ctrl = SC.balance_controller(tree, CONFIG)
    mxc = SC.apply_controller_params(tree, p)
    meas = SC.measure(plant, p, ref.d)

    @jax.jit
    def calibrate(off):
        seen = meas._replace(q4=meas.q4 + off)
        dq = H.settled_imu_correction(ctrl, p, seen, Q10, mxc)
        after = ctrl.init(p, seen._replace(q4=seen.q4 - dq), Q10, mx=mxc, settled=True).cxo
        before = ctrl.init(p, seen, Q10, mx=mxc, settled=True).cxo
        return dq, after, before

    offs = np.array([0.0, -0.0175, 0.0175, 0.005])
    got = [tuple(float(v) for v in calibrate(jnp.asarray(o))) for o in offs]
    dq = np.array([g[0] for g in got])
    print("\nIMU offsets (mrad) " + ", ".join(f"{o * 1e3:+.1f} -> correction {d * 1e3:+.4f}" for o, d in zip(offs, dq))
          + f"; fixed point after {max(abs(g[1]) for g in got):.1e} m, before up to {max(abs(g[2]) for g in got) * 1e3:.2f} mm")
    np.testing.assert_allclose(dq, offs, atol=3e-4)
    assert np.ptp(dq - offs) < 2e-5  # the model's own error, the same at every offset
    assert all(abs(g[1]) < 1e-9 for g in got)
    assert abs(got[2][2]) > 5e-3  # uncorrected, the 17.5 mrad offset moves the fixed point by ~10 mm


def test_imu_calibration_program_does_not_grow_with_its_newton_steps(plant, tree, p, ref):
    """The calibration's Newton steps are a loop in the program, not copies: the traced
    ``settled_imu_correction`` has as many equations at 1, 3 and 6 steps (unrolled in Python, as
    before 2026-12-24, each step added a whole settled start and its derivative: 13.5k equations
    then, 60 % of the whole hop's jaxpr). Only traced, nothing compiled; the values are the test
    above's."""
    from skippy_jax.app.bench import _count_eqns
    from skippy_jax.skippy import hop as H

    ctrl = SC.balance_controller(tree, CONFIG)
    mxc = SC.apply_controller_params(tree, p)
    meas = SC.measure(plant, p, ref.d)
    n = [_count_eqns(jax.make_jaxpr(lambda o, k=k: H.settled_imu_correction(
        ctrl, p, meas._replace(q4=meas.q4 + o), Q10, mxc, iterations=k))(0.0).jaxpr) for k in (1, 3, 6)]
    assert n[0] == n[1] == n[2], n


def test_latency_compensation_balances_as_without_latency(plant, tree, p, ref):
    """``BalanceConfig(imu_predict="momentum")`` (the model's ``control.imu_latency_compensation``)
    against the loop with no IMU latency at all: a 5 mm q10 command step at 0.6 s (after the
    prediction's 0.3-0.5 s ramp-in from the start), 1.6 s on the MJX plant, nominal model, the
    observer on. With the 5 ms latency compensated, q10 and q4 follow the latency-free loop's to
    0.2 mm / 1 mrad over the second after the step (measured 0.064 mm / 0.26 mrad: the
    prediction's error is second order in the 5 ms), and that loop does not overshoot (< 10 % of
    the step; measured: still 23 % short of it after 1 s, the non-minimum-phase start then a slow
    approach). Without the compensation the same step overshoots by 55 % and rings at ~0.5 Hz for
    seconds (measured on 5 s runs by ``experiments``-style scripts, not here: it would be a third
    compile), up to 1.6 mm from the latency-free loop within the 1 s after the step: the swing behind
    the all-faults hops' "not re-balanced" (README, Robustness). Tolerances: ~3x the measured
    difference, ~4x below the uncompensated loop's."""
    n, k_step, step = 1600, 600, 0.005
    u = jnp.where(jnp.arange(n) >= k_step, Q10 + step, Q10)
    runs = {}
    for name, cfg in (("compensated", SC.BalanceConfig(imu_latency=0.005, observer=True, imu_predict="momentum")),
                      ("no latency", SC.BalanceConfig(imu_latency=0.0, observer=True))):
        f = jax.jit(lambda p, u, ref, cfg=cfg: SC.balance_rollout(plant, tree, p, u, config=cfg, ref=ref))
        runs[name] = f(p, u, ref)
    (a, ma), (b, mb) = runs["compensated"], runs["no latency"]
    assert bool(ma.balanced) and bool(mb.balanced)
    after = slice(k_step, n)
    dq10 = float(np.max(np.abs(np.asarray(a.q10 - b.q10)[after])))
    dq4 = float(np.max(np.abs(np.asarray(a.q4 - b.q4)[after])))
    q = np.asarray(b.q10)[after] - Q10
    overshoot = (float(np.max(q)) - step) / step
    print(f"\nlatency compensated vs no latency after the step: max |dq10| {dq10 * 1e3:.4f} mm, "
          f"max |dq4| {dq4 * 1e3:.4f} mrad; no-latency overshoot {overshoot * 100:.1f} %")
    assert dq10 < 2e-4 and dq4 < 1e-3, (dq10, dq4)
    assert overshoot < 0.1, overshoot
    assert float(np.asarray(a.q10)[-1]) - Q10 > 0.5 * step  # the step was followed


def test_loop_closure_residual_below_0p1mm_while_balancing(balanced_run):
    """The 4-bar and screw-triangle connects stay closed to < 1e-4 m at every physics step of the
    10 s balance (the plant's solimp 0.9999 loops sag ~1e-6 m under the balancing loads)."""
    tr, m = balanced_run
    assert float(m.max_residual) < 1e-4, float(m.max_residual)
    assert np.all(np.asarray(tr.residual) < 1e-4)
    print(f"\nmax loop residual {float(m.max_residual):.2e} m")


def test_bumpless_start_holds_the_nut(balanced_run, ref):
    """The integrator starts at the bumpless command (v + F/k_s), so the first servo voltages equal
    the static equilibrium's holding voltage (2.09 V at q10 = 0.048 m, q5 = 0.189 rad)
    to 5 %: the nut is supported from the first step instead of dropping from 0 V."""
    tr, _ = balanced_run
    v_hold = float(ref.voltage)
    assert abs(float(tr.voltage[0]) - v_hold) < 0.05 * v_hold, (float(tr.voltage[0]), v_hold)


# --------------------------------------------------------------------------------------------
# One closed loop: balance is the hop loop's no-push schedule
# --------------------------------------------------------------------------------------------


def _reference_balance(plant, tree, p, u, cx_offset, config, ref):
    """The balance loop written out on its own (the period body of the former, separate
    ``balance_rollout``): measure, the controller always active and never restarted, the servo
    always on with no feed-forward voltage, no landing; one ``lax.scan`` over the periods, from
    ``ref`` (:func:`SC.reference_state` at u[0])."""
    n_sub, h = config.substeps, config.control_dt
    d0 = ref.d
    ctrl = SC.balance_controller(tree, config)
    mxc = SC.apply_controller_params(tree, p)
    s0 = ctrl.init(p, SC.measure(plant, p, d0), u[0], mx=mxc)

    def period(c, xs):
        d, s = c
        k, uk = xs
        meas = SC.measure(plant, p, d)
        s, st = ctrl.update(s, p, meas, uk, cx_offset, mx=mxc)
        cm, _ = SC.plant_com(plant, p, d.qpos, d.qvel)
        x_toe = d.qpos[plant.qpos["x"]]
        d, (vmean, vmax, rmax, zmax, imax) = SC.motor_substeps(plant, p, d, st.w_cmd, True, 0.0, n_sub)
        row = SC.BalanceTrajectory(t=k * h, q4=meas.q4, q5=meas.q5, q10=meas.q10_hip, u=uk,
                                   cx_true=cm[0] - x_toe, cx_ctrl=st.out.cx, cxo=st.cxo,
                                   qdd=st.out.qdd, force=st.out.force, voltage=vmean, voltage_cmd=vmax,
                                   residual=rmax, toe_z=zmax, D=st.out.D, Tc=st.out.Tc, current=imax)
        return (d, s), row

    _, tr = jax.lax.scan(period, (d0, s0), (jnp.arange(u.shape[0]), u))
    return tr, SC.balance_metrics(tr, ref.q4, config, h, p.motor.battery, (p.kine.q10_min, p.kine.q10_max),
                                  p.motor.current_limit)


def test_balance_rollout_is_the_hop_loop_without_a_push(rollout, plant, tree, p):
    """``balance_rollout`` (the hop's closed loop, ``skippy.hop.skippy_loop``, on its no-push
    schedule) computes what the balance loop written out above computes (the former separate
    balance scan: SC.measure, ctrl.update with active = True and restart = False, SC.motor_substeps
    with the servo on and v_ff = 0): the 10 s run of the tests above (its compiled function,
    CONFIG: 5 ms latency, the CoM observer, a 5 mm CoM offset), float64, with a varying command u
    (+-2 mm about 0.048 m over the run, so the per-period input is exercised). Every trajectory
    row and every metric to 1e-9 (abs and rel): the same operations on the same numbers, so
    only a different XLA fusion's round-off (~1e-16 relative per operation) separates them; the
    closed loop carries it through 10,000 periods, where it grows: with XLA's classic CPU emitters
    (the suite's, conftest) the two programs fuse differently and differ by at most 1.6e-10
    (qdd, measured), with the default emitters by nothing at 1e-12. A wrong schedule flag is far
    above 1e-9: one bumpless restart at period 150 in the reference moved q4 by 6e-4 rad and the
    force by 55 N (checked by hand once)."""
    cfg = CONFIG
    n = int(round(T_BALANCE / cfg.control_dt))
    u = Q10 + 2e-3 * jnp.sin(2 * jnp.pi * jnp.arange(n) / n)
    old = jax.jit(lambda p, u, off, ref: _reference_balance(plant, tree, p, u, off, cfg, ref))
    (tr, m), (tr0, m0) = rollout(p, OFFSET, u), old(p, u, OFFSET, SC.reference_state(plant, p, Q10))
    assert bool(m0.balanced) and np.ptp(np.asarray(tr0.cxo)) > 1e-4  # the reference run is a real balance
    worst = {}
    for name in SC.BalanceTrajectory._fields + SC.BalanceMetrics._fields:
        a = np.asarray(getattr(tr if name in tr._fields else m, name))
        b = np.asarray(getattr(tr0 if name in tr0._fields else m0, name))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=name)
        if a.dtype != bool:
            worst[name] = float(np.max(np.abs(a.astype(float) - b.astype(float))))
    print(f"\nbalance_rollout vs the written-out loop: max |diff| {max(worst.values()):.1e} "
          f"({max(worst, key=worst.get)})")


# --------------------------------------------------------------------------------------------
# The nominal ankle: why the law reads the ankle's rate
# --------------------------------------------------------------------------------------------


def _ankle_stiffness(plant, p, qpos):
    """d2(U_ankle)/dq5^2 (N m/rad) at qpos: the ankle spring's torsional stiffness there."""
    D = SP._design(p)
    (b8, x8), (b9, x9) = D.sites["P8"], D.sites["P9"]
    i8, i9 = SP._BODIES.index(b8), SP._BODIES.index(b9)

    def U(q5):
        o, th = SP.planar_frames(plant, p, qpos.at[3].set(q5))
        P8 = o[i8] + rotate(th[i8], x8)
        P9 = o[i9] + rotate(th[i9], x9)
        return S.energy(SP.ankle_spring(p), jnp.linalg.norm(P8 - P9))

    return float(jax.jit(jax.grad(jax.grad(U)))(qpos[3]))


def _closed_loop_eigs(p, tree, eq, k5, ankle_rate):
    """Eigenvalues (1/s) of the law on the tree with q5 free on a torsional spring k5 (N m/rad)
    about the static q5 (q10'' imposed as commanded; q4, q5 measured exactly; the law's momenta
    with the measured q5' when ``ankle_rate``, else q5' = 0 as in 7.1: the rate enters as
    ``rate * q5'`` with rate 1 or 0, and 0 adds exactly nothing to L and L'' or their
    derivatives, so both laws share one compiled function)."""
    x0 = jnp.stack([eq.qpos[2], eq.qpos[3], jnp.asarray(Q10), 0.0, 0.0, 0.0])
    x = x0
    rate = jnp.asarray(1.0 if ankle_rate else 0.0)
    for _ in range(6):  # the loop's own equilibrium (c_x = 0 in the law's model)
        F, J = _loop_fj(p, tree, k5, x0, x, rate)
        x = x.at[:3].add(jnp.linalg.lstsq(J[3:, :3], -F[3:])[0])
    return np.linalg.eigvals(np.asarray(_loop_fj(p, tree, k5, x0, x, rate)[1]))


def _loop_f_impl(p, tree, k5, x0, x, rate):
    pc = SC.controller_params(p)
    q5e = x0[1]

    def dyn(x):
        z = jnp.zeros(10)
        q = z.at[3].set(x[0]).at[4].set(x[1]).at[9].set(x[2])
        qd = z.at[3].set(x[3]).at[4].set(x[4]).at[9].set(x[5])
        q, qd, _, _, _ = hopper_gq_checked(q, qd, pc.kine, pc.contact.radius)
        q, qd, G, g, _ = hopper_gq_checked(q, qd, pc.kine, pc.contact.radius)
        H, C = skippy_H_C(tree, q, qd)
        Gc = G[:, jnp.array([2, 3, 4])]
        return Gc.T @ H @ Gc, Gc.T @ (C + H @ g)

    tau0 = dyn(x0)[1][1]  # the spring's preload: static balance of the q5 row at x0
    out = SC.control_law(tree, pc, jnp.stack([x[0], x[2]]), jnp.stack([x[3], x[5]]), x[1], Q10,
                         q5d=rate * x[4])
    HG, CG = dyn(x)
    a = jnp.linalg.solve(HG[:2, :2], jnp.stack([-CG[0] - HG[0, 2] * out.qdd,
                                                 -CG[1] + tau0 - k5 * (x[1] - q5e) - HG[1, 2] * out.qdd]))
    return jnp.concatenate([x[3:], jnp.stack([a[0], a[1], out.qdd])])


@jax.jit
def _loop_fj(p, tree, k5, x0, x, rate):
    """(f, df/dx) of the linearised loop in one compiled function (forward mode)."""
    y, jvp = jax.linearize(lambda x: _loop_f_impl(p, tree, k5, x0, x, rate), x)
    return y, jax.vmap(jvp, out_axes=1)(jnp.eye(x.shape[0], dtype=x.dtype))


def test_literal_law_is_unstable_on_the_nominal_ankle_and_the_ankle_rate_fixes_it(p, tree, plant, eq):
    """Linearisation at the operating point, with the plant's ankle stiffness there (67 N m/rad,
    measured here from the spring's energy): eq. 7.1's q5' = 0 law has an unstable oscillatory
    pair (measured 1.61 +- 4.93j 1/s: bound max Re > 0.5, |Im| > 2); the law with the measured
    ankle rate has every eigenvalue left of -1 1/s (measured: slowest -3.1, the ankle mode
    -4.2 +- 15.7j), and stays so with the spring twice and four times as stiff. The simulation
    of the same law on the MJX plant is the 10 s must-show test above. Bounds are far from the
    measured values, not tuned."""
    k_nom = _ankle_stiffness(plant, p, eq.qpos)
    assert 50.0 < k_nom < 90.0, k_nom
    ev_lit = _closed_loop_eigs(p, tree, eq, k_nom, False)
    unstable = ev_lit[ev_lit.real > 0]
    assert unstable.size and np.max(unstable.real) > 0.5 and np.max(np.abs(unstable.imag)) > 2.0, ev_lit
    worst = []
    for k in (k_nom, 2 * k_nom, 4 * k_nom):
        ev = _closed_loop_eigs(p, tree, eq, k, True)
        assert np.max(ev.real) < -1.0, (k, ev)
        worst.append(float(np.max(ev.real)))
    print(f"\nankle stiffness {k_nom:.1f} N m/rad; q5' = 0 law: unstable {np.round(unstable, 2)}; "
          f"with the ankle rate: max Re {np.round(worst, 2)} at 1x, 2x, 4x")


@pytest.mark.parametrize("kw, words", [({"spring_ff_start": -0.01}, "spring_ff_start = -0.01 s"),
                                       ({"spring_ff_start": float("nan")}, "spring_ff_start = nan s"),
                                       ({"spring_ff_T": -1.0}, "spring_ff_T = -1.0 s")])
def test_balance_config_refuses_bad_feedforward_times(tree, kw, words):
    """The series-elastic feed-forward's times (BalanceConfig.spring_ff_T, spring_ff_start, s):
    a negative or non-finite value is refused when the controller is built, before anything is
    traced, with the field, its value and unit, and the valid range in the message."""
    with pytest.raises(ValueError) as e:
        SC.balance_controller(tree, SC.BalanceConfig(**kw))
    assert words in str(e.value) and ">= 0" in str(e.value), str(e.value)


def test_controller_frames_barrier_only_where_asked(p, tree, monkeypatch):
    """``physics.mjx_planar.BARRIERS`` "frames" (on the GPU by default since run23: the controller
    model's tree frames materialised, so that XLA does not recompute their rotations in each
    thread of the products that read them) puts one ``optimization_barrier`` into the controller
    model's trace on a GPU (faked here: only the traced program is inspected), none without
    "frames" and none on a CPU. A barrier is the identity, so the values cannot change; what
    this checks is where it is."""
    from skippy_jax.physics import mjx_planar as MP

    pc = SC.controller_params(p)
    q, qd = jnp.asarray(skippy_jax.skippy.model.balanced_q(tree, pc.kine, jnp.asarray(0.048), 0.0, pc.contact.radius)), jnp.zeros(10)
    model = skippy_jax.skippy.info.skippy_controller_model.__wrapped__  # traced afresh (its jit keeps its first trace)
    trace = lambda: str(jax.make_jaxpr(lambda q, qd: model(tree, pc, q, qd))(q, qd))  # noqa: E731
    cpu = trace()
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert "frames" in MP.BARRIERS  # the default
    gpu_frames = trace()
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS - {"frames"})
    gpu = trace()
    assert "optimization_barrier" not in cpu
    assert gpu.count("optimization_barrier") + 1 == gpu_frames.count("optimization_barrier")
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert trace() == cpu
