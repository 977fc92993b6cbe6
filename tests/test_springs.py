"""Tests of skippy_jax.physics.springs against the Table 7.2 calibration, an independent scipy/numpy
reference, scipy quadrature, finite differences and the model's own stated hysteresis loss."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize

from skippy_jax.physics import springs as sp

SPRINGS = {"main": sp.main_spring, "ankle": sp.ankle_spring}

# Jitted once per function: tests call these with different shapes/springs only where needed.
force = jax.jit(sp.force)
elastic_force = jax.jit(sp.elastic_force)
energy = jax.jit(sp.energy)
stiffness = jax.jit(sp.stiffness)


def _straight_comp(s) -> float:
    """Compression (fraction of L_R) of the straight strip, L = S: negative (tension)."""
    return 1.0 - float(sp.arc_length(s)) / float(s.L_R)


# ----------------------------------------------------------------------------- independent ref


def _ref_force_per_spring(L_R, theta, F25, L):
    """Plain numpy + brentq implementation of the DESIGN.md model (no series, no Newton)."""
    sinc = lambda p: np.sin(p / 2) / (p / 2)  # noqa: E731
    dLdphi = lambda S, p: S * ((p / 2) * np.cos(p / 2) - np.sin(p / 2)) / (p / 2) ** 2 / 2  # noqa: E731
    S = L_R / sinc(theta)
    inv = lambda r: optimize.brentq(lambda p: sinc(p) - r, 1e-9, 2 * np.pi, xtol=1e-15, rtol=1e-15)  # noqa: E731
    p25 = inv(0.75 * L_R / S)
    k = -F25 * dLdphi(S, p25) / (p25 - theta)
    p = inv(L / S)
    return -k * (p - theta) / dLdphi(S, p), k


@pytest.mark.parametrize("name", SPRINGS)
def test_force_at_25_percent_is_F25(name):
    """F(0.75 L_R) equals n_parallel * F25 (Table 7.2 calibration), to 1e-9 relative.

    k is defined by this very condition, so the only error is float64 round-off through the
    Newton solve of the same chord ratio (~1e-15); 1e-9 leaves room for platform differences.
    """
    s = SPRINGS[name]()
    F = float(force(s, 0.75 * s.L_R))
    assert F == pytest.approx(s.n_parallel * float(s.F25), rel=1e-9)


@pytest.mark.parametrize("name", SPRINGS)
def test_matches_independent_reference(name):
    """Force against a plain numpy/brentq implementation of the same equations, 1e-9 relative.

    The reference avoids every numerical device of the module (series, cubic guess, Newton,
    custom_jvp); both are float64 root solves to ~1e-15, the direct sin/cos forms of the
    reference lose at most ~1e-13 by cancellation at these angles. Also pins k (Table 7.2).
    """
    s = SPRINGS[name]()
    L_R, th, F25 = float(s.L_R), float(s.theta), float(s.F25)
    comps = [0.3 * _straight_comp(s), 0.05, 0.1, 0.2, 0.3, 0.5, 0.9]
    for c in comps:
        ref, k = _ref_force_per_spring(L_R, th, F25, L_R * (1 - c))
        got = float(force(s, L_R * (1 - c))) / s.n_parallel
        assert got == pytest.approx(ref, rel=1e-9), c
    assert float(sp.bending_constant(s)) == pytest.approx(k, rel=1e-12)


@pytest.mark.parametrize("name", SPRINGS)
def test_regressive_over_0_to_30_percent(name):
    """Stiffness falls strictly monotonically with compression on a 301-point grid over 0-30 %.

    A strict inequality: the slowest fall (Main, near 30 %) is ~60 N/m per 0.1 % step, about
    1e-2 relative, far above round-off. Also checks the analytic stiffness against autodiff of
    the force (-dF/dL), to 1e-9 relative (both exact in float64).
    """
    s = SPRINGS[name]()
    L = s.L_R * (1 - jnp.linspace(0.0, 0.30, 301))
    K = np.asarray(stiffness(s, L))
    assert np.all(K > 0)
    assert np.all(np.diff(K) < 0)
    K_ad = -jax.jit(jax.vmap(jax.grad(sp.force, argnums=1), (None, 0)))(s, L)
    np.testing.assert_allclose(K, K_ad, rtol=1e-9)


def test_main_spring_has_no_force_peak_and_stiffness_minimum_near_35_percent():
    """Main spring: F rises monotonically up to L = 0 (no peak), stiffness minimum at 35.09 %.

    Grid of 0.01 % steps over 0-100 %: the minimum is located to the grid step, so the
    tolerance is 0.02 %; the value (7586 N/m per spring, 4x total) to 1e-4 relative.
    """
    s = sp.main_spring()
    c = jnp.linspace(0.0, 1.0, 10001)
    L = s.L_R * (1 - c)
    F = np.asarray(force(s, L))
    K = np.asarray(stiffness(s, L))
    assert np.all(np.diff(F) > 0)
    i = int(np.argmin(K))
    assert float(c[i]) == pytest.approx(0.3509, abs=2e-4)
    assert K[i] / 4 == pytest.approx(7585.67, rel=1e-4)


@pytest.mark.parametrize("name", SPRINGS)
def test_energy_is_integral_of_force(name):
    """With F_H = 0, E(L) = integral_L^{L_R} F dL (scipy quad), 1e-6 relative.

    quad reaches ~1e-13 on this smooth integrand; 1e-6 is the brief's tolerance. Lengths cover
    compression up to 60 %, tension up to 90 % of the way to straight, and one point beyond the
    modelled range (the C1 continuation must stay conservative).
    """
    s = SPRINGS[name]().replace(F_H=jnp.asarray(0.0))
    L_R = float(s.L_R)
    f = lambda x: float(force(s, x, 1.0))  # noqa: E731  (v != 0: F_H = 0 must still be elastic)
    L_hi = float(sp.arc_length(s)) * float(sp._sinc(jnp.asarray(0.5 * sp.PHI_MIN)))
    lengths = [L_R * (1 - c) for c in (0.05, 0.25, 0.6, 0.5 * _straight_comp(s), 0.9 * _straight_comp(s))]
    lengths.append(L_hi + 1e-4)
    for L in lengths:
        pts = [L_hi] if L > L_hi else None
        W, _ = integrate.quad(f, L, L_R, epsabs=0.0, epsrel=1e-12, limit=200, points=pts)
        E = float(energy(s, L))
        assert E == pytest.approx(W, rel=1e-6), L


@pytest.mark.parametrize("name", SPRINGS)
def test_hysteresis_loop_area_equals_stated_loss(name):
    """Loop area of a slow sinusoidal cycle (0 <-> 30 %, 1 s) equals 2 (F_H/100) int |F_el| dL.

    The loop area is integrated in time with quad; the stated loss with quad in L. The model is
    exact for |v| >> v_eps; the cycle's turning point at 30 % spends ~v_eps^2/a (a = 1.2 m/s^2)
    of stroke in the tanh transition, a relative deficit ~1e-5; tolerance 1e-4.
    """
    s = SPRINGS[name]()
    L_R, c_max = float(s.L_R), 0.30
    A = 0.5 * c_max * L_R
    L_of_t = lambda t: L_R - A * (1 - np.cos(2 * np.pi * t))  # noqa: E731
    v_of_t = lambda t: -2 * np.pi * A * np.sin(2 * np.pi * t)  # noqa: E731
    # Work done on the spring by whoever moves its ends: -F dL.
    p = lambda t: -float(force(s, L_of_t(t), v_of_t(t))) * v_of_t(t)  # noqa: E731
    loop, _ = integrate.quad(p, 0.0, 1.0, points=[0.5], limit=400, epsabs=0.0, epsrel=1e-10)
    Fel = lambda x: abs(float(elastic_force(s, x)))  # noqa: E731
    stroke, _ = integrate.quad(Fel, L_R * (1 - c_max), L_R, epsabs=0.0, epsrel=1e-12)
    stated = 2 * float(s.F_H) / 100 * stroke
    assert loop > 0
    assert loop == pytest.approx(stated, rel=1e-4)
    # And the brief's form: for a compression-only stroke it is 2 (F_H/100) E(stroke).
    assert stated == pytest.approx(2 * float(s.F_H) / 100 * float(energy(s, L_R * (1 - c_max))), rel=1e-9)


def test_hysteresis_direction():
    """Compressing (v < 0) needs more force than the elastic force, extending less, by F_H %.

    |v| = 1 m/s = 1000 v_eps: tanh = 1 to round-off, so exact to 1e-12 relative; in tension the
    loss term keeps its dissipative sign (|F_el|).
    """
    s = sp.main_spring()
    h = float(s.F_H) / 100
    for c in (0.2, -0.05):
        L = s.L_R * (1 - c)
        Fe = float(elastic_force(s, L))
        assert float(force(s, L, -1.0)) == pytest.approx(Fe + h * abs(Fe), rel=1e-12)
        assert float(force(s, L, +1.0)) == pytest.approx(Fe - h * abs(Fe), rel=1e-12)


def _flat(L, L_R, theta, F25, F_H, v, n_parallel):
    return sp.force(sp.LeafSpring(L_R, theta, F25, F_H, n_parallel), L, v)


_force_flat = jax.jit(_flat, static_argnums=6)
_grad_force_all = jax.jit(jax.grad(_flat, argnums=(0, 1, 2, 3, 4)), static_argnums=6)


def _fd(fun, x, rel=1e-6):
    h = rel * max(abs(x), 1e-3)
    return (fun(x + h) - fun(x - h)) / (2 * h)


@pytest.mark.parametrize("name", SPRINGS)
@pytest.mark.parametrize("comp", [-0.03, 0.1, 0.25, 0.4])
@pytest.mark.parametrize("v", [0.0, -2e-3])
def test_grad_matches_finite_differences(name, comp, v):
    """jax.grad of force wrt (L, L_R, theta, F25, F_H) against central differences, 1e-6 rel.

    Step 1e-6 x value: truncation ~h^2 F'''/F' ~ 1e-12, round-off ~eps F/(h F') ~ 1e-10, so the
    tolerance 1e-6 is loose. v = -2e-3 m/s (2 v_eps) makes the F_H and tanh paths non-trivial.
    Covers tension (-3 %), the calibration point (whose own solve enters k) and 40 %.
    """
    s = SPRINGS[name]()
    args = [jnp.asarray(a, dtype=jnp.float64) for a in (float(s.L_R) * (1 - comp), s.L_R, s.theta, s.F25, s.F_H)]
    g = _grad_force_all(*args, v, s.n_parallel)
    for i, gi in enumerate(g):
        def fi(x, i=i):
            a = list(args)
            a[i] = jnp.asarray(x, dtype=jnp.float64)
            return float(_force_flat(*a, v, s.n_parallel))
        fd = _fd(fi, float(args[i]))
        # abs=1e-9: d/dF_H is exactly 0 at v = 0 (tanh(0) = 0), in both.
        assert float(gi) == pytest.approx(fd, rel=1e-6, abs=1e-9), (i, float(gi), fd)


def test_energy_and_stiffness_grads_match_finite_differences():
    """Reverse-mode grads of energy and stiffness wrt (L_R, theta) against central differences.

    Stiffness needs second derivatives of the inverse solve (custom_jvp differentiated again);
    same step/tolerance argument as the force test (1e-6 relative).
    """
    s = sp.main_spring()
    L = 0.8 * s.L_R
    for fun in (sp.energy, sp.stiffness):
        g = jax.grad(lambda LR, th: fun(s.replace(L_R=LR, theta=th), L), argnums=(0, 1))(s.L_R, s.theta)
        fd_LR = _fd(lambda x: float(fun(s.replace(L_R=jnp.asarray(x)), L)), float(s.L_R))
        fd_th = _fd(lambda x: float(fun(s.replace(theta=jnp.asarray(x)), L)), float(s.theta))
        assert float(g[0]) == pytest.approx(fd_LR, rel=1e-6)
        assert float(g[1]) == pytest.approx(fd_th, rel=1e-6)


@pytest.mark.parametrize("name", SPRINGS)
def test_finite_near_and_beyond_straight_limit(name):
    """Force, energy, stiffness and grads stay finite up to, at and beyond the straight strip.

    At the guard L_hi = L(PHI_MIN) the continuation must join C1. With d = 1e-9 m,
    F(L_hi + d) = F(L_hi - d) - 2 d K(L_hi) up to K' d^2 (~1e-9 of F: K' ~ K / (S - L_hi) with
    S - L_hi ~ 1e-4 m), so 1e-8 relative; K(L_hi - d) differs from K(L_hi) by K' d ~ 2e-5 of K,
    so 1e-4 relative; beyond L_hi the stiffness is constant (1e-12).
    """
    s = SPRINGS[name]()
    S = float(sp.arc_length(s))
    L_hi = S * float(sp._sinc(jnp.asarray(0.5 * sp.PHI_MIN)))
    Ls = jnp.asarray([L_hi - 1e-6, L_hi, S, 1.05 * S, -0.01 * S])
    for fun in (force, energy, stiffness):
        assert np.all(np.isfinite(np.asarray(fun(s, Ls))))
    g = jax.jit(jax.vmap(_grad_force_all, (0, None, None, None, None, None, None)), static_argnums=6)(
        Ls, s.L_R, s.theta, s.F25, s.F_H, -1e-3, s.n_parallel
    )
    assert all(np.all(np.isfinite(np.asarray(gi))) for gi in g)
    assert not bool(sp.in_range(s, S)) and bool(sp.in_range(s, L_hi - 1e-6))
    d = 1e-9
    K = float(stiffness(s, L_hi))
    a, b = float(force(s, L_hi - d)), float(force(s, L_hi + d))
    assert b == pytest.approx(a - 2 * d * K, rel=1e-8)
    assert float(stiffness(s, L_hi - d)) == pytest.approx(K, rel=1e-4)
    assert float(stiffness(s, L_hi + d)) == pytest.approx(K, rel=1e-12)
    assert float(stiffness(s, 1.05 * S)) == pytest.approx(K, rel=1e-12)
    # Tension is stiffer the closer to straight (the force diverges like (S - L)^-1/2 there).
    assert float(force(s, L_hi)) < float(force(s, s.L_R * (1 - 0.5 * _straight_comp(s)))) < 0


def test_float32():
    """float32 springs stay float32 and finite; F25 to 1e-5 relative (float32 eps 1.2e-7 times
    the conditioning of the chord solve, ~10), stiffness within 1e-3 of float64."""
    s32, s64 = sp.main_spring(jnp.float32), sp.main_spring(jnp.float64)
    L = s32.L_R * jnp.asarray([0.75, 1.0, 1.1, 1.2], dtype=jnp.float32)
    F = force(s32, L, jnp.float32(-0.01))
    assert F.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(F)))
    assert float(force(s32, 0.75 * s32.L_R)) == pytest.approx(2200.0, rel=1e-5)
    g = jax.jit(jax.grad(lambda th: sp.force(s32.replace(theta=th), L[0])))(s32.theta)
    assert g.dtype == jnp.float32 and np.isfinite(float(g))
    c = jnp.asarray([0.0, 0.1, 0.3])
    np.testing.assert_allclose(
        np.asarray(stiffness(s32, s32.L_R * (1 - c.astype(jnp.float32)))),
        np.asarray(stiffness(s64, s64.L_R * (1 - c))),
        rtol=1e-3,
    )


def test_vmap_over_lengths_and_designs_equals_single_calls():
    """vmap over a batch of lengths and of spring designs equals a Python loop, 1e-12 relative
    (same float64 operations, only batched)."""
    s = sp.main_spring()
    L = s.L_R * jnp.asarray([0.7, 0.8, 0.95, 1.05])
    v = jnp.asarray([-0.1, 0.0, 0.05, 0.2])
    batched = jax.jit(jax.vmap(sp.force, (None, 0, 0)))(s, L, v)
    single = jnp.stack([force(s, Li, vi) for Li, vi in zip(L, v)])
    np.testing.assert_allclose(batched, single, rtol=1e-12)
    designs = sp.LeafSpring(
        L_R=jnp.asarray([0.18, 0.195, 0.21]),
        theta=jnp.asarray([1.6, 1.885, 2.2]),
        F25=jnp.asarray([500.0, 550.0, 600.0]),
        F_H=jnp.asarray([0.0, 1.02, 2.0]),
        n_parallel=4,
    )
    Lb = 0.8 * designs.L_R
    batched = jax.jit(jax.vmap(sp.stiffness))(designs, Lb)
    single = [
        float(stiffness(jax.tree_util.tree_map(lambda x: x[i], designs), Lb[i])) for i in range(3)
    ]
    np.testing.assert_allclose(batched, single, rtol=1e-12)
    assert np.all(np.asarray(sp.params_ok(designs)))


def test_no_retrace_for_new_design_values():
    """A jitted force traces once: new parameter values are data, not compile-time constants."""
    traces = []

    @jax.jit
    def f(s, L):
        traces.append(1)
        return sp.force(s, L)

    s = sp.main_spring()
    f(s, 0.19)
    f(s.replace(theta=jnp.asarray(1.7), F25=jnp.asarray(600.0)), 0.18)
    assert len(traces) == 1


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(L_R=-0.1), "L_R"),
        (dict(L_R=0.0), "L_R"),
        (dict(L_R=float("nan")), "L_R"),
        (dict(theta=0.0), "theta"),
        (dict(theta=0.05), "theta"),
        (dict(theta=2 * math.pi), "theta"),
        (dict(F25=0.0), "F25"),
        (dict(F_H=-0.5), "F_H"),
        (dict(F_H=100.0), "F_H"),
        (dict(n_parallel=0), "n_parallel"),
        (dict(n_parallel=2.0), "n_parallel"),
        (dict(F25=np.array([550.0, -1.0])), "F25[1]"),
    ],
)
def test_bad_parameters_raise(kw, name):
    """Each bad value raises ValueError naming the parameter (and index), with unit and range."""
    base = dict(L_R=0.195, theta=1.885, F25=550.0, F_H=1.02, n_parallel=4)
    with pytest.raises(ValueError, match=r"out of range") as e:
        sp.leaf_spring(**{**base, **kw})
    assert str(e.value).startswith(name)
    with pytest.raises(ValueError, match=name.split("[")[0]):
        sp.validate_spring(**kw)
    bad = sp.LeafSpring(**{k: jnp.asarray(v) for k, v in {**base, **kw}.items() if k != "n_parallel"})
    if name != "n_parallel":
        assert not np.all(np.asarray(sp.params_ok(bad)))


def test_validate_rejects_unknown_name():
    """A misspelt parameter is an error, not silently ignored."""
    with pytest.raises(ValueError, match="Lr"):
        sp.validate_spring(Lr=0.2)


def test_plot_writes_png(tmp_path):
    """plot_force_compression writes a non-empty PNG (checked by its 8-byte signature)."""
    from skippy_jax.app import plots

    out = plots.plot_force_compression(tmp_path / "springs.png")
    data = open(out, "rb").read()
    assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
