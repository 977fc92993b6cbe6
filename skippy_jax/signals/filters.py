"""Signal filters of the balance controller and its sensors, as pure JAX functions.

What is here (thesis sections in brackets):

* :func:`low_pass`: first-order low-pass ``1/(1 + T s)`` as an ``(init, update)`` pair, exact
  discretisation ``a = exp(-dt/T)``; the observers use it with a 1 rad/s cutoff, ``T = 1 s``
  (Sec. 4.3, eq. 4.35; Sec. 7.3).
* :func:`acausal_filter`: the same low-pass run backwards in time over a whole sampled signal,
  the "AF" of leaning in anticipation (Sec. 4.1, eq. 4.19).
* :func:`feedforward_gains`, :func:`leaning_input`: the controller input
  ``u = q_f + alpha1 dq_f + alpha2 ddq_f`` (eq. 4.19).
* :func:`theoretical_response`: ``q_t = q_c / (1 + s/(-lambda4))`` (eqs. 4.21, 5.2, 6.6).
* :func:`butterworth2`: the 2nd-order digital Butterworth low-pass (400 rad/s at 5 kHz) of the
  motor-velocity estimate (Sec. 4.4.3), and :func:`velocity_estimator`, the numerical
  differentiation of the encoder followed by it.
* :func:`delay_line`: a latency of ``n`` samples (the IMU's 4-5.6 ms, Sec. 4.4.3).
* :func:`quantise`: encoder quantisation with a straight-through gradient.

Conventions
-----------
Filters, like the controllers and observers of the package, are ``(init, update)`` pairs of pure
functions built by a factory (optax style). ``init(x0) -> state`` and
``update(state, x, *params) -> (state, y)``: the carry comes first and the output second, so an
``update`` drops straight into :func:`jax.lax.scan`. Design parameters (time constants, poles)
are arguments of ``update`` (traced: ``grad`` and ``vmap`` flow into them); options (sample
rates, orders, lengths) are arguments of the factory (static Python values).

Signals sampled over a whole run have time on axis 0: ``x: (N, ...)``; the filter acts
elementwise on the trailing axes. A signal keeps its own unit through a low-pass (rad in, rad
out; m for Skippy's q10).

Discretisation
--------------
The first-order filters are discretised exactly for a *first-order-hold* input (the sampled
signal joined by straight lines), not only for a zero-order hold: with ``h = dt/T``,
``a = exp(-h)`` and

    y[k+1] = a y[k] + b0 x[k+1] + b1 x[k],   b0 = 1 - (1-a)/h,   b1 = (1-a)/h - a

(``b0 + b1 = 1 - a``: unit DC gain). This is what ``scipy.signal.lsim`` computes for a
piecewise-linear input, so the tests compare against it to round-off, and the error against the
continuous filter of a smooth signal is O(dt^2) instead of the O(dt) of a zero-order hold.
``hold="zoh"`` gives ``y[k+1] = a y[k] + (1-a) x[k]`` where a causal, one-sample-late update is
wanted.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal

Array = jax.Array
ArrayLike = Any

__all__ = [
    "Filter",
    "LowPassState",
    "BiquadState",
    "VelocityEstimatorState",
    "DelayState",
    "low_pass",
    "low_pass_coefficients",
    "acausal_filter",
    "feedforward_gains",
    "finite_difference",
    "leaning_input",
    "theoretical_response",
    "butterworth2",
    "butterworth2_coefficients",
    "velocity_estimator",
    "delay_line",
    "latency_samples",
    "quantise",
    "AKSIM2_19BIT",
    "AKSIM2_18BIT",
    "ENX16_COUNTS",
]

# Encoder resolutions, counts per turn.
AKSIM2_19BIT = 2**19  # Ch.4-5 crossbar encoder q2, AksIM-2 MB049DCC19BDNT00 (Sec. 4.4.3)
AKSIM2_18BIT = 2**18  # Skippy's q5, q7, AksIM-2 MB029DCC18BFNT00 (Sec. 7.1.9)
ENX16_COUNTS = 4096  # Maxon ENX 16 EASY incremental motor encoder, steps per turn (Sec. 4.4.3)


class Filter(NamedTuple):
    """An ``(init, update)`` pair of pure functions (see the module docstring)."""

    init: Callable[..., Any]
    update: Callable[..., Any]


# --------------------------------------------------------------------------------------------
# First-order low-pass
# --------------------------------------------------------------------------------------------


def _safe_T(T: ArrayLike) -> Array:
    # T -> 0 is the identity filter; dt/T would be inf and its gradient NaN, so T is floored at a
    # value far below any sample period used here (1e-12 s).
    return jnp.maximum(jnp.asarray(T), 1e-12)


def low_pass_coefficients(dt: ArrayLike, T: ArrayLike, hold: str = "foh"):
    """Coefficients ``(a, b0, b1)`` of ``y[k+1] = a y[k] + b0 x[k+1] + b1 x[k]``.

    Exact discretisation of ``1/(1 + T s)`` for a first-order-hold (``hold="foh"``) or
    zero-order-hold (``hold="zoh"``: ``b0 = 0``, ``b1 = 1 - a``) input.

    Args:
      dt: sample period, s, () (static float or traced).
      T: time constant, s, () or broadcastable to the signal's trailing shape (traced).
      hold: ``"foh"`` or ``"zoh"`` (static).
    Returns:
      ``(a, b0, b1)``, dimensionless, each of the broadcast shape of ``dt`` and ``T``.
    """
    h = jnp.asarray(dt) / _safe_T(T)
    a = jnp.exp(-h)
    one_minus_a = -jnp.expm1(-h)  # accurate 1 - a for h << 1 (T >> dt)
    if hold == "foh":
        # (1 - a)/h -> 1 as h -> 0; h >= dt/T_max > 0 here, so no 0/0.
        r = one_minus_a / h
        return a, 1.0 - r, r - a
    if hold == "zoh":
        return a, jnp.zeros_like(a), one_minus_a
    raise ValueError(f"hold = {hold!r} is not a valid hold: must be 'foh' or 'zoh'")


class LowPassState(NamedTuple):
    y: Array  # filter output, unit of x, shape of x
    x_prev: Array  # previous input sample, unit of x, shape of x (needed by the first-order hold)


def low_pass(hold: str = "foh") -> Filter:
    """First-order low-pass ``1/(1 + T s)``, exact discretisation ``a = exp(-dt/T)``.

    Used by the balance-offset observer (eq. 4.35) and the CoM observer (Sec. 7.3) with a cutoff
    of 1 rad/s, i.e. ``T = 1 s``.

    Args:
      hold: ``"foh"`` (default; exact for a piecewise-linear input) or ``"zoh"`` (static).

    Returns:
      ``Filter(init, update)`` with

      * ``init(x0) -> LowPassState``: the filter at rest at ``x0`` (output = ``x0``);
      * ``update(state, x, T, dt) -> (state, y)``: ``x`` the new sample (any shape, any unit),
        ``T`` the time constant (s, traced, broadcastable to ``x``), ``dt`` the sample period
        (s, static or traced); ``y`` the filtered sample, unit and shape of ``x``.

    Example::

        lp = low_pass()
        s = lp.init(jnp.zeros(()))
        s, y = lp.update(s, 1.0, T=1.0, dt=1e-3)   # 1 rad/s cutoff at 1 kHz
    """
    low_pass_coefficients(1.0, 1.0, hold)  # validate the option now, not at trace time

    def init(x0: ArrayLike) -> LowPassState:
        x0 = jnp.asarray(x0)
        return LowPassState(y=x0, x_prev=x0)

    def update(state: LowPassState, x: ArrayLike, T: ArrayLike, dt: ArrayLike):
        x = jnp.asarray(x)
        a, b0, b1 = low_pass_coefficients(dt, T, hold)
        y = a * state.y + b0 * x + b1 * state.x_prev
        return LowPassState(y=y, x_prev=x), y

    return Filter(init, update)


def _first_order_scan(x: Array, dt, T, reverse: bool, hold: str) -> Array:
    """Run the exact first-order filter over axis 0 of ``x``, from rest at the first (or last,
    when ``reverse``) sample."""
    x = jnp.asarray(x)
    if x.ndim == 0 or x.shape[0] < 1:
        raise ValueError(f"signal shape {x.shape} is not valid: need (N, ...) with N >= 1 samples")
    a, b0, b1 = low_pass_coefficients(dt, T, hold)
    # In reverse time, "previous" is the later sample: y[k] = a y[k+1] + b0 x[k] + b1 x[k+1].
    y0 = x[-1] if reverse else x[0]
    x_prev = x[1:] if reverse else x[:-1]
    x_next = x[:-1] if reverse else x[1:]

    def step(y, xs):
        xn, xp = xs
        y = a * y + b0 * xn + b1 * xp
        return y, y

    _, ys = jax.lax.scan(step, y0 * jnp.ones_like(a * y0), (x_next, x_prev), reverse=reverse)
    y0 = jnp.broadcast_to(y0, ys.shape[1:])[None]
    return jnp.concatenate([ys, y0], 0) if reverse else jnp.concatenate([y0, ys], 0)


def acausal_filter(x: ArrayLike, dt: ArrayLike, Tf: ArrayLike, hold: str = "foh") -> Array:
    """Acausal filter AF of leaning in anticipation (Sec. 4.1, eq. 4.19).

    A first-order low-pass with time constant ``Tf`` run *backwards* in time over the whole
    sampled signal, starting at rest at the last sample's value (the command is held constant
    after its end). Its reverse-time transfer function is ``1/(1 + Tf s)``, its forward-time one
    ``1/(1 - Tf s)``: the output moves ahead of the input, e.g. a unit step at ``t0`` becomes
    ``exp((t - t0)/Tf)`` for ``t < t0`` and 1 after. The thesis uses ``Tf = Tc*``; the output
    needs about ``3 Tc*`` of future command (Sec. 4.1).

    Args:
      x: sampled command, (N, ...), any unit (rad, rad/s, rad/s^2, m ...); time on axis 0.
      dt: sample period, s, () (static or traced).
      Tf: filter time constant, s, () or broadcastable to ``x.shape[1:]`` (traced; differentiable).
      hold: ``"foh"`` (default, exact for a piecewise-linear signal) or ``"zoh"`` (static).

    Returns:
      ``q_f``: (N, ...), unit of ``x``.
    """
    return _first_order_scan(x, dt, Tf, reverse=True, hold=hold)


def feedforward_gains(lam2: ArrayLike, lam3: ArrayLike):
    """Feed-forward gains ``(alpha1, alpha2)`` of eq. 4.19 whose zeros cancel poles lam2, lam3.

    ``1 + alpha1 s + alpha2 s^2 = (1 - s/lam2)(1 - s/lam3)``, so
    ``alpha1 = -(1/lam2 + 1/lam3)`` (s) and ``alpha2 = 1/(lam2 lam3)`` (s^2); for the thesis's
    ``lam2 = lam3 = -1/Tc*``: ``alpha1 = 2 Tc*``, ``alpha2 = Tc*^2``.

    Args:
      lam2, lam3: closed-loop poles, 1/s, () or any broadcastable shape (real, nonzero).
    Returns:
      ``(alpha1 [s], alpha2 [s^2])``.
    """
    lam2 = jnp.asarray(lam2)
    lam3 = jnp.asarray(lam3)
    return -(1.0 / lam2 + 1.0 / lam3), 1.0 / (lam2 * lam3)


def finite_difference(x: ArrayLike, dt: ArrayLike, order: int = 1) -> Array:
    """Derivative of a uniformly sampled signal, second-order accurate everywhere.

    Central differences inside, second-order one-sided differences at the two ends
    (``order=1``: needs N >= 3; ``order=2``: needs N >= 4).

    Args:
      x: (N, ...), unit U; time on axis 0.
      dt: sample period, s.
      order: 1 (U/s) or 2 (U/s^2), static.
    """
    x = jnp.asarray(x)
    n = x.shape[0] if x.ndim else 0
    if order == 1:
        if n < 3:
            raise ValueError(f"finite_difference: N = {n} samples is too few for order 1: need >= 3")
        inner = (x[2:] - x[:-2]) / 2.0
        first = (-3.0 * x[0] + 4.0 * x[1] - x[2]) / 2.0
        last = (3.0 * x[-1] - 4.0 * x[-2] + x[-3]) / 2.0
        return jnp.concatenate([first[None], inner, last[None]], 0) / dt
    if order == 2:
        if n < 4:
            raise ValueError(f"finite_difference: N = {n} samples is too few for order 2: need >= 4")
        inner = x[2:] - 2.0 * x[1:-1] + x[:-2]
        first = 2.0 * x[0] - 5.0 * x[1] + 4.0 * x[2] - x[3]
        last = 2.0 * x[-1] - 5.0 * x[-2] + 4.0 * x[-3] - x[-4]
        return jnp.concatenate([first[None], inner, last[None]], 0) / (jnp.asarray(dt) ** 2)
    raise ValueError(f"finite_difference: order = {order!r} is not valid: must be 1 or 2")


def leaning_input(
    qc: ArrayLike,
    dt: ArrayLike,
    Tf: ArrayLike,
    alpha1: ArrayLike,
    alpha2: ArrayLike,
    dqc: ArrayLike | None = None,
    ddqc: ArrayLike | None = None,
    hold: str = "foh",
) -> Array:
    """Controller input ``u = q_f + alpha1 dq_f + alpha2 ddq_f`` of eq. 4.19 (leaning in anticipation).

    ``q_f = AF(q_c)``, ``dq_f = AF(dq_c)``, ``ddq_f = AF(ddq_c)`` with AF the acausal filter of
    time constant ``Tf`` (:func:`acausal_filter`); ``dq_c``, ``ddq_c`` are the command's analytic
    derivatives when given, else second-order finite differences of ``q_c``.

    Why it works (derivation, checked numerically in ``tests/test_filters.py``). The plant of
    Fig. 4.1 is ``dq_a = Y1 L + Y2 ddL`` with ``dddL`` the input. With the control law 4.16,
    ``dddL = k_dd ddL + k_d dL + k_L L + k_q (q_a - u)`` and the gains 4.17-4.18
    (``k_dd = -a3``, ``k_d = -a2 + a0 Y2/Y1``, ``k_L = -a1``, ``k_q = -a0/Y1``), eliminate
    ``L = s q_a / (Y1 (1 + (Y2/Y1) s^2))``::

        (s^4 + a3 s^3 + (a2 - a0 Y2/Y1) s^2 + a1 s) q_a = -a0 (1 + (Y2/Y1) s^2)(q_a - u)
        =>  q_a/u = a0 (1 + (Y2/Y1) s^2) / (s^4 + a3 s^3 + a2 s^2 + a1 s + a0),

    whose denominator is ``(s - lam1)(s - lam2)(s - lam3)(s - lam4)``, ``a0 = lam1 lam2 lam3 lam4``.
    For a point foot ``Y2/Y1 = -Tc^2``, so the numerator is ``a0 (1 - Tc s)(1 + Tc s)``: a zero
    in the right half-plane at ``+1/Tc`` (the robot must lean the wrong way first). Since
    ``u = (1 + alpha1 s + alpha2 s^2) / (1 - Tf s) q_c``:

    * the acausal filter with ``Tf = Tc`` cancels the right-half-plane zero ``(1 - Tc s)``
      (this is eq. 4.20);
    * ``(1 + Tc s) = (1 - s/lam1)`` cancels ``lam1 = -1/Tc``;
    * ``(1 + alpha1 s + alpha2 s^2) = (1 - s/lam2)(1 - s/lam3)`` cancels ``lam2, lam3``, i.e.
      ``alpha1 = -(1/lam2 + 1/lam3)``, ``alpha2 = 1/(lam2 lam3)`` (= ``2 Tc*``, ``Tc*^2`` for
      ``lam2 = lam3 = -1/Tc*``);
    * with ``(1 - s/lam_i) = -(s - lam_i)/lam_i`` what remains is
      ``a0 * (-1)^3 / (lam1 lam2 lam3) / (s - lam4) = -lam4/(s - lam4) = 1/(1 + s/(-lam4))``,
      eq. 4.21, computed by :func:`theoretical_response`.

    Args:
      qc: sampled command, (N, ...), rad (m for Skippy's q10); time on axis 0; N >= 4 when the
        derivatives are computed here.
      dt: sample period, s.
      Tf: acausal-filter time constant, s (traced; the thesis uses ``Tc*``).
      alpha1: s; alpha2: s^2 (traced; :func:`feedforward_gains`).
      dqc: optional analytic ``dq_c``, (N, ...), rad/s; ddqc: optional ``ddq_c``, rad/s^2.
      hold: discretisation of the acausal filter, see :func:`acausal_filter`.
    Returns:
      ``u``: (N, ...), unit of ``qc``.
    """
    qc = jnp.asarray(qc)
    dqc = finite_difference(qc, dt, 1) if dqc is None else jnp.asarray(dqc)
    ddqc = finite_difference(qc, dt, 2) if ddqc is None else jnp.asarray(ddqc)
    if dqc.shape != qc.shape or ddqc.shape != qc.shape:
        raise ValueError(
            f"leaning_input: qc {qc.shape}, dqc {dqc.shape}, ddqc {ddqc.shape} must have one shape")
    # The filter is linear, so one pass over the combination equals three filtered signals.
    return acausal_filter(qc + alpha1 * dqc + alpha2 * ddqc, dt, Tf, hold)


def theoretical_response(qc: ArrayLike, dt: ArrayLike, lam4: ArrayLike, hold: str = "foh") -> Array:
    """Theoretical response ``q_t = q_c / (1 + s/(-lam4))`` of the balance controller (eq. 4.21).

    Causal first-order low-pass with time constant ``-1/lam4``, starting at rest at ``qc[0]``,
    exact for a piecewise-linear (first-order-hold) ``qc``: the reference the tracking error
    ``q_a - q_t`` is measured against (Secs. 4.5, 5.3, 6.1.2).

    Args:
      qc: sampled command, (N, ...), rad (m for q10); time on axis 0.
      dt: sample period, s.
      lam4: the bandwidth pole, 1/s, () or broadcastable to ``qc.shape[1:]`` (traced, < 0;
        differentiable). Thesis values: -20 (Chs. 4-6), -14 (Sec. 6.1.6), -6 (Sec. 7.4).
    Returns:
      ``q_t``: (N, ...), unit of ``qc``.
    """
    return _first_order_scan(qc, dt, -1.0 / jnp.asarray(lam4), reverse=False, hold=hold)


# --------------------------------------------------------------------------------------------
# Butterworth biquad and motor-velocity estimator (Sec. 4.4.3)
# --------------------------------------------------------------------------------------------


def butterworth2_coefficients(cutoff_rad_s: float = 400.0, fs: float = 5000.0):
    """``(b, a)`` (numpy, (3,) each) of the 2nd-order digital Butterworth low-pass.

    ``scipy.signal.butter(2, cutoff/(2 pi), fs=fs)``: bilinear transform with the cutoff
    pre-warped, so the -3 dB point is exactly ``cutoff_rad_s`` (rad/s). Static: computed in numpy.
    """
    cutoff_hz = float(cutoff_rad_s) / (2.0 * math.pi)
    if not 0.0 < cutoff_hz < 0.5 * float(fs):
        raise ValueError(
            f"butterworth2: cutoff_rad_s = {cutoff_rad_s} rad/s is out of range at fs = {fs} Hz: "
            f"must be in (0, pi fs) = (0, {math.pi * fs:.1f}) rad/s")
    b, a = scipy.signal.butter(2, cutoff_hz, btype="low", fs=float(fs))
    return np.asarray(b, np.float64), np.asarray(a, np.float64)


class BiquadState(NamedTuple):
    z1: Array  # first delay register of direct form II transposed, unit of x, shape of x
    z2: Array  # second delay register, unit of x, shape of x


def butterworth2(cutoff_rad_s: float = 400.0, fs: float = 5000.0) -> Filter:
    """2nd-order digital Butterworth low-pass as an ``(init, update)`` biquad (Sec. 4.4.3).

    The motor-velocity estimate of the thesis uses 400 rad/s at 5 kHz (the defaults). The
    coefficients come from :func:`butterworth2_coefficients` at build time (static options) and
    are applied in direct form II transposed, as ``scipy.signal.lfilter`` does.

    Returns:
      ``Filter(init, update)`` with ``init(x0) -> BiquadState`` (at steady state for a constant
      input ``x0``, as ``lfilter_zi``) and ``update(state, x) -> (state, y)`` (``x`` any shape and
      unit; ``y`` unit and shape of ``x``).
    """
    b, a = butterworth2_coefficients(cutoff_rad_s, fs)
    b = b / a[0]
    a = a / a[0]
    # Python floats are weakly typed: the filter runs in the input's dtype (float32 rollouts).
    b0, b1, b2 = (float(v) for v in b)
    a1, a2 = float(a[1]), float(a[2])
    zi = scipy.signal.lfilter_zi(b, a)
    zi1, zi2 = float(zi[0]), float(zi[1])

    def init(x0: ArrayLike) -> BiquadState:
        x0 = jnp.asarray(x0)
        return BiquadState(z1=zi1 * x0, z2=zi2 * x0)

    def update(state: BiquadState, x: ArrayLike):
        x = jnp.asarray(x)
        y = b0 * x + state.z1
        z1 = b1 * x - a1 * y + state.z2
        z2 = b2 * x - a2 * y
        return BiquadState(z1=z1, z2=z2), y

    return Filter(init, update)


class VelocityEstimatorState(NamedTuple):
    x_prev: Array  # previous position sample, rad (motor encoder), shape of x
    bw: BiquadState  # Butterworth registers, rad/s


def velocity_estimator(fs: float = 5000.0, cutoff_rad_s: float = 400.0) -> Filter:
    """Motor-velocity estimate: backward difference of the encoder position, then Butterworth.

    ``v[k] = BW((x[k] - x[k-1]) fs)`` with BW :func:`butterworth2` (Sec. 4.4.3: 4096-count motor
    encoder sampled at 5 kHz, 2nd-order Butterworth at 400 rad/s). A quantised 4096-count
    encoder at 5 kHz gives raw differences in steps of ``2 pi/4096 * 5000 = 7.7 rad/s``: the
    filter is what makes the estimate usable.

    Returns:
      ``Filter(init, update)``: ``init(x0) -> VelocityEstimatorState`` (at rest at position
      ``x0``, rad) and ``update(state, x) -> (state, v)`` with ``x`` the new position sample (rad,
      or m) and ``v`` the estimated velocity (rad/s, or m/s).
    """
    bw = butterworth2(cutoff_rad_s, fs)
    fs = float(fs)

    def init(x0: ArrayLike) -> VelocityEstimatorState:
        x0 = jnp.asarray(x0)
        return VelocityEstimatorState(x_prev=x0, bw=bw.init(jnp.zeros_like(x0)))

    def update(state: VelocityEstimatorState, x: ArrayLike):
        x = jnp.asarray(x)
        raw = (x - state.x_prev) * fs
        s_bw, v = bw.update(state.bw, raw)
        return VelocityEstimatorState(x_prev=x, bw=s_bw), v

    return Filter(init, update)


# --------------------------------------------------------------------------------------------
# Latency and quantisation
# --------------------------------------------------------------------------------------------


class DelayState(NamedTuple):
    buffer: Array  # (n, ...) ring buffer of the last n inputs, unit of x
    index: Array  # (), int32: slot holding the oldest sample (next to be output and overwritten)


def latency_samples(latency_s: float, fs: float) -> int:
    """Number of whole samples nearest to a latency (e.g. IMU 4-5.6 ms at 1 kHz -> 4-6)."""
    if latency_s < 0:
        raise ValueError(f"latency_s = {latency_s} s is out of range: must be >= 0")
    return int(round(float(latency_s) * float(fs)))


def delay_line(n_samples: int) -> Filter:
    """A pure latency of ``n_samples`` updates, as a fixed-size ring buffer.

    ``update`` returns the input given ``n_samples`` calls before (the initial value ``x0`` for
    the first ``n_samples`` calls); ``n_samples = 0`` passes the input through. The IMU's latency
    of 4-5.6 ms is 4-6 samples at 1 kHz (Sec. 4.4.3, Chapter 3).

    Args:
      n_samples: delay, samples (static int >= 0).
    Returns:
      ``Filter(init, update)``: ``init(x0) -> DelayState`` (buffer filled with ``x0``) and
      ``update(state, x) -> (state, x delayed)``, unit and shape of ``x``.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 0:
        raise ValueError(f"delay_line: n_samples = {n_samples!r} is not valid: must be an int >= 0")
    n = int(n_samples)

    def init(x0: ArrayLike) -> DelayState:
        x0 = jnp.asarray(x0)
        return DelayState(buffer=jnp.broadcast_to(x0, (n,) + x0.shape).copy(),
                          index=jnp.zeros((), jnp.int32))

    def update(state: DelayState, x: ArrayLike):
        x = jnp.asarray(x)
        if n == 0:
            return state, x
        y = state.buffer[state.index]
        buffer = state.buffer.at[state.index].set(x.astype(state.buffer.dtype))
        return DelayState(buffer=buffer, index=(state.index + 1) % n), y

    return Filter(init, update)


@jax.custom_jvp
def _quantise(x: Array, lsb: Array) -> Array:
    return jnp.round(x / lsb) * lsb


@_quantise.defjvp
def _quantise_jvp(primals, tangents):
    x, lsb = primals
    dx, _ = tangents
    # Straight-through: the staircase's true derivative is 0 almost everywhere, which would
    # stop every gradient through a sensor; the identity is its derivative on average.
    return _quantise(x, lsb), dx


def quantise(x: ArrayLike, counts_per_turn: int) -> Array:
    """Encoder quantisation: the angle rounded to the nearest multiple of ``2 pi/counts_per_turn``.

    Resolutions (counts per turn): :data:`AKSIM2_19BIT` (2^19, the Ch.4-5 q2 encoder),
    :data:`AKSIM2_18BIT` (2^18, Skippy's q5 and q7), :data:`ENX16_COUNTS` (4096, the motor
    encoders; Skippy's q10 is the motor angle times the screw lead / 2 pi, so quantise the motor
    angle). Rounding to nearest keeps the error zero-mean in ``[-lsb/2, lsb/2]``.

    Gradient: straight-through (``jax.custom_jvp``): the forward value is the staircase, the
    derivative is taken as 1 (the derivative of the staircase's mean trend) instead of the true
    0 a.e., so gradients through measured angles are not all zero. Forward and reverse mode.

    Args:
      x: angle, rad, any shape (traced).
      counts_per_turn: encoder counts per revolution (static int > 0).
    Returns:
      quantised angle, rad, shape of ``x``.
    """
    if isinstance(counts_per_turn, bool) or not isinstance(counts_per_turn, (int, np.integer)) \
            or counts_per_turn <= 0:
        raise ValueError(
            f"quantise: counts_per_turn = {counts_per_turn!r} is not valid: must be an int > 0")
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    lsb = jnp.asarray(2.0 * math.pi / int(counts_per_turn), x.dtype)
    return _quantise(x, lsb)
