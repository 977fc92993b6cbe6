"""Tests of skippy_jax.optimise.hop: the Skippy objectives of ``skippy optimise`` (CPU, short).

What each test compares against:

* the gradient of the ``hop`` objective (forward mode, run.value_and_grad, the one ``skippy
  optimise`` uses) against central differences of the same objective's value (along random
  directions);
* the optimiser (run.optimise's Adam, the CLI's default) reaching the objective's own target: the
  take-off velocity within 1 % of the target on a shortened push, with the constraints satisfied
  (the battery, the 30 A driver limit, the hip stops, the toe down through the push);
* the hop sweeps' L-BFGS helper (OH.lbfgs_step, OH.minimise) on problems with known minima;
* the traced design (springs, ankle mounts) reaching both the plant and the controller's model
  without a recompile (:class:`conftest.CompileCounter`), against the values a rebuilt model gives;
* the CEM's names still resolving from skippy.hop (the move to optimise.cem).

Setting: models/skippy2d.toml with a shortened push (``hop.t_push`` = 0.12 s, the 11 samples
12 ms apart; a 15 ms window after it), float64 (conftest). The whole-hop verification
(:func:`verify_hop`, a 6 s hop) is not run here: the README gives its measured results and commands.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.optimise import hop as OH

T_PUSH = 0.12
T_AFTER = 0.015


@pytest.fixture(scope="module")
def p_short():
    return skippy_jax.load("models/skippy2d.toml", **{"hop.t_push": T_PUSH})


@pytest.fixture(scope="module")
def problem(p_short):
    """The hop problem on the shortened push with the landing's-start terms on (OH.LANDING_WEIGHTS:
    vx, L, the predicted touchdown and capture offsets; the proximity term off); target 0.6 m/s
    (the shipped profile compressed into 0.12 s gives 0.617 m/s, measured in the output)."""
    return OH.build_hop(p_short, OH.make_variables(p_short, ["hop.profile"]), {"v_takeoff": 0.6},
                        {"t_after": T_AFTER, "weights": OH.LANDING_WEIGHTS})


@pytest.fixture(scope="module")
def vg(problem):
    """The gradient ``skippy optimise`` uses (run.value_and_grad: the forward-mode Jacobian of the
    objective through the push, jax.jacfwd, vmapped over the starts), at one start: the shape
    (1, 11) that run.optimise's single start compiles, so the tests below share one compile."""
    from skippy_jax.optimise import run as R

    return lambda x: R.value_and_grad(problem.evaluate, problem.grad_mode, jnp.asarray(x)[None, :])


def test_hop_gradient_matches_central_differences(problem, vg):
    """The gradient of ``skippy optimise --objective hop`` (run.value_and_grad, forward mode,
    physical units: d objective / d volt) against central differences of the objective's value
    (the same function's value, h = 1e-3 V), along three random unit directions of the 11
    profile samples (jax.test_util.check_grads's scheme: a wrong component of the gradient moves
    every random projection, so this checks all 11 at once; six evaluations of the compiled
    function instead of 22). The toe stays down through the push (no contact switch: smooth),
    but the window after the push crosses the lift-off (a contact switch) and the penalties are
    max(0, .)^2 (C1): the difference quotient is taken where no penalty switches within +-h
    (every constraint's margin exceeds what h can move it). Tolerance 1e-3 of |grad| (the
    brief's, relative to the gradient's size); FD truncation at h = 1e-3 V is ~1e-6 relative
    (measured below)."""
    x0 = np.array([v.init for v in problem.variables])
    e0, g = vg(x0)
    g = np.asarray(g)[0]
    v0 = float(e0.objective[0])
    assert np.isfinite(v0) and np.all(np.isfinite(g))
    h = 1e-3
    obj = lambda x: float(vg(x)[0].objective[0])  # noqa: E731
    dirs = np.random.default_rng(0).standard_normal((3, x0.size))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    fd = np.array([(obj(x0 + h * d) - obj(x0 - h * d)) / (2 * h) for d in dirs])
    err = np.max(np.abs(dirs @ g - fd)) / np.linalg.norm(g)
    print(f"\nhop objective {v0:.4g}, v_takeoff {float(e0.metrics['v_takeoff'][0]):.4f} m/s; grad "
          f"{np.round(g, 4)}; directional derivatives {np.round(dirs @ g, 5)} vs FD {np.round(fd, 5)}; "
          f"max error / |grad| {err:.1e}")
    assert err < 1e-3, (dirs @ g, fd)


