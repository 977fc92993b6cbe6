"""``skippy optimise --pareto A,B``'s outputs (optimise.run.run_pareto): what it writes for a front.

The front itself (optimise.hop.pareto: weighted-sum L-BFGS through the push, forward mode with
one tangent per varied value) compiles for minutes on 2 cores, so here its points are given (a
stand-in for ``pareto``'s return value, the contract: (weights, x, metrics) per point) and the
test compares the files against them: front.csv holds every point's weights, objectives and
varied values as given (exact: repr of the floats); each point_<k>/design.toml loads (the
project's own loader, every key validated) with that point's values in place (exact) and the
rest of the model as the source's; metrics.json and front.png exist and say what was not run
(``verified``: "not run"). Measured on a real front: README (Co-design: Skippy).
The front's algorithm itself (``pareto``: weightings, the vmapped L-BFGS, the normalisation and
the landing-and-limits terms) is checked on two quadratic objectives against the closed form.
"""

import csv
import json

import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.optimise import hop as OH
from skippy_jax.optimise import run as R


def test_pareto_writes_front_csv_png_and_one_design_per_point(tmp_path, monkeypatch):
    prep = R.prepare("models/skippy2d.toml", "balance_margin", vary=["kine.p8x", "kine.p9y"],
                     options={"pareto": ("hop_height", "balance_margin")})
    base = np.array([v.init for v in prep.variables])
    pts = [([1.0, 0.0], base + [0.004, -0.003], {"objective_hop_height": -0.05, "objective_balance_margin": -0.010}),
           ([0.5, 0.5], base + [0.002, -0.001], {"objective_hop_height": -0.04, "objective_balance_margin": -0.012}),
           ([0.0, 1.0], base, {"objective_hop_height": -0.03, "objective_balance_margin": -0.013})]
    seen = {}

    def fake_pareto(p, objectives, weights=None, options=None, variables=None, steps=15, along=None):
        seen.update(objectives=objectives, keys=[v.key for v in variables], steps=steps)
        assert along is None
        return pts

    monkeypatch.setattr(OH, "pareto", fake_pareto)
    out = tmp_path / "front"
    md = R.run_pareto(prep, out, steps=4, argv=["optimise", "skippy2d", "--pareto", "hop_height,balance_margin"],
                      log=lambda *a: None, verify=False)
    assert seen == {"objectives": ("hop_height", "balance_margin"), "keys": ["kine.p8x", "kine.p9y"], "steps": 4}
    rows = list(csv.DictReader(open(out / "front.csv")))
    assert len(rows) == 3
    for r, (w, x, m) in zip(rows, pts):
        assert [float(r["weight_hop_height"]), float(r["weight_balance_margin"])] == w
        assert float(r["objective_hop_height"]) == m["objective_hop_height"]
        assert [float(r["kine.p8x"]), float(r["kine.p9y"])] == list(x)
    for k, (w, x, m) in enumerate(pts):
        text = (out / f"point_{k}" / "design.toml").read_text()
        assert text.startswith("# design.toml written by skippy optimise --pareto") and "not rerun" in text
        pk = skippy_jax.load(str(out / f"point_{k}" / "design.toml"))
        assert float(np.asarray(pk.kine.p8x)) == x[0] and float(np.asarray(pk.kine.p9y)) == x[1]
        assert float(np.asarray(pk.dyn.torso_m)) == float(np.asarray(prep.p.dyn.torso_m))
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["pareto"] == ["hop_height", "balance_margin"] and doc["verified"] == "not run"
    assert len(doc["points"]) == 3 and md["varied"] == ["kine.p8x", "kine.p9y"]
    assert (out / "front.png").stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["front"]  # no temporary folder left


def _quad_specs(p, keys, a, b, r, s):
    """Two registered objectives over ``keys``: A = 1 + |x - a|^2/s^2 + R (R = ((x0 - r)/s)^2, its
    ``landing_and_limits``), B = 1 + |x - b|^2/s^2."""
    from skippy_jax.optimise import core

    def spec(name, aim, rest):
        def build(p_, variables_, targets, options):
            def evaluate(x):
                R = ((x[0] - r) / s) ** 2 if rest else 0.0
                J = 1.0 + jnp.sum(((x - aim) / s) ** 2) + R
                return core.Evaluation(objective=J, metrics={"landing_and_limits": R} if rest else {},
                                       constraints={})
            return core.Problem(name=name, variables=tuple(variables_), evaluate=evaluate)
        return core.ObjectiveSpec(name=name, kinds=("skippy2d",), natural_vary=keys, default_targets={}, build=build)

    return spec("quad_a", a, True), spec("quad_b", b, False)


