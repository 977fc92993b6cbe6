"""Tests of skippy_jax.skippy.hop: Skippy's hop of Sec. 7.4 on the MJX plant.

What each test compares against:

* the thesis's target: "the desired vertical velocity of the CoM is 1 m/s, corresponding to a
  vertical hop of 5 cm" (v^2 / 2 g = 5.1 cm), checked on the smooth metric (the CoM's vz at the
  push's end), on the event-based lift-off velocity and on the measured rise of the CoM;
* ballistics: the measured rise from lift-off to apex against v_liftoff^2 / (2 g);
* the balance controller's own criteria after the landing (back on the ground, the CoM over the
  toe, q10 back at the command, no fall);
* central finite differences of the MJX rollout for ``jax.grad`` of the take-off velocity.

Setting: models/skippy2d.toml as shipped (Table 7.2's ankle spring, F25 = 955 N; the balance law
reads the ankle's measured rate, tests/test_skippy_control.py says why); 5 ms IMU latency, CoM
observer on; float64 (conftest). Each jitted
function compiles once; compile time dominates on 2 CPU cores.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.skippy import hop as H
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import plant as SP

G = 9.81


@pytest.fixture(scope="module")
def p():
    return skippy_jax.load("models/skippy2d.toml")


@pytest.fixture(scope="module")
def plant(p):
    return SP.build_skippy_plant(p)


@pytest.fixture(scope="module")
def tree(p):
    return SC.build_controller_tree(p)


@pytest.fixture(scope="module")
def ref(plant, p):
    """The hops' start (the static equilibrium), in its own compiled function: nothing here
    differentiates it."""
    return SC.reference_state(plant, p, SC.REFERENCE_Q10)


@pytest.fixture(scope="module")
def hop_runs(plant, tree, p, ref):
    """The default hop (touchdown re-engagement, the landing phase with the default gains) and,
    in the same vmapped call (one compile), the same hop with the landing gains at 0: the servo
    then holds the nut still through the 0.2 s landing phase instead of yielding; and the default
    hop with a 0.3 s landing phase. The landing phase's duration is a traced argument here (as the
    landing search, optimise.hop.search_landing, runs it): the first element, at the config's
    0.2 s, is the default hop that the tests below hold to its measured numbers."""
    cfg = H.HopConfig()  # touchdown re-engagement, the default profile's t_push, 6 s
    f = jax.jit(jax.vmap(lambda ky, kd, tl, ref: H.hop_rollout(plant, tree, p, jnp.asarray(H.DEFAULT_PROFILE),
                                                               config=cfg, yield_gain=ky, yield_damping=kd,
                                                               t_land=tl, ref=ref),
                         in_axes=(0, 0, 0, None)))
    tr, m = f(jnp.array([H.DEFAULT_YIELD_GAIN, 0.0, H.DEFAULT_YIELD_GAIN]),
              jnp.array([H.DEFAULT_YIELD_DAMPING, 0.0, H.DEFAULT_YIELD_DAMPING]),
              jnp.array([cfg.t_land, cfg.t_land, 0.3]), ref)
    return jax.tree_util.tree_map(lambda a: np.asarray(a), (tr, m))


@pytest.fixture(scope="module")
def hop_run(hop_runs):
    return jax.tree_util.tree_map(lambda a: a[0], hop_runs)


def test_profile_voltage_interpolates_the_samples():
    """K samples spread over [0, t_push], linear in between, 0 outside the push (V)."""
    prof = jnp.array([0.0, 10.0, -4.0])
    s = jnp.array([-0.01, 0.0, 0.05, 0.1, 0.15, 0.1999, 0.2, 0.3])
    v = np.asarray(H.profile_voltage(prof, 0.2, s))
    np.testing.assert_allclose(v, [0.0, 0.0, 5.0, 10.0, 3.0, -4.0 + 14.0 * 1e-4 / 0.1, 0.0, 0.0], atol=1e-9)


def _metrics(**kw):
    base = dict(v_takeoff=1.0, apex_ballistic=0.051, apex_from_measure=0.051, vz_liftoff=1.0, vx_liftoff=0.0,
                t_liftoff=0.44, apex_measured=0.05, t_touchdown=0.64, t_reengage=0.64, flight_time=0.2,
                rebalanced=True, fell=False, max_residual=1e-6, max_abs_voltage=20.0, max_abs_voltage_cmd=20.0,
                final_cx=0.0, final_q10=0.048, max_toe_after_landing=-1e-5, cx_touchdown=0.0)
    base.update(kw)
    return H.HopMetrics(**{k: jnp.asarray(v) for k, v in base.items()})


def test_hop_score_orders_whole_hops():
    """hop.hop_score and hop.landing_score (the search's costs) against their definitions on
    hand-made metrics (hop_score):
    a clean 1.0 m/s re-balanced hop costs 0; 5 % slow costs 0.1 (both velocities 0.05 off); a
    10 mm bounce costs 1 (capped), as does a hop that is not re-balanced; a fall costs 2 more than
    that, no lift-off (nan) 2 more (nan metrics scored, never propagated)."""
    c = lambda **kw: float(H.hop_score(_metrics(**kw)))  # noqa: E731
    assert c() == pytest.approx(0.0, abs=1e-12)
    assert c(v_takeoff=0.95, vz_liftoff=0.95) == pytest.approx(0.1)
    assert c(max_toe_after_landing=0.01) == pytest.approx(1.0)
    assert c(max_toe_after_landing=0.0025) == pytest.approx(0.5)
    assert c(rebalanced=False) == pytest.approx(1.0)
    assert c(rebalanced=False, fell=True) == pytest.approx(2.0)
    nan = float("nan")
    lost = c(vz_liftoff=nan, v_takeoff=0.3, rebalanced=False, max_toe_after_landing=nan)
    assert np.isfinite(lost) and lost == pytest.approx(1.0 + 0.7 + 1.0 + 2.0 + 1.0)
    # landing_score: the velocity misses x 20 and 10 x |c_x at the touchdown| (m) added
    lc = lambda **kw: float(H.landing_score(_metrics(**kw)))  # noqa: E731
    assert lc() == pytest.approx(0.0, abs=1e-12)
    assert lc(v_takeoff=0.95, vz_liftoff=0.95, cx_touchdown=0.01) == pytest.approx(20 * 0.1 + 0.1)
    assert lc(cx_touchdown=nan) == pytest.approx(1.0)


def test_default_hop_takes_off_at_1m_s_rises_5cm_lands_and_rebalances(hop_run):
    """The default profile (balance 0.2 s at q10 = 0.048 m, 0.24 s push, 0 V in flight, the
    controller back on at the detected touchdown):

    * take-off: the smooth metric (CoM vz at the push's end) and the lift-off velocity (event)
      within 5 % of 1.0 m/s (the brief's tolerance);
    * apex: v_takeoff^2/(2 g) is 5.1 cm +- 0.5 cm ("about 5 cm"); the measured rise from lift-off
      to the highest CoM point within 3 mm of v_liftoff^2 / (2 g) (ballistics; the lift-off is
      located within one 1 ms control period, ~1 mm of rise) and within 4-6 cm;
    * a real flight (0.15-0.25 s; 2 v / g = 0.20 s), a touchdown and a re-engagement;
    * the landing phase (hop module doc) absorbs the impact: the toe's highest point after the
      touchdown below 5 mm (measured 0.10 mm with the shipped landing, 0.15 s at yield gain 0.2
      and damping 0.02, chosen under the thesis's faults (README, Robustness); 3.7 mm with the
      0.1 s / 0.01 landing before it; the 0.2 s at 0.1 before that kept the toe down, -0.04 mm,
      but lost the hops on a softer ankle spring), where the thesis's controller straight back on lets the ankle return it (the toe
      up to 7.7 cm);
    * balanced again: no fall, toe on the ground over the last 0.5 s, CoM within 5 mm of the
      toe and q10 within 5 mm of 0.048 m at the end (6 s);
    * the servo within the battery throughout (measured 21.6 V at most, in flight: the foot
      placement's bound, 90 % of the battery; 16.2 V without the placement);
    * the loops stay closed (< 1e-4 m) through the push and the landing."""
    _check_default_hop(*hop_run)


def _check_default_hop(tr, m):
    """The default hop's checks (the test above's doc), on one hop's (trajectory, metrics)."""
    v_to, v_lo = float(m.v_takeoff), float(m.vz_liftoff)
    assert abs(v_to - 1.0) < 0.05, v_to
    assert abs(v_lo - 1.0) < 0.05, v_lo
    assert 0.046 < float(m.apex_ballistic) < 0.056, float(m.apex_ballistic)
    assert abs(float(m.apex_measured) - v_lo**2 / (2 * G)) < 3e-3, (float(m.apex_measured), v_lo)
    assert 0.04 < float(m.apex_measured) < 0.06
    assert 0.15 < float(m.flight_time) < 0.25, float(m.flight_time)
    assert np.isfinite(float(m.t_touchdown)) and np.isfinite(float(m.t_reengage))
    assert not bool(m.fell)
    assert bool(m.rebalanced), m
    assert float(m.max_toe_after_landing) < 5e-3, float(m.max_toe_after_landing)
    assert float(m.max_abs_voltage_cmd) <= 24.0, float(m.max_abs_voltage_cmd)
    assert float(m.max_residual) < 1e-4, float(m.max_residual)
    assert float(np.max(np.abs(np.asarray(tr.voltage_cmd)[np.asarray(tr.phase) == 1]))) <= 24.0  # the profile fits the battery
    print(f"\nhop: v_takeoff {v_to:.4f} m/s, lift-off vz {v_lo:.4f} vx {float(m.vx_liftoff):.4f} m/s, "
          f"apex ballistic {float(m.apex_ballistic) * 100:.2f} cm, measured {float(m.apex_measured) * 100:.2f} cm, "
          f"flight {float(m.flight_time):.3f} s, touchdown {float(m.t_touchdown):.3f} s, "
          f"final cx {float(m.final_cx) * 1e3:.2f} mm, q10 {float(m.final_q10) * 1e3:.2f} mm, "
          f"bounce after landing {float(m.max_toe_after_landing) * 100:.1f} cm, "
          f"max residual {float(m.max_residual):.1e} m, max |V| commanded {float(m.max_abs_voltage_cmd):.1f} V (applied {float(m.max_abs_voltage):.1f} V)")


def test_float32_planar_hop_passes_the_default_hop_checks(hop_run, p, ref):
    """The GPU bench's float32 hop (``skippy bench``'s ``ours_skippy_hop_planar_f32``: the planar
    step, the whole model in float32, ``jax_enable_x64`` off; the issue allows float32 "where it
    holds the fidelity tests") passes every check of the default hop above over the whole 6 s
    (take-off, apex, flight, landing, re-balance, battery, loops), and its metrics against the
    float64 ``mjx.step`` hop of ``hop_run``: the take-off velocity (the push's end) within 1e-4
    relative (float32's round-off over the push's 1200 contact steps: 3.4e-6 for the push alone,
    ``test_float32_push_stays_within_1e_4_of_float64``, plus the planar step against mjx.step,
    within 1e-9 m in float64, tests/test_skippy_plant.py), the lift-off velocity within 1e-3
    (an event located on the 1 ms control grid: a period's shift moves it by g x 1 ms ~ 1e-2
    m/s at worst; measured: see the output), the measured apex within 1 mm, the touchdown within
    2 control periods. The start is the float64 hop's own (the ``ref`` fixture: the static
    equilibrium) rounded to float32, as in the push test (float32's own Newton solve stops at its
    round-off)."""
    ref64 = jax.tree_util.tree_map(np.asarray, ref)
    with jax.enable_x64(False):
        p32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), p)
        plant32 = SP.build_skippy_plant(p32, step="planar")
        tree32 = SC.build_controller_tree(p32)
        ref32 = jax.tree_util.tree_map(
            lambda x: jnp.asarray(x, jnp.float32) if np.issubdtype(np.asarray(x).dtype, np.floating) else jnp.asarray(x), ref64)
        f = jax.jit(lambda prof, ref: H.hop_rollout(plant32, tree32, p32, prof, config=H.HopConfig(), ref=ref))
        tr, m = f(jnp.asarray(H.DEFAULT_PROFILE, jnp.float32), ref32)
        tr, m = jax.tree_util.tree_map(np.asarray, (tr, m))
    assert m.v_takeoff.dtype == np.float32 and tr.com.dtype == np.float32  # float32 throughout
    _check_default_hop(tr, m)
    _, m64 = hop_run
    rel = abs(float(m.v_takeoff) - float(m64.v_takeoff)) / float(m64.v_takeoff)
    d_lo = abs(float(m.vz_liftoff) - float(m64.vz_liftoff))
    assert rel < 1e-4, (float(m.v_takeoff), float(m64.v_takeoff))
    assert d_lo < 1e-3, (float(m.vz_liftoff), float(m64.vz_liftoff))
    assert abs(float(m.apex_measured) - float(m64.apex_measured)) < 1e-3
    assert abs(float(m.t_touchdown) - float(m64.t_touchdown)) < 2.5e-3
    print(f"\nfloat32 planar hop against float64 mjx.step: v_takeoff {float(m.v_takeoff):.7f} / "
          f"{float(m64.v_takeoff):.7f} m/s ({rel:.1e} relative), lift-off vz {float(m.vz_liftoff):.5f} / "
          f"{float(m64.vz_liftoff):.5f}, apex {float(m.apex_measured) * 1e3:.2f} / {float(m64.apex_measured) * 1e3:.2f} mm, "
          f"touchdown {float(m.t_touchdown):.4f} / {float(m64.t_touchdown):.4f} s")