def test_hop_reaches_the_target_within_1_percent(problem, vg):
    """``skippy optimise --objective hop``'s optimiser (run.optimise: Adam, the CLI's default, at
    the hop objective's learning rate OH.HOP_ADAM_LR; 30 steps) from the shipped profile on the
    shortened push reaches its target take-off velocity 0.6 m/s within 1 % (measured: see the
    output; the start's 0.617 m/s is 2.9 % off), within the hard limits (the battery, the 30 A
    driver limit, the hip stops with their 2 mm margin, the toe down through the push), with a
    lower objective than the start's. Not asserted: ``toe_height_lift`` (the toe 2 mm up 10 ms
    after the push, a quadratic penalty that asks for a lift-off right after the push): on this
    0.12 s push at 0.6 m/s the optimum's toe is still on the ground then (measured -0.06 mm); on
    the full push the sweeps' optima reach 1.1-2.0 mm (README)."""
    from skippy_jax.optimise import run as R

    res = R.optimise(problem, optimizer="adam", steps=30)
    v = res.metrics["v_takeoff"]
    hist = [h["objective"] for h in res.history]
    print(f"\nobjective {res.objective_initial:.4g} -> {res.objective:.4g} in {res.steps} steps ({res.stopped}); "
          f"v_takeoff {v:.4f} m/s; constraints {res.constraints}; x {np.round(res.x, 2).tolist()}; "
          f"v per step {[round(h['metrics']['v_takeoff'], 4) for h in res.history]}")
    assert abs(v - 0.6) / 0.6 < 0.01, v
    for c in problem.constraints:
        if c.name != "toe_height_lift":
            assert c.ok(res.constraints[c.name]), (c.name, res.constraints[c.name], c.limit)
    assert res.objective < res.objective_initial and min(hist) == res.objective


def test_lbfgs_step_minimises_a_bounded_problem_with_one_compile(compile_counter):
    """OH.lbfgs_step and OH.minimise (the hop sweeps' L-BFGS, experiments/optimise_hop.py: optax
    L-BFGS with its zoom line search on the sigmoid reparameterisation, the gradient by forward
    mode through core.reverse_via_forward) on a cheap problem with a known answer: the Rosenbrock
    valley in a box, minimum at (1, 1) inside it, and a second problem whose unconstrained
    minimum (x = 3) lies outside its box [0, 2]: the bounded optimum approaches the bound. The
    step compiles once (its strongly typed init state: a second call compiles nothing). Tolerance
    1e-4 on x: L-BFGS at 60 steps reaches ~1e-8 on the Rosenbrock (measured below); the sigmoid
    reaches the bound only asymptotically (1e-3)."""
    from skippy_jax.optimise import core

    def rosen(x):
        f = (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2
        return core.Evaluation(objective=f, metrics={}, constraints={})

    V = core.Variable
    prob = core.Problem(name="rosenbrock", variables=(V("a", -2.0, 2.0, "", -1.2), V("b", -1.0, 3.0, "", 1.0)),
                        evaluate=rosen, grad_mode="forward")
    step = OH.lbfgs_step(prob)
    x, hist = OH.minimise(prob, steps=2, step=step, rtol=0.0)
    with compile_counter as cc:
        x, hist = OH.minimise(prob, steps=60, step=step, rtol=0.0)
    assert cc.compiles == 0, cc.compiles
    print(f"\nRosenbrock: x {x}, objective {hist[0]:.3g} -> {hist[-1]:.3g} in {len(hist)} steps")
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-4)
    assert hist[-1] < 1e-8

    edge = core.Problem(name="edge", variables=(V("a", 0.0, 2.0, "", 0.5),), grad_mode="reverse",
                        evaluate=lambda x: core.Evaluation(objective=(x[0] - 3.0) ** 2, metrics={}, constraints={}))
    x, hist = OH.minimise(edge, steps=40, rtol=0.0)
    assert 2.0 - 1e-3 < x[0] <= 2.0 and hist[-1] < hist[0]


