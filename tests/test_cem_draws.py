"""The cross-entropy search's candidates and perturbed copies (skippy_jax.optimise.cem), pure numpy.

What each test compares against: the draws written out by hand from the same generator (the
order in which ``search_profile`` consumed it before ``population`` / ``perturbed`` were split out,
so the searches recorded in the README and the model file reproduce), and the definitions in the
docstrings (common random numbers: every candidate sees the same copies). Exact equality: the same
arithmetic on the same draws.
"""

import numpy as np

from skippy_jax.optimise import cem

K, BOUND = 4, 23.52


def _by_hand(seed, mean, std, n, perturb, V, g, best_x=None):
    """search_profile's draws as its loop wrote them inline (its own copies per candidate)."""
    rng = np.random.default_rng(seed)
    X = mean + std * rng.standard_normal((n, mean.size))
    X[:, :K] = np.round(np.clip(X[:, :K], -BOUND, BOUND), 2)
    X[:, K:] = np.round(np.maximum(X[:, K:], 0.0), 4)
    if best_x is not None:
        X[0] = best_x
    R = 1 + perturb
    Xp = np.repeat(X, R, axis=0)
    sel = np.arange(Xp.shape[0]) % R != 0
    Xp[sel, :K] = np.clip(Xp[sel, :K] + V * rng.standard_normal((sel.sum(), K)), -BOUND, BOUND)
    Xp[sel, K:] *= 1.0 + g * rng.uniform(-1.0, 1.0, (sel.sum(), mean.size - K))
    return X, Xp


def test_own_copies_reproduce_the_inline_draws():
    mean = np.array([6.0, -7.0, 12.0, 10.0, 0.06, 0.02])
    std = np.array([2.0, 2.0, 2.0, 2.0, 0.01, 0.005])
    for best in (None, np.array([1.0, 2.0, 3.0, 4.0, 0.05, 0.01])):
        X0, Xp0 = _by_hand(7, mean, std, 5, 3, 0.2, 0.2, best)
        rng = np.random.default_rng(7)
        X = cem.population(rng, mean, std, 5, K, BOUND, best)
        Xp = cem.perturbed(rng, X, 3, K, BOUND, 0.2, 0.2)
        np.testing.assert_array_equal(X, X0)
        np.testing.assert_array_equal(Xp, Xp0)