def test_landing_yield_is_what_removes_the_bounce(hop_runs, p):
    """The same hop with the landing gains at 0 (the servo holding the nut still for the landing
    phase, then the controller): the ankle returns the impact and the toe leaves the ground again
    (measured: 3.09 cm, see the output), against 0.10 mm with the yield (previous test). During the
    yielding phase (4) the hip folds (q10 falls from the flight's ~83 mm by more than 5 mm,
    measured 15.3 mm in the 0.15 s; the 0.1 s / 0.01 landing folded 7.1 mm) and
    stays above its fold stop (0), and the yield phase lasts t_land = 0.15 s (150 control periods)
    from the touchdown (0.3 s, 300 periods, for the third element: the traced duration acts)."""
    tr, m = hop_runs
    assert float(m.max_toe_after_landing[1]) > 1e-2, float(m.max_toe_after_landing[1])
    assert float(m.max_toe_after_landing[0]) < 5e-3
    ph, q10 = tr.phase[0], tr.q10[0]
    land = ph == 4
    assert int(land.sum()) == 150, int(land.sum())
    k_td = int(np.argmax(land))
    assert abs(tr.t[0][k_td] - float(m.t_touchdown[0])) < 1.5e-3
    assert q10[land][-1] < q10[land][0] - 0.005, (q10[land][0], q10[land][-1])
    assert np.min(q10[land]) > 0.0
    # the traced landing duration: 0.3 s is 300 periods from the same touchdown (the flight before
    # the touchdown does not depend on it)
    land3 = tr.phase[2] == 4
    assert int(land3.sum()) == 300, int(land3.sum())
    assert int(np.argmax(land3)) == k_td
    print(f"\nbounce with the yield {float(m.max_toe_after_landing[0]) * 1e3:.2f} mm, holding the nut "
          f"{float(m.max_toe_after_landing[1]) * 1e2:.2f} cm; q10 through the landing phase "
          f"{q10[land][0] * 1e3:.1f} -> {q10[land][-1] * 1e3:.1f} mm")