def test_design_keys_reach_plant_and_controller_without_recompiling(p_short, compile_counter):
    """hop_height's traced design keys (the ankle spring, its mounts, the main springs) reach the
    plant (the static equilibrium's ankle angle q5: the springs' forces and the mounts' sites) and
    the controller's model (|Gv| and Tc at that equilibrium, through apply_controller_params), in
    one jitted function: a second design compiles nothing (CompileCounter), and its values equal
    those of the same function on a model loaded from scratch with the edited values (a plant
    and a controller tree rebuilt from the edited file's MJCF; float64 round-off: 1e-9)."""
    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import control as SC

    pm = p_short.set("springs.main_enabled", True)
    plant, tree = K._models(pm)  # the controller tree hashed by its MJCF text (a static argument)

    def f(plant, tree, p):
        gv, tc = OH.balance_margin(plant, tree.obj, p)
        ref = SC.reference_state(plant, p, p.hop.q10_ref)
        return jnp.stack([gv, tc, SC.measure(plant, p, ref.d).q5, SC.measure(plant, p, ref.d).q10])

    fj = jax.jit(f, static_argnums=(0, 1))
    base = np.asarray(fj(plant, tree, pm))
    edit = {"springs.ankle_F25": 1100.0, "kine.p8x": -0.040, "kine.p9y": -0.170, "springs.main_F25": 600.0}
    pe = pm
    for k, v in edit.items():
        pe = pe.set(k, v)
    with compile_counter as cc:
        traced = np.asarray(fj(plant, tree, pe))
    assert cc.compiles == 0, cc.compiles
    pr = skippy_jax.load("models/skippy2d.toml", **{"hop.t_push": T_PUSH, "springs.main_enabled": True, **edit})
    rebuilt = np.asarray(fj(*K._models(pr), pr))
    print(f"\n|Gv|, Tc, q5, q10: shipped {base}, edited (traced) {traced}, rebuilt {rebuilt}")
    assert np.all(np.abs(traced[:3] - base[:3]) > 1e-6 * np.abs(base[:3]))  # |Gv|, Tc, q5 moved
    assert abs(traced[3] - base[3]) > 1e-7  # the nut: the main springs deflect by another amount
    np.testing.assert_allclose(traced, rebuilt, rtol=1e-9, atol=1e-12)


def test_choose_landing_prefers_a_landing_whose_neighbours_also_land():
    """optimise.hop.choose_landing on hand-made grids (its rule, exactly): of the succeeding
    landings, the most succeeding grid neighbours (one step along one axis, no wrap-around) first,
    then the smallest bounce; none succeeding: None."""
    from skippy_jax.optimise.hop import choose_landing

    ok = np.array([[True, True, False], [True, False, False]])
    bounce = np.array([[0.02, 0.001, np.nan], [0.0, np.nan, np.nan]])
    i, nb = choose_landing(ok.ravel(), bounce.ravel(), ok.shape)
    assert nb.tolist() == [2, 1, 1, 1, 2, 0]  # (0,0): right, below; (0,2): left; (1,1), failing: above, left
    assert i == 0  # two succeeding neighbours beat the smaller bounces of (0,1) and (1,0)
    i, nb = choose_landing([True, False, True], [0.01, 0.0, 0.005], (1, 3))
    assert nb.tolist() == [0, 2, 0] and i == 2  # a tie on neighbours: the smaller bounce
    i, _ = choose_landing([False, False], [0.0, 0.0], (2,))
    assert i is None