def test_pareto_weighted_optima_match_closed_form(monkeypatch):
    """``optimise.hop.pareto`` itself (the vmapped optax L-BFGS over the weightings, the bounds by
    reparameterisation, the normalisation by the start's values and the landing-and-limits terms
    kept whole at every weighting) on two registered quadratic objectives over two model keys,
    against the closed-form minimiser of each weighted sum. A: 1 + |x - a|^2/s^2 + R(x) with
    R(x) = ((x0 - r)/s)^2 reported as ``landing_and_limits``; B: 1 + |x - b|^2/s^2. pareto minimises
    w_A J_A/|J_A(x0)| + w_B J_B/|J_B(x0)| + (1 - w_A) R/|J_A(x0)| (w summed to 1), a quadratic whose
    minimiser per coordinate is the weighted mean of the aims. Tolerance 1e-6 m (1e-4 of the
    bounds' 10 mm width): L-BFGS on a 2-variable quadratic in the sigmoid coordinates converges to
    machine precision in far fewer than the 40 steps given; 1e-6 leaves room for the line search's
    stopping rule."""
    from skippy_jax.optimise import core

    p = skippy_jax.load("models/skippy2d.toml")
    keys = ("kine.p8x", "kine.p9y")
    x0 = np.array([float(np.asarray(getattr(p.kine, k.split(".")[1]))) for k in keys])
    s = 2e-3  # m
    a, b, r = x0 + [3e-3, -2e-3], x0 + [-2e-3, 4e-3], x0[0] + 1e-3
    variables = OH.make_variables(p, keys, {k: (v - 5e-3, v + 5e-3) for k, v in zip(keys, x0)})

    qa, qb = _quad_specs(p, keys, a, b, r, s)
    monkeypatch.setitem(core.OBJECTIVES, "quad_a", qa)
    monkeypatch.setitem(core.OBJECTIVES, "quad_b", qb)
    W = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    pts = OH.pareto(p, ("quad_a", "quad_b"), weights=W, variables=variables, steps=40)

    sA = 1.0 + np.sum(((x0 - a) / s) ** 2) + ((x0[0] - r) / s) ** 2
    sB = 1.0 + np.sum(((x0 - b) / s) ** 2)
    for (w, x, m), (wa, wb) in zip(pts, W):
        # d/dx of wa/sA (|x-a|^2 + R) + wb/sB |x-b|^2 + (1-wa)/sA R = 0, R only in x0
        cr = np.array([1.0 / sA, 0.0])  # R's weight per coordinate: wa/sA + (1 - wa)/sA
        want = (wa / sA * a + wb / sB * b + cr * r) / (wa / sA + wb / sB + cr)
        np.testing.assert_allclose(x, want, atol=1e-6)
        assert w == [wa, wb]
        J_A = 1.0 + np.sum(((want - a) / s) ** 2) + ((want[0] - r) / s) ** 2
        assert m["objective_quad_a"] == pytest.approx(J_A, rel=1e-6)
    # a front: moving the weight from A to B never improves A nor worsens B
    ja = [m["objective_quad_a"] for _, _, m in pts]
    jb = [m["objective_quad_b"] for _, _, m in pts]
    assert ja[0] < ja[1] < ja[2] and jb[0] > jb[1] > jb[2]


