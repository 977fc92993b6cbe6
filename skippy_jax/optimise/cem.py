"""The cross-entropy method over whole hops (landing included): Skippy's derivative-free profile
search, batched (each iteration one vmapped :func:`skippy_jax.skippy.hop.hop_rollout` of
``n_samples`` hops; GPU-friendly). Moved here from :mod:`skippy_jax.skippy.hop` (whose names
``hop_score``, ``landing_score`` and ``search_profile`` still resolve to these); the recipes that
found the shipped profiles are in models/skippy2d.toml ``[hop]``; ``python -m
experiments.search_hop`` runs it. Compare :mod:`skippy_jax.optimise.hop`, the gradient path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.params import Params
from skippy_jax.skippy import plant as SP
from skippy_jax.skippy.hop import HopConfig, HopMetrics, hop_rollout
from skippy_jax._compat import mjx

__all__ = ["hop_score", "landing_score", "perturbed", "population", "search_profile", "target_score"]


def _velocity_miss(m: HopMetrics, v_target):
    """|vz at lift-off - v_target| + |vz at the push's end - v_target| (m/s; no lift-off: vz 0)."""
    vlo = jnp.where(jnp.isfinite(m.vz_liftoff), m.vz_liftoff, 0.0)
    return jnp.abs(vlo - v_target) + jnp.abs(jnp.nan_to_num(m.v_takeoff) - v_target)


def hop_score(m: HopMetrics, v_target: float = 1.0):
    """A hop's cost for the search (lower is better; shapes follow ``m``): the lift-off and the
    push's-end vertical CoM velocities' distances from ``v_target`` (m/s), plus 1 for a hop that
    is not re-balanced, 1 more for a fall, and 2 for no lift-off (nan metrics); plus 0.1 x the
    final CoM offset from the toe (cm, at most 1) and up to 1 for a bounce after the landing
    (the toe's highest point after the touchdown, 1 per 5 mm, at most 1). Event-based and
    discontinuous on purpose: it scores the whole hop, landing included, where the smooth
    take-off objectives cannot see the landing."""
    miss = _velocity_miss(m, v_target)
    cx = jnp.where(jnp.isfinite(m.final_cx), jnp.abs(m.final_cx), 1.0)
    bounce = jnp.where(jnp.isfinite(m.max_toe_after_landing), m.max_toe_after_landing, 1.0)
    return (miss + 1.0 * ~m.rebalanced + 1.0 * m.fell + 2.0 * ~jnp.isfinite(m.vz_liftoff)
            + 10.0 * jnp.minimum(cx, 0.1) + jnp.clip(bounce / 5e-3, 0.0, 1.0))


def target_score(target: str = "v_takeoff"):
    """:func:`hop_score` with its velocity term on the one metric a target names (``"v_takeoff"``:
    the CoM's vz at the push's end; ``"v_liftoff"``: at the lift-off event), twice its distance from
    ``v_target`` (so that the term weighs as the two distances of :func:`hop_score` do): the score
    of ``skippy optimise --optimizer cem``, whose verify judges that metric alone. A no-lift-off hop
    counts vz 0, as in :func:`hop_score`."""
    if target not in ("v_takeoff", "v_liftoff"):
        raise ValueError(f"target_score: target {target!r} must be 'v_takeoff' or 'v_liftoff'")

    def score(m: HopMetrics, v_target: float = 1.0):
        v = m.vz_liftoff if target == "v_liftoff" else m.v_takeoff
        v = jnp.where(jnp.isfinite(v), v, 0.0)
        return hop_score(m, v_target) - _velocity_miss(m, v_target) + 2.0 * jnp.abs(v - v_target)

    return score


def landing_score(m: HopMetrics, v_target: float = 1.0):
    """:func:`hop_score` with the take-off held harder (20 x the velocity misses) and a
    continuous guide for hops that fall: 10 x |c_x at the touchdown| (m; 1 when there is none).
    For searches where every hop near the target velocity falls (the main springs)."""
    miss = _velocity_miss(m, v_target)
    cxt = jnp.where(jnp.isfinite(m.cx_touchdown), jnp.abs(m.cx_touchdown), 0.1)
    return hop_score(m, v_target) + 19.0 * miss + 10.0 * cxt


def population(rng: np.random.Generator, mean, std, n_samples: int, K: int, bound: float, best_x=None,
               keep_start: bool = False) -> np.ndarray:
    """One CEM iteration's candidates, (n_samples, mean.size): N(mean, std), the first K entries
    (the profile, V) rounded to 0.01 V within +-``bound``, the rest (landing gains) >= 0 to 1e-4;
    the first candidate is ``best_x`` when given (elitism), else with ``keep_start`` ``mean``
    itself (rounded and bounded the same way)."""
    X = mean + std * rng.standard_normal((n_samples, mean.size))
    X[:, :K] = np.round(np.clip(X[:, :K], -bound, bound), 2)
    X[:, K:] = np.round(np.maximum(X[:, K:], 0.0), 4)
    if best_x is not None:
        X[0] = best_x  # elitism: the best so far stays in the population
    elif keep_start:
        X[0, :K] = np.round(np.clip(mean[:K], -bound, bound), 2)
        X[0, K:] = np.round(np.maximum(mean[K:], 0.0), 4)
    return X


