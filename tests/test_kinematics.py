"""Tests of skippy_jax.skippy.kinematics: the JAX ports of hopper6gq and R3Pkin (thesis App. B).

References are independent of the code under test: numpy law-of-cosines solutions, central
finite differences in float64, the end-stop geometry of Sec. 7.1.3 and the Baumgarte formula.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.skippy import kinematics as K

P = skippy_jax.load("models/skippy2d.toml")
KINE = P.kine
IND = list(K.INDEPENDENT)
LO, HI = (float(x) for x in K.q10_valid_range(KINE))

# one compiled function per shape, reused by every test
gq_jit = jax.jit(K.hopper_gq_checked)
gq_vmap_q = jax.jit(jax.vmap(K.hopper_gq_checked, in_axes=(0, 0, None, None)))
gq_vmap_k = jax.jit(jax.vmap(K.hopper_gq_checked, in_axes=(None, None, 0, None)))


def full_q(y):
    """10-vector with the independent entries (thesis q1, q2, q4, q5, q10) set from y (5,)."""
    return jnp.zeros(10).at[jnp.array(IND)].set(jnp.asarray(y, float))


def q_of_y(y, rtoe):
    return gq_jit(full_q(y), jnp.zeros(10), KINE, rtoe)[0]


def random_y(rng, n):
    y = rng.uniform(-0.5, 0.5, size=(n, 5))
    y[:, 4] = rng.uniform(LO + 0.01, HI - 0.01, size=n)
    return y


# --------------------------------------------------------------------------------------------
# (g) R3Pkin against numpy law-of-cosines solutions
# --------------------------------------------------------------------------------------------


def _np_triangle_from_sides(a, b, c):
    A = np.arccos((b * b + c * c - a * a) / (2 * b * c))
    B = np.arccos((a * a + c * c - b * b) / (2 * a * c))
    return np.array([A, B, np.pi - A - B])


@pytest.mark.parametrize("A", [0.3, 1.2, 2.0, 3.0, -0.7, -2.5])
def test_r3pkin_angle_values_and_derivatives(A):
    """Case 1 (A -> a, B, C) against numpy: a by the law of cosines, B and C by the law of
    cosines with the sign of sin A (R3Pkin's doc), to 1e-14 (a few ulps of values ~1);
    G = d(aBC)/dA and g = d^2(aBC)/dt^2 along A(t) = A0 + Ad t (so Add = 0 and aBCdd = g) by
    central differences, h = 1e-5: truncation h^2 f'''/6 ~ 1e-11, round-off eps/h^2 ~ 1e-6 for the
    second difference, so 1e-8 (G) and 1e-5 relative (g)."""
    b, c, Ad = 0.0536, 0.1353, 1.7
    (aBC, G, g) = K.r3pkin_angle(A, b, c, Ad)
    a = np.sqrt(b * b + c * c - 2 * b * c * np.cos(A))
    ref = _np_triangle_from_sides(a, b, c)
    ref[1:] *= np.sign(np.sin(A))
    np.testing.assert_allclose(np.asarray(aBC), [a, ref[1], ref[2]], rtol=0, atol=1e-14)

    f = lambda x: np.asarray(K.r3pkin_angle(x, b, c, 0.0)[0])  # noqa: E731
    h = 1e-5
    np.testing.assert_allclose(np.asarray(G), (f(A + h) - f(A - h)) / (2 * h), rtol=0, atol=1e-8)
    hh = 1e-4
    fd2 = (f(A + Ad * hh) - 2 * f(A) + f(A - Ad * hh)) / hh**2
    np.testing.assert_allclose(np.asarray(g), fd2, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("a", [0.33, 0.40, 0.47, 0.52])
def test_r3pkin_side_values_and_derivatives(a):
    """Case 2 (a -> A, B, C) against numpy's law of cosines (1e-14: ulps of acos away from its
    ends); G = dABC/da by central differences (h = 1e-7 m, truncation ~h^2 f''' ~ 1e-10, round-off
    eps/h ~ 1e-9: tolerance 1e-7 rad/m on entries of order 10) and g = ABCdd along a(t) = a0 + ad t
    by a second difference (h = 1e-5 s: tolerance 1e-5 relative)."""
    b, c, ad = 0.1049977, 0.4275512, -0.3
    ABC, G, g = K.r3pkin_side(a, b, c, ad)
    np.testing.assert_allclose(np.asarray(ABC), _np_triangle_from_sides(a, b, c), rtol=0, atol=1e-14)
    f = lambda x: np.asarray(K.r3pkin_side(x, b, c, 0.0)[0])  # noqa: E731
    h = 1e-7
    np.testing.assert_allclose(np.asarray(G), (f(a + h) - f(a - h)) / (2 * h), rtol=0, atol=1e-7)
    hh = 1e-5
    fd2 = (f(a + ad * hh) - 2 * f(a) + f(a - ad * hh)) / hh**2
    np.testing.assert_allclose(np.asarray(g), fd2, rtol=1e-5, atol=1e-4)


# --------------------------------------------------------------------------------------------
# (a) the hip angle at the end stops
# --------------------------------------------------------------------------------------------


def test_hip_angle_at_fold_and_stretch_stops():
    """Fold stop: with App. B's definition bar4_Bmax = A3 + pi/2 the fold is exactly q10 = 0 (the
    new model's zero position closes the loops) and the hip angle q67 = 0 (both to 1e-12, round-off
    of the triangle solutions). With Table 7.3's rounded bar4_Bmax = 1.9407 (4.5e-5 rad above
    A3 + pi/2) the inverse q10_from_B must still reproduce B = pi/2 - q7 to 1e-12 and q67 moves by
    the 4-bar's gear ratio (~1.6) times the rounding: |q67| < 1e-4. Stretch stop: the lever turned
    90 degrees (q7 + pi/2, B = A3) gives q67 = pi to 1e-3 rad (Sec. 7.1.3: 'the lever needs to turn
    only 90 degrees to make the leg turn 180 degrees'; the mechanism gives pi + 1.3e-4)."""
    exact = KINE.replace(bar4_Bmax=KINE.a3 + jnp.pi / 2, bar4_Bmin=KINE.a3)
    lim = K.hip_limits(exact)
    assert abs(float(lim.q10_fold)) < 1e-12
    assert abs(float(lim.q67_fold)) < 1e-12
    assert abs(float(lim.q67_stretch) - np.pi) < 1e-3
    z = jnp.zeros(10)
    q_f = gq_jit(z.at[9].set(lim.q10_fold), z, exact, 0.0)[0]
    q_s = gq_jit(z.at[9].set(lim.q10_stretch), z, exact, 0.0)[0]
    np.testing.assert_allclose(float(q_s[6] - q_f[6]), np.pi / 2, atol=1e-12)  # lever turned 90 deg

    table = K.hip_limits(KINE)
    for q10, B in ((table.q10_fold, KINE.bar4_Bmax), (table.q10_stretch, KINE.bar4_Bmin)):
        qn = gq_jit(z.at[9].set(q10), z, KINE, 0.0)[0]
        np.testing.assert_allclose(float(jnp.pi / 2 - qn[6]), float(B), atol=1e-12)
    assert abs(float(table.q67_fold)) < 1e-4
    assert abs(float(table.q67_stretch) - np.pi) < 1e-3
    assert 0.14 < float(table.q10_stretch) < 0.145


def test_q10_at_hip_inverts_hip_angle():
    """q10_at_hip (fixed-iteration Newton) against the forward hip angle: 1e-12 rad (Newton's
    quadratic convergence reaches round-off), and q67 increases monotonically with q10."""
    targets = jnp.array([0.05, 0.5, 1.0, np.pi / 2, 2.5, 3.1])
    q10 = jax.jit(jax.vmap(K.q10_at_hip, in_axes=(0, None)))(targets, KINE)
    back = jax.vmap(K.hip_angle, in_axes=(0, None))(q10, KINE)
    np.testing.assert_allclose(np.asarray(back), np.asarray(targets), atol=1e-12)
    assert np.all(np.diff(np.asarray(q10)) > 0)


# --------------------------------------------------------------------------------------------
# (b) G against finite differences of the position solution
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("rtoe", [0.0, 0.03])
def test_G_is_jacobian_of_position_solution(rtoe):
    """G (10x5) against the central-difference Jacobian of q(y) (y = q[[0,1,3,4,9]]) at 4 random
    configurations, float64, h = 1e-6: truncation h^2 q'''/6 (q''' up to ~1e4 per m^3 near the
    ends of the range) ~ 2e-9, round-off eps |q| / h ~ 1e-10, so 1e-7 on entries up to ~12.
    The rolling row 3 (-rtoe) is exercised with rtoe = 0.03 m."""
    rng = np.random.default_rng(1)
    for y in random_y(rng, 4):
        G = np.asarray(gq_jit(full_q(y), jnp.zeros(10), KINE, rtoe)[2])
        fd = np.zeros((10, 5))
        h = 1e-6
        for j in range(5):
            e = np.zeros(5)
            e[j] = h
            fd[:, j] = (np.asarray(q_of_y(y + e, rtoe)) - np.asarray(q_of_y(y - e, rtoe))) / (2 * h)
        np.testing.assert_allclose(G, fd, rtol=0, atol=1e-7)


# --------------------------------------------------------------------------------------------
# (c) g: the velocity-product terms
# --------------------------------------------------------------------------------------------


def test_g_is_velocity_product_term():
    """With consistent inputs (qo = qn, qdo = qdn: Baumgarte terms exactly 0) gs equals
    d/dt (G(q(t)) yd) along y(t) = y0 + yd t (so ydd = 0 and qdd = g), computed by central
    differences of G yd (h = 1e-6 s: truncation ~h^2 ~ 1e-12 x third derivatives ~1e5, round-off
    eps |G yd| / h ~ 1e-9), and also by a second difference of q(y(t)) (h = 1e-4 s: round-off
    eps |q| / h^2 ~ 1e-8); tolerance 1e-6 relative + 1e-6 absolute (g up to ~1e2)."""
    rng = np.random.default_rng(2)
    for y in random_y(rng, 4):
        yd = rng.uniform(-1.0, 1.0, size=5)
        yd[4] = rng.uniform(-0.3, 0.3)  # m/s, nut speed
        qo = full_q(y)
        qdo = full_q(yd)
        qn, qdn, G, _, _ = gq_jit(qo, qdo, KINE, 0.0)
        qn2, qdn2, G2, gs, _ = gq_jit(qn, qdn, KINE, 0.0)
        np.testing.assert_array_equal(np.asarray(qn2), np.asarray(qn))  # consistent: Baumgarte = 0
        h = 1e-6
        Gp = np.asarray(gq_jit(full_q(y + h * yd), qdo, KINE, 0.0)[2])
        Gm = np.asarray(gq_jit(full_q(y - h * yd), qdo, KINE, 0.0)[2])
        fd = (Gp @ yd - Gm @ yd) / (2 * h)
        np.testing.assert_allclose(np.asarray(gs), fd, rtol=1e-6, atol=1e-6)
        hh = 1e-4
        fd2 = (np.asarray(q_of_y(y + hh * yd, 0.0)) - 2 * np.asarray(qn)
               + np.asarray(q_of_y(y - hh * yd, 0.0))) / hh**2
        np.testing.assert_allclose(np.asarray(gs), fd2, rtol=1e-5, atol=1e-5)
        # qdn = G yd, the velocity solution
        np.testing.assert_allclose(np.asarray(qdn), np.asarray(G) @ yd, rtol=0, atol=1e-13)


def _g_and_fd(y, yd, h, rtoe):
    """One state: g of a consistent call, the central difference of G(q(t)) y' and the
    consistency residuals (max |qn2 - qn|, max |qdn2 - qdn|) of feeding the solution back."""
    qn, qdn, _, _, _ = K.hopper_gq_checked(full_q(y), full_q(yd), KINE, rtoe)
    qn2, qdn2, _, g, _ = K.hopper_gq_checked(qn, qdn, KINE, rtoe)
    Gp = K.hopper_gq_checked(full_q(y + h * yd), full_q(yd), KINE, rtoe)[2]
    Gm = K.hopper_gq_checked(full_q(y - h * yd), full_q(yd), KINE, rtoe)[2]
    fd = (Gp @ yd - Gm @ yd) / (2.0 * h)
    return g, fd, jnp.max(jnp.abs(qn2 - qn)), jnp.max(jnp.abs(qdn2 - qdn))


_g_and_fd_vmap = jax.jit(jax.vmap(_g_and_fd, in_axes=(0, 0, None, None)))


def test_g_matches_time_derivative_of_G_yd_at_20_states():
    """g (velocity-product terms, no Baumgarte part) against a central difference in time of
    G(q(t)) y' along the constrained motion, at 20 random consistent states, to 1e-7 relative.

    States: q10 uniform in the valid range less 5 mm at each end (the loops close; G varies on a
    length scale >= ~5 mm there), q1, q2, q4, q5 uniform in +-0.5, their rates uniform in +-1, nut
    speed 0.2..0.4 m/s either sign, rtoe = 0.03 m (the rolling row). Consistency: the independents
    go through hopper_gq_checked once and (qn, qdn) are fed back; the second call's qn, qdn equal
    its inputs to a few ulps (asserted), so its Baumgarte terms (qdn - qdo) 2/Tstab + (qn - qo)/Tstab^2
    are 0 to round-off and its gs is the pure g. Reference: q(t +- h) = the position solution at
    y +- h y' (y' held, ydd = 0, so qdd = g) and fd = (G(q(t+h)) y' - G(q(t-h)) y') / 2h.

    h = 1e-6 s: truncation h^2/6 d^3(G y')/dt^3 ~ h^2 (v/l)^2 / 6 relative (v <= 0.4 m/s, l >= 5 mm:
    <= 1e-9); round-off eps_G |G y'| / h relative to |g| ~ |G y'| v / l, eps_G ~ 1e-14 (acos,
    divisions) gives ~ 1e-14 l / (h v) <= 5e-9. Measured worst 2.6e-9 over 5 seeds (and a clean h^2
    law from h = 1e-4, error 1e-5, to h = 3e-6): tolerance 1e-7 of each state's largest |g|
    (relative to the state's scale, not entry by entry: g6..g9 cross zero along q10)."""
    rng = np.random.default_rng(7)
    n, h, rtoe = 20, 1e-6, 0.03
    y = rng.uniform(-0.5, 0.5, size=(n, 5))
    y[:, 4] = rng.uniform(LO + 0.005, HI - 0.005, size=n)
    yd = rng.uniform(-1.0, 1.0, size=(n, 5))
    yd[:, 4] = rng.choice([-1.0, 1.0], size=n) * rng.uniform(0.2, 0.4, size=n)  # m/s, nut speed
    g, fd, dq, dqd = (np.asarray(x) for x in _g_and_fd_vmap(jnp.asarray(y), jnp.asarray(yd), h, rtoe))
    # consistent: the second call reproduces its inputs (exactly with XLA's optimised CPU code; to
    # a few ulps at -O0, tests/conftest.py: |dq| 1.2e-15, |dqd| 1.3e-14 measured), so its Baumgarte
    # terms (qdn - qdo) 2/Tstab + (qn - qo)/Tstab^2 stay a tenth of the tolerance below or less
    scale = np.abs(g).max(axis=1)
    baum = (np.abs(dqd) * 2 / K.TSTAB + np.abs(dq) / K.TSTAB**2).max(axis=-1)
    assert np.all(baum < 1e-8 * scale), (baum.max(), scale.min())
    assert np.all(scale > 1e-3)  # nut speeds >= 0.2 m/s: g is not trivially zero
    rel = np.abs(fd - g).max(axis=1) / scale
    assert rel.max() < 1e-7, f"worst |g - fd| / max|g| = {rel.max():.3g} at state {rel.argmax()}"


# --------------------------------------------------------------------------------------------
# (d) Baumgarte terms
# --------------------------------------------------------------------------------------------


def test_baumgarte_terms():
    """With perturbed dependent entries of qo, qdo: gs - g = (qdn - qdo) 2/Tstab + (qn - qo)/Tstab^2
    (Tstab = 0.02 s), g from the consistent call; exact formula, so only round-off: 1e-9 absolute on
    terms up to ~(1 rad)/Tstab^2 = 2500 (eps 2.2e-16 x 2500 x a few operations)."""
    rng = np.random.default_rng(3)
    y = random_y(rng, 1)[0]
    yd = rng.uniform(-1, 1, size=5)
    qo = np.asarray(full_q(y)) + rng.normal(0, 0.1, 10) * np.isin(np.arange(10), IND, invert=True)
    qdo = np.asarray(full_q(yd)) + rng.normal(0, 0.5, 10) * np.isin(np.arange(10), IND, invert=True)
    qn, qdn, G, gs, _ = gq_jit(jnp.asarray(qo), jnp.asarray(qdo), KINE, 0.0)
    g = gq_jit(qn, qdn, KINE, 0.0)[3]
    expect = (np.asarray(qdn) - qdo) * 2 / K.TSTAB + (np.asarray(qn) - qo) / K.TSTAB**2
    np.testing.assert_allclose(np.asarray(gs) - np.asarray(g), expect, rtol=0, atol=1e-9)
    # the perturbation does not change the solution (only independent entries are read)
    qn0 = gq_jit(full_q(y), full_q(yd), KINE, 0.0)[0]
    np.testing.assert_array_equal(np.asarray(qn), np.asarray(qn0))


# --------------------------------------------------------------------------------------------
# (e) invalid q10
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("q10", [0.2, HI + 1e-6, -0.056, -0.1])
def test_out_of_range_q10_raises_and_flags(q10):
    """Eager call: ValueError naming 'q10', the value in m and the range. Jitted call: valid is
    False and every output, and the gradient w.r.t. q10, is finite (no silent NaN). q10 = -0.056 m
    closes the rocker/screw triangle (lower limit -0.0599 m) but not the hip 4-bar."""
    q = jnp.zeros(10).at[9].set(q10)
    with pytest.raises(ValueError, match="q10") as err:
        K.hopper_gq(q, jnp.zeros(10), KINE)
    assert " m " in str(err.value) and f"{LO:.6g}" in str(err.value)
    out = gq_jit(q, jnp.ones(10), KINE, 0.0)
    assert not bool(out[4])
    for x in out[:4]:
        assert np.all(np.isfinite(np.asarray(x)))
    grad = jax.grad(lambda x: jnp.sum(gq_jit(q.at[9].set(x), jnp.ones(10), KINE, 0.0)[3]))(q10)
    assert np.isfinite(float(grad))
    # under jit hopper_gq itself does not raise (the flag is hopper_gq_checked's job)
    jax.jit(K.hopper_gq)(q, jnp.zeros(10), KINE)


def test_valid_range_matches_direct_triangle_checks():
    """The closed-form range (q10_valid_range) against the direct triangle checks of the flag,
    1e-9 m either side of each end; the lower end is the 4-bar's (above the triangle's
    d56 - d05 - d06), the upper the triangle's d56 - |d05 - d06|."""
    x = jnp.array([LO - 1e-9, LO + 1e-9, HI - 1e-9, HI + 1e-9])
    np.testing.assert_array_equal(np.asarray(K.q10_is_valid(x, KINE)), [False, True, True, False])
    assert LO > float(KINE.d56 - KINE.d05 - KINE.d06)
    np.testing.assert_allclose(HI, float(KINE.d56 - abs(KINE.d05 - KINE.d06)), atol=1e-15)
    K.check_q10(jnp.linspace(LO + 1e-6, HI - 1e-6, 7), KINE)  # no error
    with pytest.raises(ValueError, match=r"q10 = .* at index \(3,\)"):
        K.check_q10(jnp.array([0.0, 0.01, 0.02, 0.3]), KINE)


# --------------------------------------------------------------------------------------------
# (f) vmap, jit, grad
# --------------------------------------------------------------------------------------------


def test_vmap_over_q_equals_single_calls():
    """vmap over 16 q10 values (and random q4, q5, velocities) against 16 single jitted calls:
    identical up to 1e-13 (same operations, batched; XLA may reorder a few)."""
    rng = np.random.default_rng(4)
    ys = random_y(rng, 16)
    yds = rng.uniform(-1, 1, size=(16, 5))
    qs = jax.vmap(full_q)(ys)
    qds = jax.vmap(full_q)(yds)
    batch = gq_vmap_q(qs, qds, KINE, 0.0)
    for i in range(16):
        single = gq_jit(qs[i], qds[i], KINE, 0.0)
        for b, s in zip(batch[:4], single[:4]):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-13, atol=1e-13)
        assert bool(batch[4][i]) and bool(single[4])