def test_pareto_verifies_every_point_at_full_fidelity(tmp_path, monkeypatch):
    """With ``verify`` (the CLI's default) each point's design, with its values in place, goes to
    ``verify_hop`` (stood in for here: the whole 6 s hop compiles for minutes on 2 cores; it is
    tested in test_optimise_hop), and its result lands per point in metrics.json's ``verified``,
    front.csv's ``verified_ok`` and the design's header; a point that fails is said so. A point
    whose own landing fails gets the landing search (stood in for: a search that finds
    hop.t_land = 0.25 s for point 0 and nothing for point 1), written into its design.toml
    (``# repaired:``, the file loads with it) and verified again; metrics.json ``repair`` per
    point (null where the landing was not searched), front.csv ``landing_searched``/``found``."""
    prep = R.prepare("models/skippy2d.toml", "balance_margin", vary=["kine.p8x"],
                     options={"pareto": ("hop_height", "balance_margin")})
    x0 = prep.variables[0].init
    pts = [([1.0, 0.0], np.array([x0 + 0.002]), {"objective_hop_height": -0.05, "objective_balance_margin": -0.01}),
           ([0.5, 0.5], np.array([x0 + 0.001]), {"objective_hop_height": -0.04, "objective_balance_margin": -0.015}),
           ([0.0, 1.0], np.array([x0]), {"objective_hop_height": -0.03, "objective_balance_margin": -0.02})]
    monkeypatch.setattr(OH, "pareto", lambda *a, **k: pts)
    got, searched = [], []

    def fake_verify(p, v_target=None, tol=0.01):
        # point 0 lands only with t_land 0.25 s; point 1 never; point 2 with its own landing
        x, tl = float(np.asarray(p.kine.p8x)), float(np.asarray(p.hop.t_land))
        got.append((x, tl))
        return {"ok": (x == x0 + 0.002 and tl == 0.25) or x == x0, "apex_measured": float(len(got))}

    def fake_search(p, grid=None, log=None):
        x = float(np.asarray(p.kine.p8x))
        searched.append(x)
        found = x == x0 + 0.002
        return {"found": found, "values": {"hop.t_land": 0.25} if found else {}, "succeeded": int(found),
                "candidates": 144}

    monkeypatch.setattr(OH, "verify_hop", fake_verify)
    monkeypatch.setattr(OH, "search_landing", fake_search)
    out = tmp_path / "front"
    R.run_pareto(prep, out, steps=2, argv=["optimise"], log=lambda *a: None)
    tl0 = float(np.asarray(prep.p.hop.t_land))
    assert got == [(x0 + 0.002, tl0), (x0 + 0.002, 0.25), (x0 + 0.001, tl0), (x0, tl0)]
    assert searched == [x0 + 0.002, x0 + 0.001]  # the failing points only
    doc = json.loads((out / "metrics.json").read_text())
    assert [v["ok"] for v in doc["verified"]] == [True, False, True]
    assert doc["repair"][0]["verified_before"]["ok"] is False and doc["repair"][0]["values"] == {"hop.t_land": 0.25}
    assert doc["repair"][1]["found"] is False and doc["repair"][2] is None
    assert doc["verified"][1]["apex_measured"] == 3.0  # its own (third) verify
    rows = list(csv.DictReader(open(out / "front.csv")))
    assert [float(r["verified_ok"]) for r in rows] == [1.0, 0.0, 1.0]
    assert [float(r["landing_searched"]) for r in rows] == [1.0, 1.0, 0.0]
    assert [float(r["landing_found"]) for r in rows] == [1.0, 0.0, 0.0]
    t0 = (out / "point_0" / "design.toml").read_text()
    assert "# repaired: hop.t_land = 0.25" in t0 and "re-balanced" in t0
    p0 = skippy_jax.load(out / "point_0" / "design.toml")
    assert float(p0.hop.t_land) == 0.25 and float(p0.kine.p8x) == x0 + 0.002
    assert "FAILED" in (out / "point_1" / "design.toml").read_text()
    p1 = skippy_jax.load(out / "point_1" / "design.toml")
    assert float(p1.hop.t_land) == tl0  # nothing found: the model's own landing stays
    assert "re-balanced" in (out / "point_2" / "design.toml").read_text()


def test_pareto_along_holds_the_key_and_optimises_the_first_objective(monkeypatch):
    """``pareto(along=(key, values))``, the epsilon-constraint front (``skippy optimise --pareto
    A,B --along KEY=LO:HI[:N]``): point k holds ``key`` at values[k] and minimises A alone over
    the other variables, one vmapped L-BFGS; B is evaluated there. On the quadratics of the test
    above (A = 1 + |x - a|^2/s^2 + ((x0 - r)/s)^2, B = 1 + |x - b|^2/s^2), holding x1 the minimiser
    over x0 is (a0 + r)/2 in closed form for every point, and B's value follows from it. Tolerance
    1e-6 m as above (L-BFGS on a 1-variable quadratic)."""
    from skippy_jax.optimise import core

    p = skippy_jax.load("models/skippy2d.toml")
    keys = ("kine.p8x", "kine.p9y")
    x0 = np.array([float(np.asarray(getattr(p.kine, k.split(".")[1]))) for k in keys])
    s = 2e-3
    a, b, r = x0 + [3e-3, -2e-3], x0 + [-2e-3, 4e-3], x0[0] + 1e-3
    qa, qb = _quad_specs(p, keys, a, b, r, s)
    monkeypatch.setitem(core.OBJECTIVES, "quad_a", qa)
    monkeypatch.setitem(core.OBJECTIVES, "quad_b", qb)
    variables = OH.make_variables(p, keys, {k: (v - 5e-3, v + 5e-3) for k, v in zip(keys, x0)})
    held = x0[1] + np.array([-3e-3, 0.0, 3e-3])
    pts = OH.pareto(p, ("quad_a", "quad_b"), variables=variables, steps=40, along=("kine.p9y", held))
    assert len(pts) == 3
    for (w, x, m), h in zip(pts, held):
        assert w == [1.0, 0.0] and m["along_value"] == h
        assert x[1] == h  # held exactly
        np.testing.assert_allclose(x[0], (a[0] + r) / 2, atol=1e-6)
        want_b = 1.0 + ((x[0] - b[0]) / s) ** 2 + ((h - b[1]) / s) ** 2
        assert m["objective_quad_b"] == pytest.approx(want_b, rel=1e-9)
    # B improves as the held value moves towards b1 (above x0), A worsens away from a1 (below it)
    jb = [m["objective_quad_b"] for _, _, m in pts]
    ja = [m["objective_quad_a"] for _, _, m in pts]
    assert jb[0] > jb[1] > jb[2] and ja[0] < ja[1] < ja[2]
    with pytest.raises(ValueError, match="not one of the varied keys"):
        OH.pareto(p, ("quad_a", "quad_b"), variables=variables, steps=1, along=("kine.p9x", held))