def perturbed(rng: np.random.Generator, X, perturb: int, K: int, bound: float, perturb_V: float,
              perturb_gain: float, common: bool = False) -> np.ndarray:
    """Every candidate of ``X`` (n, K + n_g) followed by ``perturb`` perturbed copies, (n (1 +
    perturb), K + n_g): N(0, ``perturb_V``) V on every profile sample (within +-``bound``), the
    gains scaled by U(1 -+ ``perturb_gain``). ``common``: the same ``perturb`` draws for every
    candidate, in the same order (common random numbers); else each candidate its own."""
    n, n_g = X.shape[0], X.shape[1] - K
    R = 1 + perturb
    Xp = np.repeat(X, R, axis=0)
    if perturb:
        sel = np.arange(Xp.shape[0]) % R != 0
        n_d = 1 if common else n  # candidates with draws of their own
        dv = perturb_V * rng.standard_normal((n_d * perturb, K))
        dg = 1.0 + perturb_gain * rng.uniform(-1.0, 1.0, (n_d * perturb, n_g))
        Xp[sel, :K] = np.clip(Xp[sel, :K] + np.tile(dv, (n // n_d, 1)), -bound, bound)
        Xp[sel, K:] *= np.tile(dg, (n // n_d, 1))
    return Xp


def search_profile(plant: SP.SkippyPlant, mx_tree: mjx.Model, p: Params, mean, std, *,
                   n_samples: int = 256, n_elite: int = 16, iters: int = 8, seed: int = 0,
                   config: HopConfig = HopConfig(), bound: float | None = None,
                   v_target: float = 1.0, log=None, score=hop_score, landing_gains: bool = False,
                   perturb: int = 0, perturb_V: float = 0.2, perturb_gain: float = 0.2,
                   common: bool = False, keep_start: bool = False, costs: list | None = None):
    """The cross-entropy method over push profiles scored on the whole hop (:func:`hop_score`):
    each iteration samples ``n_samples`` profiles from N(mean, std) (V, clipped to +-``bound``,
    default 98 % of the battery), runs them as one vmapped :func:`hop_rollout`, and refits mean
    and std to the ``n_elite`` best. ``mean`` and ``std`` (K,) V; ``log(i, best_cost, metrics,
    best_x)`` is called after each iteration (returning True stops the search there);
    ``score(metrics, v_target)`` the cost (:func:`hop_score`, :func:`landing_score`,
    :func:`target_score`). ``landing_gains``: the last two entries of ``mean`` and ``std`` are
    the landing phase's ``yield_gain`` ((m/s)/rad) and ``yield_damping`` ((m/s)/(rad/s)), searched
    with the profile (clipped at >= 0; ``config.landing`` must not be "none"). Returns (best
    vector, profile samples rounded to 0.01 V, its HopMetrics, the best cost per iteration).
    ``perturb`` > 0: a robust search; each candidate is also run ``perturb`` times with N(0,
    ``perturb_V``) V added to every sample and its gains scaled by U(1 -+ ``perturb_gain``), and
    its cost is the mean over the 1 + ``perturb`` hops (the metrics reported are the unperturbed
    hop's). ``common``: the same ``perturb`` perturbations for every candidate of an iteration
    (common random numbers, drawn anew each iteration: candidates are compared on the same draws,
    so a few copies rank them). ``keep_start``: the first iteration evaluates ``mean`` itself as
    its first candidate (later ones keep the best so far there), so the result is never worse
    than the start on the search's own score. ``costs``: a list that gets each iteration's cost
    per candidate ((n_samples,) numpy; with ``keep_start`` the first iteration's [0] is the
    start's)."""
    bound = 0.98 * float(np.asarray(p.motor.battery)) if bound is None else bound
    mean, std = np.asarray(mean, float), np.asarray(std, float)
    n_g = 2 if landing_gains else 0
    if landing_gains and config.landing == "none":
        raise ValueError("search_profile(landing_gains=True) needs HopConfig.landing = 'yield'")
    K = mean.size - n_g
    from skippy_jax.skippy import control as SC

    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)  # the start, compiled on its own (no derivative)
    if landing_gains:
        run_ = jax.jit(jax.vmap(lambda x, ref: hop_rollout(plant, mx_tree, p, x[:K], config=config, ref=ref,
                                                           yield_gain=x[K], yield_damping=x[K + 1])[1],
                                in_axes=(0, None)))
    else:
        run_ = jax.jit(jax.vmap(lambda x, ref: hop_rollout(plant, mx_tree, p, x, config=config, ref=ref)[1],
                                in_axes=(0, None)))

    def run(x):
        return run_(x, ref)
    rng = np.random.default_rng(seed)
    best_x, best_c, best_m, hist = None, np.inf, None, []
    for i in range(iters):
        X = population(rng, mean, std, n_samples, K, bound, best_x, keep_start)
        R = 1 + perturb
        Xp = perturbed(rng, X, perturb, K, bound, perturb_V, perturb_gain, common)
        mp = run(jnp.asarray(Xp))
        cp = np.asarray(score(mp, v_target))
        cp = np.where(np.isfinite(cp), cp, 10.0).reshape(-1, R)
        c = cp.mean(1)
        if costs is not None:
            costs.append(c.copy())
        m = jax.tree_util.tree_map(lambda a: np.asarray(a)[::R], mp)
        order = np.argsort(c)
        elite = X[order[:n_elite]]
        mean, std = elite.mean(0), elite.std(0) + np.where(np.arange(mean.size) < K, 0.2, 0.005)
        if c[order[0]] < best_c:
            best_c, best_x = float(c[order[0]]), X[order[0]].copy()
            best_m = jax.tree_util.tree_map(lambda a: np.asarray(a)[order[0]], m)
        hist.append(best_c)
        if log is not None and log(i, best_c, best_m, best_x) is True:
            break  # the caller's stop (e.g. converged)
    return best_x, best_m, hist