def test_takeoff_velocity_gradient_matches_central_differences(plant, p):
    """jax.grad (reverse mode, checkpointed every 1 ms) of the take-off CoM velocity (vz at the
    push's end) wrt the 11 profile samples, on the MJX plant with iterations = 1 and the
    pyramidal cone (the gradient path, DESIGN.md), against central differences with h = 1e-4 V.
    The toe stays in contact through the whole push (no contact switches: where MJX's hard
    ``dist < 0`` test would make the loss jagged; measured min penetration 0.010 mm). The push
    is only piecewise smooth in the profile: with the earlier, stiff-ankle profile a step of
    h = 1e-3 V straddled a kink that was not a contact switch (FD then 1.7e-2 from grad). At
    this profile, measured: FD with h = 1e-4, 3e-4 and 1e-3 V agree with grad to 1.2e-8, 1.9e-9
    and 1.5e-5 relative. Checked along three random unit directions of the 11 samples
    (jax.test_util.check_grads's scheme: a wrong component moves every random projection).
    Tolerance 1e-2 of |grad| (the brief's, relative to the gradient's size); FD truncation at
    h = 1e-4 is ~h^2."""
    assert plant.mj.opt.iterations == 1
    assert plant.mj.opt.cone == 0  # mjCONE_PYRAMIDAL
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)

    def run(prof):
        r = H.push_rollout(plant, p, prof, ref.d, H.DEFAULT_T_PUSH, 0.0)
        return r.vcom[1], r.min_contact_depth

    # value_and_grad's value (and aux) serve the checks, and its values the central differences
    # too (six calls of the one compiled function; a vmapped forward would be a second compile)
    vg = jax.jit(jax.value_and_grad(run, has_aux=True))
    x = jnp.asarray(H.DEFAULT_PROFILE)
    (v, depth), g = vg(x)
    assert float(depth) > 0.0, float(depth)  # in contact at every step of the push
    assert abs(float(v) - 1.0) < 0.05
    g = np.asarray(g)
    assert np.all(np.isfinite(g))
    h = 1e-4
    dirs = np.random.default_rng(0).standard_normal((3, x.shape[0]))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    val = lambda y: float(vg(jnp.asarray(y))[0][0])  # noqa: E731
    fd = np.array([(val(x + h * d) - val(x - h * d)) / (2 * h) for d in dirs])
    err = np.max(np.abs(dirs @ g - fd)) / np.linalg.norm(g)
    assert err < 1e-2, (dirs @ g, fd)
    print(f"\ngrad d v_takeoff / d profile (m/s/V): {np.round(g, 5)}; directional derivatives "
          f"{np.round(dirs @ g, 6)} vs FD {np.round(fd, 6)}, max error / |grad| {err:.1e}; "
          f"min contact depth {float(depth) * 1e3:.3f} mm")