def test_pareto_along_writes_the_held_value_and_the_non_dominated_points(tmp_path, monkeypatch):
    """``run_pareto`` with ``--along``: the held key joins the varied values (front.csv, each
    design.toml, exact), the first objective keeps its own terms (no weights passed), metrics.json says the method and the held values,
    and ``on_front`` marks the non-dominated points among the re-balanced ones (here: point 2 is
    dominated by point 1 in both objectives, point 3 failed its whole hop)."""
    prep = R.prepare("models/skippy2d.toml", "hop_height", vary=["kine.p8x"],
                     options={"pareto": ("hop_height", "balance_margin"), "along": "hop.q10_ref=0.03:0.05:4"})
    assert prep.options["along"]["variable"].key == "hop.q10_ref"
    np.testing.assert_array_equal(prep.options["along"]["values"], np.linspace(0.03, 0.05, 4))
    x0 = prep.variables[0].init
    obj = [(-30.0, -105.0), (-40.0, -98.0), (-35.0, -95.0), (-50.0, -90.0)]  # (hop_height, balance_margin)
    seen = {}

    def fake_pareto(p, objectives, weights=None, options=None, variables=None, steps=15, along=None):
        seen.update(keys=[v.key for v in variables], along=along, options=options)
        return [([1.0, 0.0], np.array([x0 + 1e-3 * k, v]),
                 {"along_value": float(v), "hop_height": -o[0] / 100, "balance_margin": -o[1] / 100,
                  "objective_hop_height": o[0], "objective_balance_margin": o[1]})
                for k, (v, o) in enumerate(zip(along[1], obj))]

    monkeypatch.setattr(OH, "pareto", fake_pareto)
    monkeypatch.setattr(OH, "verify_hop", lambda p, v_target=None, tol=0.01: {"ok": float(p.hop.q10_ref) < 0.049})
    monkeypatch.setattr(OH, "search_landing", lambda p, grid=None, log=None: {"found": False, "candidates": 0})
    out = tmp_path / "front"
    md = R.run_pareto(prep, out, steps=3, argv=["optimise"], log=lambda *a: None)
    assert seen["keys"] == ["kine.p8x", "hop.q10_ref"] and seen["along"][0] == "hop.q10_ref"
    assert "weights" not in seen["options"]  # the objective's own terms, the landing's start included
    rows = list(csv.DictReader(open(out / "front.csv")))
    assert [float(r["hop.q10_ref"]) for r in rows] == list(np.linspace(0.03, 0.05, 4))
    assert [r["on_front"] for r in rows] == ["1.0", "1.0", "0.0", "0.0"]
    for k in range(4):
        pk = skippy_jax.load(out / f"point_{k}" / "design.toml")
        assert float(pk.hop.q10_ref) == np.linspace(0.03, 0.05, 4)[k]
        assert "hop.q10_ref held at" in (out / f"point_{k}" / "design.toml").read_text()
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["method"] == "epsilon-constraint" and doc["along"]["key"] == "hop.q10_ref"
    assert md["varied"] == ["kine.p8x", "hop.q10_ref"]


@pytest.mark.parametrize("along, vary, msg", [
    ("hop.q10_ref", (), "expected KEY=LO:HI"),
    ("hop.q10_ref=0.03:0.05:1", (), "N = 1 points is out of range"),
    ("hop.q10_ref=0.03:0.05:x", (), "is not an integer"),
    ("hop.q10_ref=0.05:0.03", (), "LO"),
    ("hop.profile=0:1", (), "not a scalar number"),
    ("hop.q10_ref=0.03:0.05", ("hop.q10_ref",), "also in --vary"),
    ("hop.nosuch=0:1", (), "unknown key"),
])
def test_pareto_along_bad_input(along, vary, msg):
    """--along's bad input refused before anything compiles, the key and the range named."""
    from skippy_jax.params import ParamError

    with pytest.raises(ParamError, match=msg):
        R.prepare("models/skippy2d.toml", "hop_height", vary=list(vary),
                  options={"pareto": ("hop_height", "balance_margin"), "along": along})
