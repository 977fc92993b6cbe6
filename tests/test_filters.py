"""Tests of skippy_jax.signals.filters against independent references.

References: scipy.signal (lsim: exact for a piecewise-linear input; cont2discrete + lfilter;
butter/lfilter), closed forms, central finite differences for the gradients, and a numerical
closed loop of eqs. 4.13-4.18 for the leaning-in-anticipation derivation (eqs. 4.19-4.21).
Float64 throughout (conftest.py).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from skippy_jax.signals import filters as F
from skippy_jax.signals.commands import smooth_step

RNG = np.random.default_rng(0)


def _lsim_first_order(x, dt, T, y0):
    """Exact response of 1/(1 + T s) to the piecewise-linear interpolant of x (scipy.lsim)."""
    sys = scipy.signal.StateSpace([[-1.0 / T]], [[1.0 / T]], [[1.0]], [[0.0]])
    t = np.arange(len(x)) * dt
    _, y, _ = scipy.signal.lsim(sys, x, t, X0=[y0], interp=True)
    return y


def _random_signal(n, scale=1.0):
    # A random walk: rough enough that a wrong discretisation shows, smooth enough to be a command.
    return scale * np.cumsum(RNG.standard_normal(n)) / math.sqrt(n)


# --------------------------------------------------------------------------------------------
# Acausal filter
# --------------------------------------------------------------------------------------------


def test_acausal_filter_is_reverse_time_lowpass():
    """AF(x) reversed = lsim of 1/(1 + Tf s) on x reversed, from rest at the last sample.

    lsim (matrix exponential, linear interpolation) is exact for the piecewise-linear input the
    filter assumes, so they agree to round-off: tolerance 1e-12 on a signal of size ~1.
    The zero-order-hold variant is compared with scipy's cont2discrete('zoh') + lfilter run on
    the reversed signal with the steady-state initial condition, also to round-off.
    """
    dt, Tf, n = 1e-3, 0.182, 800
    x = _random_signal(n)
    y = np.asarray(F.acausal_filter(x, dt, Tf))
    ref = _lsim_first_order(x[::-1], dt, Tf, x[-1])[::-1]
    np.testing.assert_allclose(y, ref, atol=1e-12, rtol=0)

    b, a, _ = scipy.signal.cont2discrete(([1.0], [Tf, 1.0]), dt, method="zoh")
    b, a = np.atleast_1d(np.squeeze(b)), np.atleast_1d(np.squeeze(a))
    # cont2discrete's zoh output is y[k+1] = a y[k] + (1-a) x[k]; lfilter with b = [0, 1-a].
    xr = x[::-1]
    zi = scipy.signal.lfilter_zi(b, a) * xr[0]
    ref_zoh = scipy.signal.lfilter(b, a, xr, zi=zi)[0][::-1]
    y_zoh = np.asarray(F.acausal_filter(x, dt, Tf, hold="zoh"))
    np.testing.assert_allclose(y_zoh, ref_zoh, atol=1e-12, rtol=0)

    # The first-order-hold coefficients are cont2discrete's 'foh' ones.
    bf, af, _ = scipy.signal.cont2discrete(([1.0], [Tf, 1.0]), dt, method="foh")
    a_, b0, b1 = F.low_pass_coefficients(dt, Tf)
    np.testing.assert_allclose(np.squeeze(bf), [b0, b1], rtol=1e-12)
    np.testing.assert_allclose(np.squeeze(af), [1.0, -a_], rtol=1e-12)


def test_acausal_step_response_is_anticipating_exponential():
    """Forward-time AF response to a unit step at t0 is exp((t - t0)/Tf) before t0, 1 after.

    The sampled step is, for a first-order hold, a ramp over [t0 - dt, t0]; its exact response
    at the samples t <= t0 - dt is (Tf/dt)(1 - exp(-dt/Tf)) exp((t - t0 + dt)/Tf) (integrating
    the reverse-time impulse response over the ramp): compared to 1e-12. The ideal step's
    exp((t - t0)/Tf) differs from it by O(dt/Tf): compared to 2 dt/Tf.
    """
    dt, Tf = 1e-3, 0.2
    t = np.arange(0, 2.0, dt)
    k0 = 1000
    t0 = t[k0]
    x = (np.arange(len(t)) >= k0).astype(float)
    y = np.asarray(F.acausal_filter(x, dt, Tf))
    before = t <= t0 - dt + 1e-12
    exact = (Tf / dt) * (-math.expm1(-dt / Tf)) * np.exp((t - t0 + dt) / Tf)
    np.testing.assert_allclose(y[before], exact[before], atol=1e-12, rtol=0)
    np.testing.assert_allclose(y[k0:], 1.0, atol=1e-12)
    assert np.max(np.abs(y[before] - np.exp((t[before] - t0) / Tf))) < 2 * dt / Tf
    # It leads: 1/e of the step reached Tf before the step, nothing happens after.
    k = np.searchsorted(t, t0 - Tf)
    assert abs(y[k] - math.exp(-1.0)) < 2 * dt / Tf


def test_acausal_filter_constant_and_batch():
    """A constant passes unchanged (unit DC gain), trailing axes are independent, and vmap over
    Tf equals separate calls (exact: same arithmetic)."""
    dt = 1e-3
    x = np.stack([_random_signal(300), _random_signal(300)], 1)  # (N, 2)
    np.testing.assert_allclose(F.acausal_filter(np.full(50, 0.7), dt, 0.1), 0.7, atol=1e-14)
    y = F.acausal_filter(x, dt, 0.15)
    np.testing.assert_allclose(y[:, 1], F.acausal_filter(x[:, 1], dt, 0.15), atol=1e-14)
    Tfs = jnp.array([0.1, 0.2, 0.3])
    yv = jax.vmap(lambda T: F.acausal_filter(x[:, 0], dt, T))(Tfs)
    for i, T in enumerate(Tfs):
        np.testing.assert_allclose(yv[i], F.acausal_filter(x[:, 0], dt, T), atol=1e-14)
    # Per-column time constants broadcast over the trailing axis.
    y2 = F.acausal_filter(x, dt, jnp.array([0.1, 0.3]))
    np.testing.assert_allclose(y2[:, 1], F.acausal_filter(x[:, 1], dt, 0.3), atol=1e-14)


def _central_fd(f, p, h):
    return (f(p + h) - f(p - h)) / (2 * h)


def test_acausal_filter_gradient_wrt_Tf_matches_finite_differences():
    """d/dTf of a weighted sum of AF(x) by jax.grad vs a central difference with h = 1e-6 s.

    The central difference's truncation error is ~h^2 |f'''| ~ 1e-12 relative and its round-off
    ~eps/h ~ 1e-10: a relative tolerance of 1e-7 leaves a wide margin.
    """
    dt = 1e-3
    x = _random_signal(500)
    w = RNG.standard_normal(500)

    def f(Tf):
        return jnp.sum(w * F.acausal_filter(x, dt, Tf))

    for Tf in (0.05, 0.182, 0.4):
        g = jax.grad(f)(Tf)
        fd = _central_fd(f, Tf, 1e-6)
        np.testing.assert_allclose(g, fd, rtol=1e-7)
    # Forward mode agrees with reverse mode.
    _, jv = jax.jvp(f, (0.182,), (1.0,))
    np.testing.assert_allclose(jv, jax.grad(f)(0.182), rtol=1e-12)


# --------------------------------------------------------------------------------------------
# Theoretical response
# --------------------------------------------------------------------------------------------


def test_theoretical_response_matches_lsim():
    """q_t = q_c/(1 + s/(-lam4)) vs scipy.signal.lsim of the same transfer function (exact for the
    piecewise-linear input): round-off tolerance 1e-12; also the smooth-step command."""
    dt = 1e-3
    for lam4 in (-20.0, -14.0, -6.0):
        x = _random_signal(700)
        y = np.asarray(F.theoretical_response(x, dt, lam4))
        t = np.arange(len(x)) * dt
        sys = scipy.signal.lti([-lam4], [1.0, -lam4])  # -lam4/(s - lam4)
        # Start at rest at x[0]: the state of (A=lam4, B=-lam4, C=1) is the output.
        ss = scipy.signal.StateSpace([[lam4]], [[-lam4]], [[1.0]], [[0.0]])
        _, ref, _ = scipy.signal.lsim(ss, x, t, X0=[x[0]], interp=True)
        np.testing.assert_allclose(y, ref, atol=1e-12, rtol=0)
        # Same system written as a transfer function: zero initial state, so start x at 0.
        x0 = x - x[0]
        _, ref_tf, _ = scipy.signal.lsim(sys, x0, t, interp=True)
        np.testing.assert_allclose(np.asarray(F.theoretical_response(x0, dt, lam4)), ref_tf,
                                   atol=1e-10, rtol=0)


def test_theoretical_response_gradient_wrt_lam4_matches_finite_differences():
    """d/dlam4 by jax.grad vs central difference, h = 1e-5 1/s (truncation ~1e-10 relative):
    relative tolerance 1e-7."""
    dt = 1e-3
    c = smooth_step(dt, amplitude=1.0, t_step=0.2, rise=0.3, duration=1.0)
    w = np.linspace(0, 1, len(c.q))

    def f(lam4):
        return jnp.sum(w * F.theoretical_response(c.q, dt, lam4))

    for lam4 in (-20.0, -6.0):
        np.testing.assert_allclose(jax.grad(f)(lam4), _central_fd(f, lam4, 1e-5), rtol=1e-7)


# --------------------------------------------------------------------------------------------
# Leaning in anticipation: the closed-loop cancellation (eqs. 4.16-4.21)
# --------------------------------------------------------------------------------------------


def _closed_loop(Y1, Tc, lams):
    """State space of the plant of Fig. 4.1 (dq_a = Y1 L + Y2 ddL, input dddL) closed by the control
    law 4.16 with gains 4.17-4.18; states (L, dL, ddL, q_a), input u, output q_a."""
    l1, l2, l3, l4 = lams
    a0 = l1 * l2 * l3 * l4
    a1 = -(l1 * l2 * l3 + l1 * l2 * l4 + l1 * l3 * l4 + l2 * l3 * l4)
    a2 = l1 * l2 + l1 * l3 + l1 * l4 + l2 * l3 + l2 * l4 + l3 * l4
    a3 = -(l1 + l2 + l3 + l4)
    Y2 = -Tc**2 * Y1  # point foot: Y2/Y1 = -Tc^2
    kdd, kd, kL, kq = -a3, -a2 + a0 * Y2 / Y1, -a1, -a0 / Y1
    A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [kL, kd, kdd, kq], [Y1, 0, Y2, 0]], float)
    B = np.array([[0], [0], [-kq], [0]], float)
    C = np.array([[0, 0, 0, 1]], float)
    return scipy.signal.StateSpace(A, B, C, [[0.0]])


CASES = {
    # Sec. 4.5 / 5.2 / 6.1.2: lam1 = lam2 = lam3 = -1/Tc (Tc* = Tc for the linear plant), lam4 = -20.
    "thesis_ch5": dict(Tc=0.182, Y1=1.3, lam23=(-1 / 0.182, -1 / 0.182), lam4=-20.0),
    # Sec. 7.4 (Skippy): lam2 = lam3 = -4.5, lam4 = -6.
    "skippy": dict(Tc=0.25, Y1=-0.7, lam23=(-4.5, -4.5), lam4=-6.0),
    # Distinct lam2 != lam3 exercises feedforward_gains in general.
    "distinct": dict(Tc=0.2, Y1=2.0, lam23=(-3.0, -8.0), lam4=-14.0),
}


def _tracking_error(case, dt, analytic):
    Tc, Y1, (l2, l3), l4 = case["Tc"], case["Y1"], case["lam23"], case["lam4"]
    lams = (-1.0 / Tc, l2, l3, l4)
    sys = _closed_loop(Y1, Tc, lams)
    # Step at 30 Tc: the acausal filter's lead at t = 0, where the loop starts at rest, is
    # exp(-30) ~ 1e-13, far below the discretisation error measured.
    t_step = 30 * Tc
    c = smooth_step(dt, amplitude=1.0, t_step=t_step, rise=0.5, duration=t_step + 2.0)
    a1, a2 = F.feedforward_gains(l2, l3)
    if analytic:
        u = F.leaning_input(c.q, dt, Tc, a1, a2, c.dq, c.ddq)
    else:
        u = F.leaning_input(c.q, dt, Tc, a1, a2)
    _, qa, _ = scipy.signal.lsim(sys, np.asarray(u), c.t, interp=True)
    qt = np.asarray(F.theoretical_response(c.q, dt, l4))
    return np.max(np.abs(qa - qt)), sys, lams


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("analytic", [True, False], ids=["analytic_derivs", "fd_derivs"])
def test_leaning_input_closed_loop_matches_theoretical_response(name, analytic):
    """Closed loop (4.13-4.18, Y2/Y1 = -Tc^2) driven by leaning_input(q_c) tracks q_t (4.21).

    Compares scipy.signal.lsim of the 4-state closed loop (matrix exponential) driven by u from
    eq. 4.19 with theoretical_response(q_c) for a 0.5 s minimum-jerk unit step. The transfer
    function 4.20 cancels exactly to 4.21, so what is left is discretisation error: the acausal
    filter, lsim and the theoretical response are each exact for the piecewise-linear interpolant
    of their sampled input, which differs from the smooth signal by <= dt^2/8 |f''|, and the
    finite-difference derivatives add O(dt^2). Hence the tolerance: the error must be small
    (< 1e-5 of the unit step at dt = 1 ms; measured 2.6e-6 to 5.0e-6) AND fall by 4x when dt
    halves (between 3.8 and 4.2; measured 4.000), which only a pure O(dt^2) discretisation error
    does: a modelling error (wrong gain, imperfect cancellation) would not shrink with dt.
    """
    case = CASES[name]
    e1, sys, lams = _tracking_error(case, 1e-3, analytic)
    e2, _, _ = _tracking_error(case, 5e-4, analytic)
    # The gains 4.17-4.18 place the closed-loop poles where asked (repeated poles are computed
    # with error ~ eps^(1/3), hence 1e-4).
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(sys.A).real), np.sort(lams), atol=1e-4)
    assert e1 < 1e-5, e1
    assert 3.8 < e1 / e2 < 4.2, (e1, e2)


def test_leaning_input_without_anticipation_does_not_track():
    """Negative control: without the acausal filter (Tf -> 0) the same loop's error against q_t is
    O(1) of the step (the right-half-plane zero makes it undershoot), i.e. the tolerance above is
    a real test."""
    case = CASES["thesis_ch5"]
    Tc, (l2, l3), l4 = case["Tc"], case["lam23"], case["lam4"]
    sys = _closed_loop(case["Y1"], Tc, (-1 / Tc, l2, l3, l4))
    dt = 1e-3
    c = smooth_step(dt, 1.0, 3.0, 0.5, 5.0)
    a1, a2 = F.feedforward_gains(l2, l3)
    u = F.leaning_input(c.q, dt, 1e-9, a1, a2, c.dq, c.ddq)
    _, qa, _ = scipy.signal.lsim(sys, np.asarray(u), c.t, interp=True)
    qt = np.asarray(F.theoretical_response(c.q, dt, l4))
    assert np.max(np.abs(qa - qt)) > 0.1


def test_feedforward_gains_closed_forms():
    """alpha1 = 2 Tc*, alpha2 = Tc*^2 for lam2 = lam3 = -1/Tc*; in general the zeros of
    1 + alpha1 s + alpha2 s^2 are lam2 and lam3 (numpy.roots). Tolerances: round-off."""
    Tc = 0.182
    a1, a2 = F.feedforward_gains(-1 / Tc, -1 / Tc)
    np.testing.assert_allclose([a1, a2], [2 * Tc, Tc**2], rtol=1e-14)
    a1, a2 = F.feedforward_gains(-3.0, -8.0)
    np.testing.assert_allclose(np.sort(np.roots([float(a2), float(a1), 1.0])), [-8.0, -3.0],
                               rtol=1e-12)


def test_leaning_input_gradient_wrt_Tf_matches_finite_differences():
    """d/dTf of sum(w u) by jax.grad (through the finite-difference derivatives too) vs a central
    difference (h = 1e-6): relative tolerance 1e-7."""
    dt = 1e-3
    c = smooth_step(dt, 1.0, 1.0, 0.4, 2.0)
    w = np.sin(np.arange(len(c.q)) * 0.01)

    def f(Tf):
        a1, a2 = F.feedforward_gains(-1 / Tf, -1 / Tf)
        return jnp.sum(w * F.leaning_input(c.q, dt, Tf, a1, a2))

    np.testing.assert_allclose(jax.grad(f)(0.182), _central_fd(f, 0.182, 1e-6), rtol=1e-7)


def test_finite_difference_is_second_order():
    """Derivatives of sin(3t) vs the closed form: the max error falls by ~4x when dt halves
    (between 3.5 and 4.5), ends included."""
    errs = []
    for dt in (1e-2, 5e-3):
        t = np.arange(0, 2.0 + dt / 2, dt)
        x = np.sin(3 * t)
        e1 = np.max(np.abs(F.finite_difference(x, dt, 1) - 3 * np.cos(3 * t)))
        e2 = np.max(np.abs(F.finite_difference(x, dt, 2) + 9 * np.sin(3 * t)))
        errs.append((e1, e2))
    assert 3.5 < errs[0][0] / errs[1][0] < 4.5
    assert 3.5 < errs[0][1] / errs[1][1] < 4.5
    with pytest.raises(ValueError, match="too few"):
        F.finite_difference(np.zeros(3), 1e-3, 2)


# --------------------------------------------------------------------------------------------
# Streaming low-pass, Butterworth, velocity estimator
# --------------------------------------------------------------------------------------------


def test_low_pass_streaming_matches_lsim_and_does_not_retrace():
    """The (init, update) low-pass run by lax.scan vs lsim of 1/(1 + T s) (exact for the
    piecewise-linear input): round-off tolerance 1e-12; the 1 rad/s observer setting (T = 1 s
    at 1 kHz) and a faster one, the second through the same compiled function (no retrace)."""
    lp = F.low_pass()
    dt = 1e-3

    @jax.jit
    def run(x, T):
        def step(s, xk):
            return lp.update(s, xk, T, dt)

        _, y = jax.lax.scan(step, lp.init(x[0]), x[1:])
        return jnp.concatenate([x[:1], y])

    x = _random_signal(1500, 3.0)
    for T in (1.0, 0.05):
        y = np.asarray(run(x, T))
        np.testing.assert_allclose(y, _lsim_first_order(x, dt, T, x[0]), atol=1e-12, rtol=0)
    assert run._cache_size() == 1
    # Zero-order hold: cont2discrete('zoh') + lfilter from the steady state.
    lpz = F.low_pass("zoh")
    s = lpz.init(x[0])
    ys = []
    for xk in x[1:40]:
        s, yk = lpz.update(s, xk, 0.05, dt)
        ys.append(float(yk))
    b, a, _ = scipy.signal.cont2discrete(([1.0], [0.05, 1.0]), dt, method="zoh")
    b, a = np.atleast_1d(np.squeeze(b)), np.atleast_1d(np.squeeze(a))
    ref = scipy.signal.lfilter(b, a, x[:40], zi=scipy.signal.lfilter_zi(b, a) * x[0])[0]
    np.testing.assert_allclose(ys, ref[1:], atol=1e-12)
    with pytest.raises(ValueError, match="hold"):
        F.low_pass("linear")


def test_butterworth2_matches_scipy_lfilter():
    """The JAX biquad vs scipy.signal.lfilter with butter(2, 400 rad/s, fs=5 kHz) coefficients,
    from the steady state of the first sample (lfilter_zi): round-off tolerance 1e-12. The -3 dB
    point is at 400 rad/s (freqz; the bilinear transform is pre-warped): to 1e-9 dB-ish."""
    bw = F.butterworth2()
    b, a = scipy.signal.butter(2, 400 / (2 * math.pi), fs=5000.0)
    x = RNG.standard_normal((600, 3))

    def step(s, xk):
        return bw.update(s, xk)

    _, y = jax.lax.scan(step, bw.init(x[0]), x)
    ref = scipy.signal.lfilter(b, a, x, axis=0, zi=scipy.signal.lfilter_zi(b, a)[:, None] * x[0])[0]
    np.testing.assert_allclose(np.asarray(y), ref, atol=1e-12, rtol=0)
    _, h = scipy.signal.freqz(*F.butterworth2_coefficients(), worN=[400 / (2 * math.pi)], fs=5000.0)
    np.testing.assert_allclose(abs(h[0]), 1 / math.sqrt(2), rtol=1e-9)
    with pytest.raises(ValueError, match="cutoff_rad_s"):
        F.butterworth2(20000.0, 5000.0)


def test_velocity_estimator_matches_difference_then_lfilter():
    """Backward difference x fs then Butterworth, vs numpy.diff + scipy lfilter (zero initial
    velocity): round-off tolerance 1e-9 (velocities ~1e2 rad/s). And on a quantised 4096-count
    encoder reading of a 20 rad/s ramp the estimate settles within 1 % of 20 rad/s although raw
    differences jump in 7.7 rad/s steps."""
    fs = 5000.0
    est = F.velocity_estimator(fs)
    t = np.arange(1000) / fs
    x = 50 * np.sin(4 * t) + 0.01 * RNG.standard_normal(len(t))

    _, v = jax.lax.scan(lambda s, xk: est.update(s, xk), est.init(x[0]), x)
    b, a = scipy.signal.butter(2, 400 / (2 * math.pi), fs=fs)
    raw = np.concatenate([[0.0], np.diff(x) * fs])
    np.testing.assert_allclose(np.asarray(v), scipy.signal.lfilter(b, a, raw), atol=1e-9, rtol=0)

    xq = F.quantise(20.0 * t, F.ENX16_COUNTS)
    _, vq = jax.lax.scan(lambda s, xk: est.update(s, xk), est.init(xq[0]), xq)
    assert abs(float(jnp.mean(vq[500:])) - 20.0) < 0.2


# --------------------------------------------------------------------------------------------
# Delay line and quantisation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, 1, 5])
def test_delay_line_delays_by_exactly_n(n):
    """Output k equals input k - n (and the initial value for k < n): exact equality; also under
    vmap over a batch and with a (2,) signal."""
    dl = F.delay_line(n)
    x = RNG.standard_normal((30, 2))
    x0 = np.array([7.0, -7.0])

    _, y = jax.lax.scan(lambda s, xk: dl.update(s, xk), dl.init(x0), x)
    expected = np.concatenate([np.tile(x0, (n, 1)), x[: len(x) - n]])
    np.testing.assert_array_equal(np.asarray(y), expected)

    def run(xs):
        return jax.lax.scan(lambda s, xk: dl.update(s, xk), dl.init(xs[0] * 0), xs)[1]

    batch = RNG.standard_normal((4, 20))
    yb = jax.vmap(run)(batch)
    np.testing.assert_array_equal(np.asarray(yb[:, n:]), batch[:, : 20 - n])


def test_latency_samples_imu():
    """IMU latency 4-5.6 ms at 1 kHz (Sec. 4.4.3) is 4-6 samples."""
    assert F.latency_samples(4e-3, 1000.0) == 4
    assert F.latency_samples(5.6e-3, 1000.0) == 6
    with pytest.raises(ValueError):
        F.delay_line(-1)


@pytest.mark.parametrize("counts", [F.AKSIM2_19BIT, F.AKSIM2_18BIT, F.ENX16_COUNTS])
def test_quantise_values_and_straight_through_gradient(counts):
    """Values are integer multiples of 2 pi/counts within half a count of the input (exact up to
    the float64 spacing of the angles ~1e-15); the gradient is 1 (straight-through), not 0, in
    reverse and forward mode and under vmap."""
    lsb = 2 * math.pi / counts
    x = RNG.uniform(-10, 10, 200)
    q = np.asarray(F.quantise(x, counts))
    np.testing.assert_allclose(q / lsb, np.round(q / lsb), atol=1e-6)
    assert np.max(np.abs(q - x)) <= lsb / 2 * (1 + 1e-9)
    g = jax.grad(lambda v: jnp.sum(F.quantise(v, counts) ** 2))(x)
    np.testing.assert_allclose(g, 2 * q, rtol=1e-12)
    _, jv = jax.jvp(lambda v: F.quantise(v, counts), (x,), (np.ones_like(x),))
    np.testing.assert_array_equal(np.asarray(jv), 1.0)
    gv = jax.vmap(jax.grad(lambda v: F.quantise(v, counts)))(x)
    np.testing.assert_array_equal(np.asarray(gv), 1.0)
    with pytest.raises(ValueError, match="counts_per_turn"):
        F.quantise(x, 0)