def test_with_the_main_springs_balance_takeoff_and_landing(p):
    """The main springs in series with the push rods (springs.main_enabled, Table 7.2's Main: four
    in parallel), hop.DEFAULT_PROFILE_MAIN_SPRINGS with its landing gains
    hop.DEFAULT_YIELD_MAIN_SPRINGS (searched together, their comment says how):

    * balancing before the push (the controller with the series-elastic feed-forward of
      BalanceConfig.spring_feedforward and the hip's q10; without them it falls, see its doc):
      the toe stays down, q4 within 10 mrad, loops closed, the servo below the battery and the
      motor current below 10 A (the feed-forward held for BalanceConfig.spring_ff_start = 20 ms
      after the start: without the hold the plant's start transient drew 29.5 A, measured);
    * the take-off: the smooth metric and the lift-off velocity within 5 % of 1.0 m/s (measured
      0.9982 and 0.9935 m/s with the profile searched under noise on 2026-12-21; 1.006 and 1.013 m/s
      with the one before), a 4-6 cm rise consistent with the lift-off velocity (v^2/2g within
      3 mm), a real flight;
    * the motor current below the driver's 30 A throughout: the flight's braking current (the
      shorted motor, at 0 V, brakes the nut the released springs drive) bounded by the driver at
      hop.flight_brake_current_main_springs (27 A; at plain 0 V it reached the 30 A clip);
    * the landing: no bounce (the toe's highest point after the touchdown below 1 mm), no fall,
      re-balanced by 6 s (the CoM within 5 mm of the toe, q10 within 5 mm of 0.048 m), loops
      closed (< 1e-4 m) throughout.

    Not asserted, stated in the README: its robustness. The profile shipped until 2026-12-21 was
    fragile (perturbed by N(0, 0.2 V) on every sample and +-20 % on the gains, 5 of 12 hops
    re-balanced); the one shipped since was searched on whole hops under that noise
    (experiments.robust_cem) and re-balances 200 of optimise.hop.verify_robust's 200."""
    pm = p.set("springs.main_enabled", True)
    plant = SP.build_skippy_plant(pm)
    assert plant.main_springs
    tree = SC.build_controller_tree(pm)
    ky, kd, t_land = H.DEFAULT_YIELD_MAIN_SPRINGS
    kf, cxf = H.DEFAULT_FLIGHT_MAIN_SPRINGS  # HopConfig()'s flight defaults are the rigid hop's
    # the shipped main-springs hop (the model's *_main_springs keys, its flight's braking current
    # bounded at hop.flight_brake_current_main_springs)
    cfg = H.HopConfig.from_params(pm, balance=H.HopConfig().balance)
    assert (cfg.t_land, cfg.yield_gain, cfg.yield_damping, cfg.flight_gain, cfg.flight_cx) == (t_land, ky, kd, kf, cxf)
    i_brake = float(np.asarray(pm.hop.flight_brake_current_main_springs))
    assert cfg.flight_brake_current == i_brake > 0
    ref = SC.reference_state(plant, pm, SC.REFERENCE_Q10)  # its own compiled function
    tr, m = jax.jit(lambda p, prof, ref: H.hop_rollout(plant, tree, p, prof, config=cfg, ref=ref))(
        pm, jnp.asarray(H.DEFAULT_PROFILE_MAIN_SPRINGS), ref)
    ph = np.asarray(tr.phase)
    pre = ph == 0
    print(f"\nmain springs: v_takeoff {float(m.v_takeoff):.4f}, lift-off vz {float(m.vz_liftoff):.4f} "
          f"vx {float(m.vx_liftoff):.4f} m/s, rise {float(m.apex_measured) * 100:.2f} cm, flight "
          f"{float(m.flight_time):.3f} s, fell {bool(m.fell)}, rebalanced {bool(m.rebalanced)}, bounce "
          f"{float(m.max_toe_after_landing) * 1e3:.2f} mm, final cx {float(m.final_cx) * 1e3:.2f} mm, "
          f"q10 {float(m.final_q10) * 1e3:.2f} mm, max |V| commanded {float(m.max_abs_voltage_cmd):.1f} V")
    assert np.all(np.asarray(tr.toe_z)[pre] < 1e-3)
    # below the battery from the first period, the motor current far below the driver's 30 A
    # (measured: 2.3 V and 6.4 A at most before the push; without the feed-forward's start hold,
    # BalanceConfig.spring_ff_start = 0: 31.7 V commanded in the 2nd ms, clipped by the plant,
    # and 29.5 A)
    cur = np.asarray(tr.current)
    print(f"before the push: max |V| commanded {float(np.max(np.asarray(tr.voltage_cmd)[pre])):.1f} V, "
          f"max current {float(np.max(cur[pre])):.1f} A")
    assert float(np.max(np.asarray(tr.voltage_cmd)[pre])) < 24.0
    assert float(np.max(cur[pre])) < 10.0, float(np.max(cur[pre]))
    # the flight's braking current bounded by the driver (at 0 V it reached the 30 A clip), and the
    # motor current below the driver's limit through the whole hop (measured: 27.0 A in flight,
    # the hop's largest)
    assert np.max(cur[ph == 2]) <= i_brake + 1e-6, np.max(cur[ph == 2])
    assert bool(m.current_within_limit), float(np.max(cur))
    assert float(np.max(np.asarray(tr.residual))) < 1e-4
    assert float(np.max(np.abs(np.asarray(tr.q4)[pre] - float(tr.q4[0])))) < 0.01
    assert abs(float(m.v_takeoff) - 1.0) < 0.05, float(m.v_takeoff)
    v_lo = float(m.vz_liftoff)
    assert abs(v_lo - 1.0) < 0.05, v_lo
    assert abs(float(m.apex_measured) - v_lo**2 / (2 * G)) < 3e-3, (float(m.apex_measured), v_lo)
    assert 0.04 < float(m.apex_measured) < 0.06, float(m.apex_measured)
    assert 0.15 < float(m.flight_time) < 0.25, float(m.flight_time)
    assert not bool(m.fell)
    assert float(m.max_toe_after_landing) < 5e-3, float(m.max_toe_after_landing)
    assert bool(m.rebalanced), m