def test_the_lift_check_follows_the_springs():
    """The hop objective checks the toe's lift-off 10 ms after the push with rigid links and 60 ms
    after it with the main springs (OH.T_LIFT's comment: the shipped main-springs hop, which lands
    and re-balances, lifts 38 ms after its push), in a window that contains the check (100 ms with
    the main springs: the lift-off velocity is read in it, and lower hops lift later); a check
    outside the window is refused before anything is built or compiled."""
    from skippy_jax.params import ParamError

    p = skippy_jax.load("models/skippy2d.toml")
    _, _, t_after, t_lift = OH._push_setup(p, {})
    assert (t_after, t_lift) == (OH.T_AFTER, OH.T_LIFT) == (0.03, 0.01)
    _, _, t_after, t_lift = OH._push_setup(p.set("springs.main_enabled", True), {})
    assert (t_after, t_lift) == (OH.T_AFTER_MAIN_SPRINGS, OH.T_LIFT_MAIN_SPRINGS) == (0.1, 0.06)
    assert OH._push_setup(p, {"t_lift": 0.05})[2:] == (0.05, 0.05)  # the window grows to hold the check
    with pytest.raises(ParamError, match=r"t_lift = 0.05 s .* t_after = 0.03 s"):
        OH._push_setup(p, {"t_lift": 0.05, "t_after": 0.03})


@pytest.mark.parametrize("vary", [(), ("hop.profile[2]", "hop.profile[9]")])
def test_main_springs_design_holds_the_main_springs_profile(vary):
    """With ``--set springs.main_enabled=true`` the hop objective varies
    ``hop.profile_main_springs`` (the profile the main-springs hop runs), whether ``--vary`` names
    it or the rigid ``hop.profile`` (the natural default): the runner's variables carry the main
    springs' key and start values, and the written design.toml holds the optimised values there,
    the rigid profile as the source file has it. (Until 2026-12-21 the runner wrote them into
    ``hop.profile`` and verified the unchanged main-springs profile: a main-springs design's
    ``verified`` was the shipped hop's, digit for digit.) Compiles nothing: the design text is the
    source file rewritten and loaded back."""
    from skippy_jax.optimise import run as R

    prep = R.prepare("models/skippy2d.toml", "hop", vary=list(vary), overrides={"springs.main_enabled": True})
    keys = [v.key for v in prep.variables]
    prof_ms = np.asarray(prep.p.hop.profile_main_springs, float)
    idx = [2, 9] if vary else list(range(prof_ms.size))
    assert keys == [f"hop.profile_main_springs[{i}]" for i in idx], keys
    assert [v.init for v in prep.variables] == prof_ms[idx].tolist()
    x = prof_ms[idx] + 0.5
    text, loaded = R.design_text(prep, x, "# test\n")
    np.testing.assert_array_equal(np.asarray(loaded.hop.profile_main_springs, float)[idx], x)
    np.testing.assert_array_equal(np.asarray(loaded.hop.profile, float),
                                  np.asarray(skippy_jax.load("models/skippy2d.toml").hop.profile, float))
    assert bool(loaded.springs.main_enabled)


def _crossing(toe, vz, dt=1e-3):
    """The reference: vz linearly interpolated where the toe first crosses 0 upwards (the event
    test's height) between two samples."""
    k = int(np.argmax((toe[:-1] <= 0) & (toe[1:] > 0)))
    a = -toe[k] / (toe[k + 1] - toe[k])
    return vz[k] + a * (vz[k + 1] - vz[k])


