"""``skippy optimise --pareto A,B``'s outputs (optimise.run.run_pareto): what it writes for a front.

The front itself (optimise.hop.pareto: weighted-sum L-BFGS through the push, forward mode with
one tangent per varied value) compiles for minutes on 2 cores, so here its points are given (a
stand-in for ``pareto``'s return value, the contract: (weights, x, metrics) per point) and the
test compares the files against them: front.csv holds every point's weights, objectives and
varied values as given (exact: repr of the floats); each point_<k>/design.toml loads (the
project's own loader, every key validated) with that point's values in place (exact) and the
rest of the model as the source's; metrics.json and front.png exist and say what was not run
(``verified``: "not run"). Measured on a real front: README (Co-design: Skippy).
"""

import csv
import json

import numpy as np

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

    def fake_pareto(p, objectives, weights=None, options=None, variables=None, steps=15):
        seen.update(objectives=objectives, keys=[v.key for v in variables], steps=steps)
        return pts

    monkeypatch.setattr(OH, "pareto", fake_pareto)
    out = tmp_path / "front"
    md = R.run_pareto(prep, out, steps=4, argv=["optimise", "skippy2d", "--pareto", "hop_height,balance_margin"],
                      log=lambda *a: None)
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