def test_common_copies_are_the_same_offsets_for_every_candidate():
    """With ``common`` every candidate's i-th copy is the candidate plus the same profile offset
    and times the same gain factor (away from the +-bound clip), the nominal rows untouched."""
    rng = np.random.default_rng(1)
    X = np.array([[1.0, 2.0, 3.0, 4.0, 0.06, 0.02], [5.0, -6.0, 7.0, 8.0, 0.1, 0.03],
                  [0.0, 0.0, 0.0, 0.0, 0.2, 0.01]])
    Xp = cem.perturbed(rng, X, 4, K, BOUND, 0.2, 0.2, common=True).reshape(3, 5, 6)
    np.testing.assert_array_equal(Xp[:, 0], X)
    dv = Xp[:, 1:, :K] - X[:, None, :K]
    dg = Xp[:, 1:, K:] / X[:, None, K:]
    for j in (1, 2):
        np.testing.assert_allclose(dv[j], dv[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(dg[j], dg[0], rtol=1e-12)
    assert np.all(np.abs(dv[0]) > 0) and np.all(np.abs(dg[0] - 1.0) <= 0.2)
    # without common, the copies differ between candidates
    Xq = cem.perturbed(np.random.default_rng(1), X, 4, K, BOUND, 0.2, 0.2).reshape(3, 5, 6)
    assert not np.allclose(Xq[1, 1:, :K] - X[1, :K], Xq[0, 1:, :K] - X[0, :K])


def test_keep_start_puts_the_start_first_and_elitism_wins():
    mean = np.array([6.123, -7.0, 30.0, 10.0])
    std = np.full(4, 1.0)
    X = cem.population(np.random.default_rng(0), mean, std, 6, K, BOUND, keep_start=True)
    np.testing.assert_array_equal(X[0], [6.12, -7.0, BOUND, 10.0])  # rounded and bounded
    assert np.all(np.abs(X) <= BOUND) and np.all(X == np.round(X, 2))
    best = np.array([1.0, 1.0, 1.0, 1.0])
    X = cem.population(np.random.default_rng(0), mean, std, 6, K, BOUND, best, keep_start=True)
    np.testing.assert_array_equal(X[0], best)
    X = cem.population(np.random.default_rng(0), mean, std, 6, K, BOUND)
    assert not np.array_equal(X[0], [6.12, -7.0, BOUND, 10.0])


def test_skippy_optimise_cem_writes_the_search_and_its_verify(tmp_path, monkeypatch):
    """``skippy optimise --optimizer cem`` (run.run_optimise) around a stand-in search: what it
    hands the search (the model's profile as the start, kept in the population; --robust 3 as 2
    common perturbed copies per candidate; the model's hop as verify runs it), and what it writes
    from what the search reports: history.csv a row per iteration, objective_initial the start's
    score (the first iteration's candidate 0), design.toml with the search's profile, metrics.json
    with the verify (``verify_robust`` with --robust: a stand-in too; the real search and verify
    run whole 6 s hops, minutes of compile on 2 cores: the README's GPU run measures them)."""
    import collections
    import csv
    import json

    import skippy_jax
    from skippy_jax.optimise import hop as OH
    from skippy_jax.optimise import run as R

    M = collections.namedtuple("M", "v_takeoff rebalanced")
    seen = {}
    flat = False

    def search(plant, tree, p, mean, std, *, n_samples, n_elite, iters, seed, config, log, score, v_target,
               perturb, perturb_V, perturb_gain, common, keep_start, costs):
        seen.update(mean=mean.copy(), n=n_samples, perturb=perturb, common=common, keep=keep_start,
                    v=v_target, t_total=config.t_total, t_land=config.t_land, dv=perturb_V)
        x = mean.copy()
        for i in range(iters):
            if flat:  # no progress after the first iteration
                costs.append(np.linspace(0.5, 2.0, n_samples) if i else np.linspace(1.0, 2.0, n_samples))
            else:
                costs.append(np.linspace(1.0, 2.0, n_samples) / (i + 2) if i else np.linspace(1.0, 2.0, n_samples))
            x = x + 0.01
            if log(i, float(costs[-1].min()), M(1.0, True), x) is True:
                break
        return x, M(1.0, True), [float(c.min()) for c in costs]

    monkeypatch.setattr(cem, "search_profile", search)
    monkeypatch.setattr(OH, "verify_robust", lambda p, n=200, seed=0, options=None: {
        "ok": True, "rebalance_rate": 1.0, "n": n, "profile": np.asarray(p.hop.profile).tolist()})
    monkeypatch.setattr(OH, "verify_hop", lambda p, v_target=None, tol=0.01, target="v_takeoff": {"ok": True})
    prep = R.prepare("models/skippy2d.toml", "hop", options={"robust": 3})
    out = tmp_path / "cem"
    md = R.run_optimise(prep, out, optimizer="cem", steps=3, cem_samples=8, log=lambda *a: None)
    p0 = skippy_jax.load("models/skippy2d.toml")
    np.testing.assert_array_equal(seen["mean"], np.asarray(p0.hop.profile))
    assert (seen["n"], seen["perturb"], seen["common"], seen["keep"], seen["v"]) == (8, 2, True, True, 1.0)
    assert seen["t_total"] == float(np.asarray(p0.hop.t_total)) and seen["t_land"] == float(np.asarray(p0.hop.t_land))
    assert seen["dv"] == OH.ROBUST["dv"]
    assert md["optimizer"] == "cem" and md["cem_samples"] == 8 and md["robust_copies"] == 3
    assert md["objective_initial"] == 1.0 and md["objective"] == 1.0 / 4 and md["improved"] is True
    assert md["steps"] == 3 and md["evaluations"] == 3 * 8 * 3
    want = np.round(np.asarray(p0.hop.profile) + 0.03, 10)
    assert md["verified"]["ok"] is True and np.allclose(md["verified"]["profile"], want)
    head = (out / "design.toml").read_text().splitlines()[:4]
    assert "cem over whole hops: hop_score at v_takeoff 1 m/s" in head[2] and "the mean over 3 hops" in head[2]
    assert "(cem, 8 candidates, --steps 3 iterations)" in head[3]
    pd = skippy_jax.load(out / "design.toml")
    np.testing.assert_allclose(np.asarray(pd.hop.profile), want, atol=1e-12)
    rows = list(csv.DictReader(open(out / "history.csv")))
    assert [float(r["objective"]) for r in rows] == [1.0, 1.0 / 3, 1.0 / 4]  # each iteration's best
    assert json.loads((out / "metrics.json").read_text())["optimizer"] == "cem"
    assert (out / "convergence.png").stat().st_size > 0
    assert md["stopped"] == "--steps 3 iterations"
    # a search that stops improving: stopped after CEM_PATIENCE iterations without progress
    flat = True
    md = R.run_optimise(prep, tmp_path / "flat", optimizer="cem", steps=20, cem_samples=8, log=lambda *a: None)
    assert md["steps"] == 2 + R.CEM_PATIENCE and md["stopped"].startswith("converged")
    assert md["objective"] == 0.5 and md["objective_initial"] == 1.0


def test_target_score_moves_the_velocity_term_onto_the_target():
    """cem.target_score(target) against hop_score by hand: the same penalties, the two velocity
    distances replaced by twice the target metric's (no lift-off: vz 0, as hop_score counts it)."""
    import collections

    import jax.numpy as jnp
    import pytest

    F = collections.namedtuple("F", "vz_liftoff v_takeoff rebalanced fell final_cx max_toe_after_landing")
    m = F(jnp.array([1.4166, jnp.nan]), jnp.array([1.3823, 1.2]), jnp.array([True, False]), jnp.array([False, True]),
          jnp.array([1e-3, jnp.nan]), jnp.array([-3e-5, 2e-3]))
    base = np.asarray(cem.hop_score(m, 1.4))
    vlo = np.array([1.4166, 0.0])
    vto = np.array([1.3823, 1.2])
    miss = np.abs(vlo - 1.4) + np.abs(vto - 1.4)
    np.testing.assert_allclose(np.asarray(cem.target_score("v_liftoff")(m, 1.4)),
                               base - miss + 2 * np.abs(vlo - 1.4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(cem.target_score("v_takeoff")(m, 1.4)),
                               base - miss + 2 * np.abs(vto - 1.4), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="v_apex"):
        cem.target_score("v_apex")