def test_vmap_over_kine_and_no_retrace():
    """vmap over 4 designs (P6 and P5 moved by a few mm: the kine pytree batched) equals single
    calls with each design (1e-13); a second call with new values does not retrace."""
    traces = []

    def f(q, qd, k):
        traces.append(1)
        return K.hopper_gq_checked(q, qd, k, 0.0)

    fj = jax.jit(f)
    designs = [KINE.replace(p6x=KINE.p6x + dx, p5y=KINE.p5y + dy)
               for dx, dy in ((0.0, 0.0), (0.003, 0.0), (-0.002, 0.001), (0.001, -0.002))]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *designs)
    q = full_q([0.0, 0.0, 0.2, -0.1, 0.05])
    qd = full_q([0.0, 0.0, 0.3, 0.1, 0.2])
    batch = gq_vmap_k(q, qd, stacked, 0.0)
    for i, k in enumerate(designs):
        single = fj(q, qd, k)
        for b, s in zip(batch[:4], single[:4]):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-13, atol=1e-13)
    assert len(traces) == 1


def test_gradients_match_finite_differences():
    """jax.grad through hopper_gq (reverse mode) against central differences (h = 1e-6, error
    ~h^2 f''' + eps/h ~ 1e-9; tolerance 1e-6 relative): w.r.t. q10 (must equal dq67/dq10 =
    G[5,4] + G[6,4] to 1e-12) and w.r.t. a design parameter (kine.p6x); forward and reverse
    Jacobians of every output w.r.t. q10 agree with each other (1e-12) and with central differences
    (1e-6 relative, 1e-7 of the largest entry: the Baumgarte terms reach ~1e5 per m)."""
    q10 = 0.048
    dq67 = jax.jit(jax.grad(K.hip_angle))(q10, KINE)
    G = gq_jit(jnp.zeros(10).at[9].set(q10), jnp.zeros(10), KINE, 0.0)[2]
    np.testing.assert_allclose(float(dq67), float(G[5, 4] + G[6, 4]), rtol=1e-12)

    @jax.jit
    def hip_of_p6x(x):
        return K.hip_angle(q10, KINE.replace(p6x=x))

    x0 = float(KINE.p6x)
    gd = float(jax.grad(hip_of_p6x)(x0))
    h = 1e-6
    fd = (float(hip_of_p6x(x0 + h)) - float(hip_of_p6x(x0 - h))) / (2 * h)
    np.testing.assert_allclose(gd, fd, rtol=1e-6)

    def outputs(x):
        q = jnp.zeros(10).at[9].set(x).at[3].set(0.1)
        qn, qdn, G, gs, _ = K.hopper_gq_checked(q, jnp.zeros(10).at[9].set(0.2), KINE, 0.0)
        return jnp.concatenate([qn, qdn, G.ravel(), gs])

    x = 0.03
    J_fwd = jax.jit(jax.jacfwd(outputs))(x)
    J_rev = jax.jit(jax.jacrev(outputs))(x)
    f = jax.jit(outputs)
    fd = (np.asarray(f(x + h)) - np.asarray(f(x - h))) / (2 * h)
    np.testing.assert_allclose(np.asarray(J_fwd), np.asarray(J_rev), rtol=1e-12, atol=1e-10)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(np.asarray(J_rev), fd, rtol=1e-6, atol=1e-7 * scale)
