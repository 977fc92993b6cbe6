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
