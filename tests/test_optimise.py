"""``skippy optimise`` (skippy_jax.optimise.run) and the double pendulums' ``tracking`` objective.

One problem serves every test: rolling_dp tracking a 0.3 rad minimum-jerk step (0.8 s, read back
from the CSV that ``skippy simulate`` reruns), torque mode on the ideal plant, a 0.5 N m torque limit,
varying ``control.lambda4`` and ``contact.radius`` (the natural variables). Its gradient function
(forward mode, two starts: shape (2, 2)) is compiled once and serves the central differences, the
optimiser and the written design's run; the grid is one vmapped forward call.

What each test compares against:

* the gradient: central finite differences of the same objective (float64);
* the optimum: a full grid of the same ``evaluate`` over the same bounds (one vmapped call);
* design.toml: ``skippy simulate`` of the written file (in-process ``cli.main``), its metrics.json
  against the runner's ``verified`` (same rollout, same compiled code: equal to the last digit);
* bad input: ``cli.main`` exits 2 with one ``skippy: error:`` line, writes nothing, compiles nothing.
"""

import json

import numpy as np
import pytest

from skippy_jax.app import cli
from skippy_jax.optimise import core
from skippy_jax.optimise import run as R
from skippy_jax.optimise import tracking

T_MAX = 0.5  # N m: binds near lambda4 = -20 (the 9x9 grid of the README section: 0.42-0.66 N m)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The problem of ``experiments/tracking_grid.py`` (the README's grid): tracking.DEMO_COMMAND, given as
    NAME:key=value, sampled and read back through the CSV that the runner writes as command.csv."""
    d = tmp_path_factory.mktemp("opt")
    prep = R.prepare("rolling_dp", "tracking", options={"command": tracking.DEMO_COMMAND, "max_torque": T_MAX})
    prob = prep.spec.build(prep.p, prep.variables, prep.targets, {**prep.options, "seed": 0})
    return prep, prob, d


def _vg(prob, X):
    ev, g = R.value_and_grad(prob.evaluate, prob.grad_mode, np.asarray(X, float))
    return np.asarray(ev.objective), np.asarray(g)


def test_gradient_matches_central_differences(setup):
    """d objective / d (lambda4, radius) through the closed loop (forward mode, jacfwd) against
    central differences of the same objective, h = 1e-3 1/s and 1e-5 m: the truncation error is
    O(h^2 f''') ~ 1e-8 relative and float64 rounding ~1e-12 / h, so 1e-4 relative is generous
    (measured: 1.6e-9 and 1.2e-9; 2e-6 on the penalty's wall at lambda4 = -22.13 1/s, r = 0.01 m).
    At the model's values the peak torque (0.44 N m) is just below where the smooth penalty starts
    (0.475 N m); the penalty is a softplus, so there is no kink to exclude."""
    prep, prob, _ = setup
    x0 = np.array([v.init for v in prob.variables])
    f, g = _vg(prob, [x0, x0])
    hs = np.array([1e-3, 1e-5])
    fd = []
    for i, h in enumerate(hs):
        e = np.zeros(2)
        e[i] = h
        fp, _ = _vg(prob, [x0 + e, x0 - e])
        fd.append((fp[0] - fp[1]) / (2 * h))
    fd = np.array(fd)
    assert [v.key for v in prob.variables] == ["control.lambda4", "contact.radius"]
    np.testing.assert_allclose(g[0], fd, rtol=1e-4)
    assert np.all(np.abs(g[0]) > 0)


def test_two_variable_problem_reaches_the_grid_optimum(setup):
    """Adam from the model's values and one random start (one vmapped call per step) against a 9x9
    grid of the same objective over the same bounds: the gradient's best is at least as good as
    the grid's best (a coarse grid cell is 7 1/s by 0.01 m) and lies in a cell next to it, found in
    fewer gradient evaluations than the grid's 81 rollouts. Measured: lambda4 = -22.1 1/s, r = 0
    (the lower bound: a smaller foot lets the pole be faster under the torque limit), objective
    0.0531 rad against the grid's 0.0585 rad at (-18, 0)."""
    prep, prob, _ = setup
    res = R.optimise(prob, optimizer="adam", steps=30, n_starts=2, seed=0)
    axes, X, ev = R.grid(prob, 9)
    f = np.asarray(ev.objective)
    i = int(np.argmin(f))
    cell = np.array([a[1] - a[0] for a in axes])
    assert res.objective <= f[i] + 1e-9, (res.objective, f[i], X[i], res.x)
    assert np.all(np.abs(res.x - X[i]) <= 1.01 * cell), (res.x, X[i])
    assert res.evaluations < X.shape[0]
    assert res.objective < res.objective_initial


def test_design_toml_round_trip(setup, tmp_path, capsys):
    """The runner writes design.toml, metrics.json, history.csv, convergence.png; ``skippy simulate``
    of the written design (in-process) gives exactly the runner's ``verified`` metrics (the same
    rollout of the same file), and the file loads with the optimised values in place."""
    import skippy_jax as sj

    prep, prob, _ = setup
    out = tmp_path / "opt"
    md = R.run_optimise(prep, out, steps=2, n_starts=2, seed=0, argv=["optimise", "rolling_dp"])
    for f in ("design.toml", "metrics.json", "history.csv", "convergence.png", "command.csv"):
        assert (out / f).exists(), f
    saved = json.loads((out / "metrics.json").read_text())
    for k in ("objective", "objective_initial", "steps", "seconds", "device", "values", "constraints",
              "improved", "verified", "objective_name", "starts"):
        assert k in saved, k
    assert saved["verified"]["ok"] is True and saved["improved"] is True
    text = (out / "design.toml").read_text()
    assert text.startswith("# design.toml written by skippy optimise") and "Table 6.1" in text  # comments kept
    p = sj.load(out / "design.toml")
    for k, v in md["values"].items():
        sec, name = k.split(".")
        assert float(getattr(getattr(p, sec), name)) == v
    sim = tmp_path / "sim"
    assert cli.main(["simulate", str(out / "design.toml"), "--command", str(out / "command.csv"), "--quiet",
                     "--out", str(sim)]) == 0
    ms = json.loads((sim / "metrics.json").read_text())
    for k in ("rms_error", "max_error", "max_abs_torque", "max_abs_q1", "balanced", "within_limits"):
        assert ms[k] == saved["verified"][k], k
    capsys.readouterr()


@pytest.mark.parametrize("argv, says", [
    (["rolling_dp", "--objective", "nope"], "--objective 'nope' is unknown"),
    (["rolling_dp", "--objective", "tracking"], "needs --command"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--vary", "contact.radiu"], "unknown key"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--vary", "contact.pinned"], "not a numeric"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--vary", "contact.radius=-0.1:0.05"],
     "LO = -0.1 m is out of range: must be >= 0"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--vary", "contact.radius=0.3:0.5"],
     "is not a valid model value"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--vary", "control.lambda4=-10:-30"],
     "LO = -10 1/s must be < HI = -30 1/s"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--target", "v_takeoff=1"], "unknown metric"),
    (["rolling_dp", "--objective", "tracking", "--command", "ch6", "--target", "max_abs_torque=500"],
     "outside what objective 'tracking' can measure"),
    (["rolling_dp", "--objective", "tracking", "--command", "nope"], "--command 'nope' is unknown"),
    (["skippy2d", "--objective", "tracking", "--command", "ch6"], "is for double_pendulum models"),
    (["skippy2d", "--objective", "stub_skippy", "--command", "ch6"], "--command is not an option"),
    (["skippy2d", "--objective", "hop_height", "--along", "hop.q10_ref=0.03:0.05"], "only with --pareto"),
    (["skippy2d", "--objective", "hop_height", "--pareto", "hop_height,balance_margin", "--along",
      "hop.q10_ref=0.03:0.2"], "--along hop.q10_ref: the bound 0.2 is not a valid model value"),
])
def test_bad_input_exits_2_writes_nothing_compiles_nothing(argv, says, tmp_path, capsys, monkeypatch,
                                                           compile_counter):
    """Each bad input: exit 2, one ``skippy: error:`` line naming the problem, the out folder not
    created, and no XLA compilation (counted through jax.monitoring, after loading the models once:
    params.load's jnp.asarray compiles a scalar dtype conversion the first time). The skippy2d ``--command``
    rule is checked on a stub skippy2d objective (the real ones live in optimise/hop.py)."""
    monkeypatch.setitem(core.OBJECTIVES, "stub_skippy", core.ObjectiveSpec(
        name="stub_skippy", kinds=("skippy2d",), natural_vary=("hop.t_push",), default_targets={},
        build=lambda *a: None))
    import skippy_jax as sj

    sj.load("rolling_dp"), sj.load("skippy2d")  # params.load's one-off jnp.asarray dtype conversion, compiled once
    out = tmp_path / "never"
    with compile_counter as c:
        rc = cli.main(["optimise", *argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("skippy: error:") and says in err, err
    assert not out.exists()
    assert c.compiles == 0


def _quadratic_problem(mode):
    """A bounded quadratic with its minimiser inside for x0 and outside the bound for x1 (the
    constrained optimum is then on the bound): (x0 - 0.3)^2 + 4 (x1 + 0.5)^2 over [-1, 1] x [0, 2]."""
    import jax.numpy as jnp

    def evaluate(x):
        f = (x[0] - 0.3) ** 2 + 4.0 * (x[1] + 0.5) ** 2
        return core.Evaluation(objective=f, metrics={"x0": x[0]}, constraints={})

    vs = (core.Variable("a.x0", -1.0, 1.0, "1", -0.8), core.Variable("a.x1", 0.0, 2.0, "1", 1.5))
    return core.Problem(name="quadratic", variables=vs, evaluate=evaluate, grad_mode=mode)


_QUAD = {m: _quadratic_problem(m) for m in ("reverse", "forward")}


@pytest.mark.parametrize("optimizer, mode", [("adam", "reverse"), ("adam", "forward"), ("lbfgs", "reverse"),
                                             ("lbfgs", "forward")])
def test_runner_on_a_bounded_quadratic(optimizer, mode):
    """The generic runner on a problem with a known answer (tiny compiles), stopping on its own
    convergence test (rtol 1e-9): Adam on the projected box and L-BFGS on the sigmoid
    reparameterisation reach the constrained minimiser (0.3, 0) to 1e-3 (measured: Adam 2.3e-6 in
    156 steps, L-BFGS 5.5e-8 in 34; the sigmoid approaches the bound x1 = 0 only asymptotically).
    Forward mode (jacfwd, and the custom_vjp that L-BFGS's value_and_grad runs through) must give
    the same result as reverse mode. The progress bar is on (tqdm on stderr)."""
    prob = _QUAD[mode]
    res = R.optimise(prob, optimizer=optimizer, steps=300 if optimizer == "adam" else 60, n_starts=3, seed=1,
                     progress=True, rtol=1e-9)
    np.testing.assert_allclose(res.x, [0.3, 0.0], atol=1e-3)
    assert res.objective_initial == pytest.approx((-0.8 - 0.3) ** 2 + 4 * 2.0 ** 2)
    assert res.objective < 1.0 + 5e-3  # 4 (0 + 0.5)^2 = 1 at the bound


def test_runner_logs_one_line_a_step_when_not_on_a_terminal(capsys):
    """``progress="log"`` (the CLI's choice when stderr is not a terminal: a batch job's log, a
    pipe): one plain line a step on stderr, with the step count and the objective, no tqdm
    carriage returns; stdout stays clean for the result's JSON. The quadratic problem above (its
    compile shared: 3 starts, Adam)."""
    res = R.optimise(_QUAD["reverse"], optimizer="adam", steps=5, n_starts=3, seed=1, progress="log")
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.startswith("skippy optimise: step ")]
    assert len(lines) == len(res.history) == 5, err
    assert lines[0].startswith("skippy optimise: step 1/5 objective ") and "\r" not in err
    assert f"objective {res.history[-1]['objective']:.6g}" in lines[-1]
    assert out == ""


def test_runner_repairs_a_design_that_fails_its_rerun(tmp_path, monkeypatch):
    """``Problem.repair`` (the hop's landing search): when the optimised design fails its
    full-fidelity rerun, the runner asks the repair for values, writes them into design.toml beside
    the optimised ones (a ``# repaired:`` header line each), verifies again, and records the first
    verify under ``repair.verified_before``. A stub objective on rolling_dp (tiny compiles): a
    quadratic in contact.radius, a verify that passes only with control.lambda4 = -25 1/s, and a
    repair that supplies it. The saved file must load with both values."""
    import skippy_jax as sj

    calls = []

    def verify(pd):
        lam = float(np.asarray(pd.control.lambda4))
        calls.append(lam)
        return {"ok": lam == -25.0, "lambda4": lam}

    def build(p, variables, targets, options):
        def evaluate(x):
            return core.Evaluation(objective=(x[0] - 0.01) ** 2 * 1e4, metrics={}, constraints={})
        return core.Problem(name="stub_repair", variables=variables, evaluate=evaluate, verify=verify,
                            repair=lambda pd, v: {"found": True, "values": {"control.lambda4": -25.0},
                                                  "succeeded": 1, "candidates": 2})

    monkeypatch.setitem(core.OBJECTIVES, "stub_repair", core.ObjectiveSpec(
        name="stub_repair", kinds=("double_pendulum",), natural_vary=("contact.radius",), default_targets={},
        build=build))
    prep = R.prepare("rolling_dp", "stub_repair")
    out = tmp_path / "rep"
    md = R.run_optimise(prep, out, optimizer="adam", steps=2, argv=["optimise", "rolling_dp"])
    assert calls[0] != -25.0 and calls[-1] == -25.0  # verified, repaired, verified again
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["verified"]["ok"] is True and saved["repair"]["verified_before"]["ok"] is False
    text = (out / "design.toml").read_text()
    assert "# repaired: control.lambda4 = -25.0" in text
    p = sj.load(out / "design.toml")
    assert float(p.control.lambda4) == -25.0
    assert float(p.contact.radius) == md["values"]["contact.radius"]