def test_soft_liftoff_reads_the_first_crossing_and_the_recontact():
    """OH.soft_liftoff (the smooth lift-off velocity of the hop objective's ``v_liftoff`` target)
    against the crossing read by linear interpolation, on synthetic 1 ms samples shaped like the
    main-springs hop's (measured, README: the toe 0.2 mm in the ground under load, unloading to 0,
    then leaving at 0.06-0.3 mm per ms; vz rising on the springs, then falling at g):

    * a clean lift-off, at several crossing instants within a sample: within 0.004 m/s of the
      interpolated crossing (the sigmoid's 0.02 mm width over a toe rising 0.06 mm a ms spreads
      the weight over about a sample, in which vz changes by g dt = 0.0098 m/s: 0.4 % of 1 m/s,
      the push's accuracy against the whole hop, 0.4 %: OH.LIFTOFF_H's comment);
    * a stumble (the toe up 1.3 mm, then back 0.6 mm in the ground for 15 ms, then up for good,
      the shape of the 0.8 m/s design of 2026-12-21): the first lift's velocity, not the last's,
      and a recontact penalty (0.6 mm for 15 ms: about (0.5 mm)^2 x 15 ms), where the clean lift
      has none (< 1e-11 m^2 s: the sigmoid's tail);
    * never lifting: the lowest toe after the lift is the last toe (in the ground), so the
      constraint fails;
    * its forward-mode derivative in the crossing instant (jax.jvp, what the hop's gradient uses)
      against central differences of the same function (h = 1e-9 s, float64: agreement to 1e-5),
      and near -g (vz falling at g, the crossing later by dt reads vz lower by g dt; within 10 %:
      the interpolation's ripple within a sample)."""
    g, dt = 9.81, 1e-3
    t = np.arange(80) * dt

    def clean(t0):
        vz = np.where(t < t0, 1.0 + 2.0 * t * (t0 - t) / t0**2 * 0.06, 1.0 - g * (t - t0))
        toe = np.where(t < t0, -2e-4 * np.clip(1 - t / t0, 0, None) ** 0.7, 6e-2 * (t - t0) + 0.5 * 30 * (t - t0) ** 2)
        return toe, vz

    for t0 in (0.0382, 0.0385, 0.0389):
        toe, vz = clean(t0)
        v, rec, after = (float(x) for x in OH.soft_liftoff(jnp.asarray(toe), jnp.asarray(vz)))
        assert abs(v - _crossing(toe, vz)) < 4e-3, (t0, v, _crossing(toe, vz))
        assert rec < 1e-11 and after >= 0.0
    toe, vz = clean(0.0385)
    stumble = toe.copy()
    stumble[48:63] = -6e-4
    stumble[63:] = 1e-3 + 5e-2 * (t[63:] - t[63])
    v1, rec1, after1 = (float(x) for x in OH.soft_liftoff(jnp.asarray(stumble), jnp.asarray(vz)))
    assert abs(v1 - _crossing(toe, vz)) < 4e-3  # the first lift's velocity
    assert 3e-9 < rec1 < 6e-9 and after1 == pytest.approx(-6e-4)
    never = np.full(80, -2e-4)
    _, _, after0 = OH.soft_liftoff(jnp.asarray(never), jnp.asarray(vz))
    assert float(after0) == pytest.approx(-2e-4)

    def v_of(t0):
        tj = jnp.asarray(t)
        vz = 1.0 - g * tj  # the crossing later by dt: vz lower by g dt
        toe = jnp.where(tj < t0, -2e-4 * (t0 - tj) / t0, 6e-2 * (tj - t0))
        return OH.soft_liftoff(toe, vz)[0]

    t0 = 0.0386
    _, dv = jax.jvp(v_of, (jnp.asarray(t0),), (jnp.asarray(1.0),))
    h = 1e-9
    fd = (float(v_of(t0 + h)) - float(v_of(t0 - h))) / (2 * h)
    assert float(dv) == pytest.approx(fd, rel=1e-5, abs=1e-6)
    assert float(dv) == pytest.approx(-g, rel=0.1)  # d vz / d t at the crossing (within the interpolation's ripple)


def test_the_hop_target_follows_the_springs_and_takes_one_metric():
    """The hop objective's take-off target: ``v_takeoff`` (the CoM's vz at the push's end) with
    rigid links, ``v_liftoff`` (where the toe leaves the ground) with the main springs, whose toe
    leaves 20-80 ms after the push (OH.push_features); either may be named; both at once, or one
    out of range, are refused before anything compiles (nothing is built here)."""
    from skippy_jax.optimise import run as R
    from skippy_jax.params import ParamError

    assert R.prepare("models/skippy2d.toml", "hop").targets == {"v_takeoff": 1.0}
    ms = {"springs.main_enabled": True}
    assert R.prepare("models/skippy2d.toml", "hop", overrides=ms).targets == {"v_liftoff": 1.0}
    assert R.prepare("models/skippy2d.toml", "hop", overrides=ms, targets=["v_takeoff=0.8"]).targets == {"v_takeoff": 0.8}
    assert R.prepare("models/skippy2d.toml", "hop", targets=["v_liftoff=1.2"]).targets == {"v_liftoff": 1.2}
    with pytest.raises(ParamError, match="takes one target"):
        R.prepare("models/skippy2d.toml", "hop", targets=["v_liftoff=1.2", "v_takeoff=1.0"])
    with pytest.raises(ParamError, match=r"v_liftoff = 4 m/s .* <= 3 m/s"):
        R.prepare("models/skippy2d.toml", "hop", targets=["v_liftoff=4"])
    p = skippy_jax.load("models/skippy2d.toml", **ms)
    assert OH.hop_target(p, {}) == ("v_liftoff", 1.0)
    with pytest.raises(ParamError, match=r"v_liftoff=0.01 m/s is out of range"):
        OH.hop_target(p, {"v_liftoff": 0.01})
    names = [c.name for c in OH._hop_constraints(p, "v_liftoff")]
    assert "toe_height_after_lift" in names and "toe_height_after_lift" not in [c.name for c in OH._hop_constraints(p)]


def test_hop_failures_say_what_failed():
    """The terminal's warning for a design that fails its rerun names what failed
    (OH.hop_failures on verify_hop's metrics; these are the 1.4 m/s main-springs run's of
    2026-12-21 and synthetic variations, no compile): a fall, the limits broken by name, the
    take-off's miss; nothing for a hop that passes."""
    out = {"fell": True, "rebalanced": False, "within_limits": False, "current_within_limit": False,
           "voltage_within_battery": False, "q10_within_stops": True, "vz_liftoff": 1.3934, "v_liftoff_rel_error": 0.0047}
    assert OH.hop_failures(out, 1.4, 0.01, "v_liftoff") == ["fell", "limits broken: the driver's current, the battery voltage"]
    miss = {"fell": False, "rebalanced": True, "within_limits": True, "vz_liftoff": 0.7325, "v_liftoff_rel_error": 0.0844}
    assert OH.hop_failures(miss, 0.8, 0.01, "v_liftoff") == ["vz_liftoff 0.7325 m/s, 8.4% from 0.8 m/s"]
    none = {"fell": False, "rebalanced": True, "within_limits": True, "vz_liftoff": float("nan"),
            "v_liftoff_rel_error": float("inf")}
    assert OH.hop_failures(none, 0.8, 0.01, "v_liftoff") == ["vz_liftoff none, the target 0.8 m/s"]
    ok = {"fell": False, "rebalanced": True, "within_limits": True, "v_takeoff": 0.9985, "v_takeoff_rel_error": 0.0015}
    assert OH.hop_failures(ok, 1.0) == [] and OH.hop_failures({**ok, "rebalanced": False}) == ["not re-balanced"]
