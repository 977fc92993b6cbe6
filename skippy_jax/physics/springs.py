"""Regressive fibreglass leaf springs: force, energy and stiffness (thesis Sec. 7.1.10, Table 7.2).

Skippy's springs are curved fibreglass leaf springs of constant thickness and tapered width
(DESIGN.md, "Regressive leaf springs"). The taper makes the bending stress nearly uniform, so the
curvature changes by the same amount everywhere and the spring stays a circular arc of fixed arc
length ``S``: a one-parameter family of shapes indexed by the arc angle ``phi`` (rad).

Geometry and energy (per physical spring)::

    L(phi) = 2 S sin(phi/2) / phi                      chord (end-to-end length), m
    S      = L_R theta / (2 sin(theta/2))              so that L(theta) = L_R
    E(phi) = k (phi - theta)^2 / 2                     bending energy, J (uniform curvature change)
    F(L)   = -dE/dL = k (phi - theta) / D(phi)         force, N, > 0 in compression
    D(phi) = -dL/dphi = S (sin x - x cos x) / (2 x^2)  with x = phi/2, > 0 on (0, 2 pi]
    K(L)   = -dF/dL = k (D - (phi - theta) D') / D^3   stiffness, N/m

``k`` (N m per rad^2) is fixed by the calibration point of Table 7.2: ``F(0.75 L_R) = F25``.
Written with it, ``F(L) = F25 * (D25 / D) * (phi - theta) / (phi25 - theta)``: the force depends on
``L_R`` only through the relative compression ``c = 1 - L/L_R``.

Where the model exists
----------------------
``L`` decreases monotonically from ``S`` (straight strip, ``phi -> 0``) to 0 (``phi = 2 pi``: the arc
closes into a ring and the ends meet; the geometric limit of the family). So the model covers all
compressions up to 100 % and tension up to the straight strip, ``L < S`` (``c > 1 - S/L_R``: -16.5 %
for the Main spring, -4.7 % for the Ankle spring). With the Table 7.2 values the force increases
monotonically over the whole compression range (it never peaks: 2509 N per Main spring at L = 0) and
the stiffness falls (the spring is regressive) up to a minimum at 35.1 % compression for the Main
spring (phi = 3.524 rad, 7586 N/m and 702 N per spring) and 33.9 % for the Ankle spring; beyond
that minimum the spring stiffens again. The real springs break far beyond their working range
(thesis Fig. 7.10), long before L = 0.

The straight limit is singular: ``D -> 0`` while ``phi - theta -> -theta``, so the tension force
diverges like ``(S - L)^(-1/2)`` (an inextensible arc cannot be pulled past straight). The model is
therefore evaluated only for ``phi_min <= phi <= 2 pi`` with ``phi_min = PHI_MIN = 0.1 rad``, i.e.
``0 <= L <= L(phi_min)`` (``L(phi_min) = 0.99958 S``; -16.4 % for Main, at about -19.5 kN per
spring). Outside that interval the energy is continued by its second-order Taylor expansion at the
nearest end (force linear in ``L`` with the end's stiffness, C1 at the join, energy still the
integral of the force); :func:`in_range` reports where this happens (``False`` = outside), and
:func:`arc_angle` returns the end's angle there. Beyond ``L(phi_min)`` the continuation is a very
stiff tension spring (1.1e8 N/m per Main spring), a stand-in for the stretching strip; ``L < 0`` is
not a reachable configuration.

Hysteresis
----------
``F_H`` (percent) is a direction-dependent loss: with ``v = dL/dt`` (m/s),

    F(L, v) = F_el(L) - (F_H / 100) |F_el(L)| tanh(v / v_eps)

so compressing (``v < 0``) needs ``F_H`` % more force than the elastic force and extending gives
back ``F_H`` % less, in compression and in tension alike. The dissipated power
``(F_H/100) |F_el| v tanh(v/v_eps)`` is never negative (a plain ``F_el (1 + h s(v))`` would create
energy in tension). ``tanh`` is the smooth sign, ``v_eps`` defaults to ``V_EPS = 1e-3`` m/s. For a
quasi-static cycle between lengths ``L_a < L_b`` at speeds ``|v| >> v_eps`` the loop area (energy lost
per cycle, J) is

    W_loss = 2 (F_H / 100) * integral_{L_a}^{L_b} |F_el(L)| dL

which for a compression-only stroke is ``2 (F_H/100)`` times the elastic energy stored over the
stroke. :func:`energy` is the elastic (conservative) part only.

Numerics: the inverse ``L -> phi`` is a cubic initial guess plus ``NEWTON_STEPS`` Newton steps on
``w = phi^2`` (no ``while_loop``: reverse-differentiable and vmappable), with an
implicit-function-theorem ``custom_jvp`` so that derivatives are exact and do not depend on the
iteration. The 0/0 forms near ``phi = 0`` use power series (STYLE habit 8).

Units: m, rad, N, J, N/m, m/s; ``F_H`` in percent. Every function broadcasts over ``L`` and over
batched spring parameters, and runs under ``jit``/``vmap``/``grad`` in float32 and float64.

Example::

    >>> s = main_spring()
    >>> float(force(s, 0.75 * s.L_R))   # 4 springs x 550 N
    2200.0...
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "LeafSpring",
    "leaf_spring",
    "main_spring",
    "ankle_spring",
    "validate_spring",
    "params_ok",
    "arc_length",
    "bending_constant",
    "arc_angle",
    "length_at",
    "in_range",
    "force",
    "elastic_force",
    "energy",
    "stiffness",
    "PHI_MIN",
    "V_EPS",
    "NEWTON_STEPS",
]

Array = jax.Array

PHI_MIN = 0.1  # rad: smallest arc angle evaluated (straight-limit guard, see module docstring)
V_EPS = 1e-3  # m/s: default velocity scale of the smooth sign of the hysteresis term
NEWTON_STEPS = 5  # fixed; cubic guess + 4 steps already reach float64 round-off on [0, 2 pi]

_TWO_PI = 2.0 * math.pi
_SERIES_X = 1.0  # below this x = phi/2 the 0/0 forms use their power series
_N_TERMS = 10  # series terms; the first dropped one is < 1e-21 at x = 1


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LeafSpring:
    """Design parameters of a bank of ``n_parallel`` identical leaf springs (thesis Table 7.2).

    Numbers are traced leaves (``grad``/``vmap`` flow into them; any common broadcastable shape,
    ``()`` for one design); ``n_parallel`` is static. Build with :func:`leaf_spring`,
    :func:`main_spring` or :func:`ankle_spring`, which validate; edit with ``.replace``.
    """

    L_R: Array  # m, (): rest length, end-to-end chord
    theta: Array  # rad, (): rest arc angle
    F25: Array  # N, (): force of ONE spring at 25 % compression (length 0.75 L_R)
    F_H: Array  # %, (): force hysteresis
    n_parallel: int = dataclasses.field(default=1, metadata=dict(static=True))  # springs in parallel

    def replace(self, **kw: Any) -> "LeafSpring":
        """Return a copy with the given fields replaced (no validation: may hold tracers)."""
        return dataclasses.replace(self, **kw)


_UNITS = {"L_R": "m", "theta": "rad", "F25": "N", "F_H": "%", "n_parallel": "springs"}
_RANGES = {
    "L_R": "must be finite and > 0",
    "theta": f"must satisfy PHI_MIN = {PHI_MIN} < theta < 2*pi = {_TWO_PI:.6f} (at or below PHI_MIN "
    "the rest shape lies inside the straight-limit guard; at 2*pi the arc closes into a ring)",
    "F25": "must be finite and > 0",
    "F_H": "must satisfy 0 <= F_H < 100 (at 100 % the force while extending would vanish)",
    "n_parallel": "must be an integer >= 1",
}


def _ok(name: str, v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        if name in ("L_R", "F25"):
            return np.isfinite(v) & (v > 0)
        if name == "theta":
            return np.isfinite(v) & (v > PHI_MIN) & (v < _TWO_PI)
        if name == "F_H":
            return np.isfinite(v) & (v >= 0) & (v < 100)
    raise AssertionError(name)


def validate_spring(**kw: Any) -> None:
    """Check leaf-spring parameters before anything is compiled; raise ``ValueError`` if bad.

    Keywords are any of ``L_R`` (m), ``theta`` (rad), ``F25`` (N), ``F_H`` (%), ``n_parallel``.
    Scalars or arrays (every element is checked; the first bad one is named with its index).
    Traced values cannot be checked here and are skipped: under ``jit`` use :func:`params_ok`.

    Ranges: ``L_R > 0``; ``PHI_MIN < theta < 2 pi`` (a rest shape at or below the straight-limit
    guard has no tension range, and at ``2 pi`` the arc is a closed ring with ``L_R = 0``);
    ``F25 > 0`` (the spring pushes when compressed); ``0 <= F_H < 100`` (at 100 % the spring
    would give back no force while extending); ``n_parallel`` an integer ``>= 1``.

    Example::

        ValueError: theta = 7.0 rad is out of range: must satisfy PHI_MIN = 0.1 < theta < 2*pi ...
    """
    for name, value in kw.items():
        if name not in _UNITS:
            raise ValueError(f"unknown leaf-spring parameter {name!r}: expected one of {sorted(_UNITS)}")
        if name == "n_parallel":
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(
                    f"n_parallel = {value!r} springs is out of range: {_RANGES['n_parallel']}"
                )
            continue
        if isinstance(value, jax.core.Tracer):
            continue
        try:
            v = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {value!r} {_UNITS[name]} is not a number") from None
        ok = _ok(name, v)
        if not np.all(ok):
            idx = np.argwhere(~ok)[0]
            where = "" if v.ndim == 0 else f"[{', '.join(map(str, idx))}]"
            bad = v[tuple(idx)]
            raise ValueError(f"{name}{where} = {bad} {_UNITS[name]} is out of range: {_RANGES[name]}")


def params_ok(spring: LeafSpring) -> Array:
    """In-jit check of :func:`validate_spring`'s ranges: bool, broadcast shape of the parameters.

    For optimisers and sweeps that may push traced parameters out of range (STYLE habit 9).
    """
    p = spring
    return (
        (p.L_R > 0)
        & (p.theta > PHI_MIN)
        & (p.theta < _TWO_PI)
        & (p.F25 > 0)
        & (p.F_H >= 0)
        & (p.F_H < 100)
        & jnp.isfinite(p.L_R + p.theta + p.F25 + p.F_H)
    )


def leaf_spring(L_R, theta, F25, F_H, n_parallel: int = 1, dtype=None) -> LeafSpring:
    """Validated :class:`LeafSpring` (units: m, rad, N per spring, %); ``dtype`` of the leaves."""
    validate_spring(L_R=L_R, theta=theta, F25=F25, F_H=F_H, n_parallel=n_parallel)
    a = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return LeafSpring(L_R=a(L_R), theta=a(theta), F25=a(F25), F_H=a(F_H), n_parallel=n_parallel)


def main_spring(dtype=None) -> LeafSpring:
    """Skippy's Main spring: four Table 7.2 "Main" springs in parallel."""
    return leaf_spring(
        L_R=0.195,  # m; Table 7.2 "Main": L_R = 195 mm
        theta=1.885,  # rad; Table 7.2 "Main"
        F25=550.0,  # N per physical spring; Table 7.2 "Main" (caption: F25 is per spring)
        F_H=1.02,  # %; Table 7.2 "Main"
        n_parallel=4,  # Table 7.2 caption: "four physical springs in parallel"
        dtype=dtype,
    )


def ankle_spring(dtype=None) -> LeafSpring:
    """Skippy's Ankle spring (between P8 on the leg and P9 on the foot): Table 7.2 "Ankle"."""
    return leaf_spring(
        L_R=0.200,  # m; Table 7.2 "Ankle": L_R = 200 mm
        theta=math.pi / 3,  # rad; Table 7.2 "Ankle": pi/3
        F25=955.0,  # N; Table 7.2 "Ankle"
        F_H=1.32,  # %; Table 7.2 "Ankle"
        n_parallel=1,  # a single spring
        dtype=dtype,
    )


# --------------------------------------------------------------------------------------------
# sinc and its derivatives, gradient-safe at x = 0 (x = phi/2)
# --------------------------------------------------------------------------------------------


def _coeffs(kind: str) -> tuple[float, ...]:
    # Coefficients of the even power series in x^2 (n-th term: c_n x^(2n)), from
    # sinc x = sum (-1)^n x^(2n) / (2n+1)!.
    out = []
    for n in range(_N_TERMS):
        if kind == "sinc":  # sin x / x
            out.append((-1) ** n / math.factorial(2 * n + 1))
        elif kind == "d1x":  # sinc'(x) / x
            m = n + 1
            out.append((-1) ** m * 2 * m / math.factorial(2 * m + 1))
        elif kind == "d2":  # sinc''(x)
            m = n + 1
            out.append((-1) ** m * 2 * m * (2 * m - 1) / math.factorial(2 * m + 1))
    return tuple(out)


_C_SINC, _C_D1X, _C_D2 = _coeffs("sinc"), _coeffs("d1x"), _coeffs("d2")


def _series(c: tuple[float, ...], x2: Array) -> Array:
    acc = jnp.zeros_like(x2) + c[-1]
    for cn in c[-2::-1]:
        acc = acc * x2 + cn
    return acc


def _sinc(x: Array) -> Array:
    """sin(x)/x."""
    small = jnp.abs(x) < _SERIES_X
    # Gradient safety: the untaken direct branch must not see x = 0 (0/0 -> NaN cotangents).
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, _series(_C_SINC, x * x), jnp.sin(xs) / xs)


def _d1x(x: Array) -> Array:
    """sinc'(x)/x = (x cos x - sin x)/x^3: smooth, -1/3 at 0, < 0 on (0, pi]."""
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)  # see _sinc; the direct form also cancels badly for small x
    return jnp.where(small, _series(_C_D1X, x * x), (xs * jnp.cos(xs) - jnp.sin(xs)) / xs**3)


def _d2(x: Array) -> Array:
    """sinc''(x) = (2 sin x - 2 x cos x - x^2 sin x)/x^3: smooth, -1/3 at 0."""
    small = jnp.abs(x) < _SERIES_X
    xs = jnp.where(small, 1.0, x)  # see _d1x
    direct = (2 * jnp.sin(xs) - 2 * xs * jnp.cos(xs) - xs * xs * jnp.sin(xs)) / xs**3
    return jnp.where(small, _series(_C_D2, x * x), direct)


# --------------------------------------------------------------------------------------------
# Inverse chord ratio r = L/S = sinc(phi/2) -> phi
# --------------------------------------------------------------------------------------------

# Cubic guess for w = phi^2 in d = 1 - r: 24 d + 7.2 d^2 is the series inverse at r = 1; the cubic
# coefficient makes it exact at r = 0 (w = 4 pi^2). Max relative error 4 % on [0, 1].
_G3 = 4.0 * math.pi**2 - 24.0 - 7.2


@jax.custom_jvp
def _phi_of_ratio(r: Array) -> Array:
    """phi in (0, 2 pi] with sinc(phi/2) = r, for r in [0, 1)."""
    d = 1.0 - r
    w = d * (24.0 + d * (7.2 + d * _G3))
    # Newton on g(w) = sinc(sqrt(w)/2) - r: g is convex and decreasing in w on [0, 4 pi^2] with
    # dg/dw = sinc'(x)/(8 x) bounded away from 0, so (unlike Newton in phi) it is well conditioned
    # near the straight spring and converges from either side (checked on a dense grid: 4 steps).
    for _ in range(NEWTON_STEPS):
        x = 0.5 * jnp.sqrt(jnp.maximum(w, 0.0))
        w = w - (_sinc(x) - r) / (0.125 * _d1x(x))
        w = jnp.clip(w, 0.0, 4.0 * math.pi**2)
    # Guard sqrt at 0 for callers outside the clamped range (the model itself has w >= PHI_MIN^2).
    return jnp.sqrt(jnp.maximum(w, jnp.finfo(w.dtype).tiny))


@_phi_of_ratio.defjvp
def _phi_of_ratio_jvp(primals, tangents):
    (r,), (dr,) = primals, tangents
    phi = _phi_of_ratio(r)
    x = 0.5 * phi
    # Implicit function theorem: dr/dphi = sinc'(x)/2 = x * d1x(x)/2.
    return phi, dr / (0.5 * x * _d1x(x))


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------


def arc_length(spring: LeafSpring) -> Array:
    """Arc length S (m) of the spring: its length when straight, S = L_R theta / (2 sin(theta/2))."""
    return spring.L_R / _sinc(0.5 * spring.theta)


def _D(S: Array, phi: Array) -> Array:
    """-dL/dphi (m/rad), > 0 on (0, 2 pi]."""
    x = 0.5 * phi
    return -0.5 * S * x * _d1x(x)


def bending_constant(spring: LeafSpring) -> Array:
    """k (N m / rad^2) of ONE spring, E = k (phi - theta)^2 / 2, fixed by F(0.75 L_R) = F25.

    Table 7.2 values: 20.623 (Main, per spring), 22.284 (Ankle).
    """
    S = arc_length(spring)
    phi25 = _phi_of_ratio(0.75 * spring.L_R / S)
    return spring.F25 * _D(S, phi25) / (phi25 - spring.theta)


def length_at(spring: LeafSpring, phi: Array) -> Array:
    """Chord L (m) of the arc of angle phi (rad): L = 2 S sin(phi/2)/phi."""
    return arc_length(spring) * _sinc(0.5 * phi)


def _limits(spring: LeafSpring, S: Array) -> tuple[Array, Array]:
    L_hi = S * _sinc(jnp.asarray(0.5 * PHI_MIN, dtype=jnp.result_type(S)))
    return jnp.zeros_like(L_hi), L_hi


def in_range(spring: LeafSpring, L: Array) -> Array:
    """True where 0 <= L <= L(PHI_MIN), the modelled interval (False: C1 continuation used)."""
    L_lo, L_hi = _limits(spring, arc_length(spring))
    return (L >= L_lo) & (L <= L_hi)


def _state(spring: LeafSpring, L: Array):
    """Per-spring (energy J, force N, stiffness N/m, phi rad) at length L, with continuation."""
    L = jnp.asarray(L, dtype=jnp.result_type(spring.L_R, L))
    S = arc_length(spring)
    k = bending_constant(spring)
    L_lo, L_hi = _limits(spring, S)
    Lc = jnp.clip(L, L_lo, L_hi)
    # Outside [L_lo, L_hi], clip's zero gradient on Lc and dL's unit gradient together give the
    # derivative of the Taylor continuation; inside, dL = 0 with zero gradient.
    dL = L - Lc
    phi = _phi_of_ratio(Lc / S)
    x = 0.5 * phi
    dphi = phi - spring.theta
    D = _D(S, phi)
    Dp = -0.25 * S * _d2(x)  # dD/dphi = -d^2L/dphi^2 (m/rad^2)
    E_c = 0.5 * k * dphi**2
    F_c = k * dphi / D
    K_c = k * (D - dphi * Dp) / D**3
    E = E_c - F_c * dL + 0.5 * K_c * dL**2
    F = F_c - K_c * dL
    return E, F, K_c, phi


def arc_angle(spring: LeafSpring, L: Array) -> Array:
    """Arc angle phi (rad) of the spring at chord length L (m); theta at L_R.

    Outside :func:`in_range` it is the angle at the nearest end (PHI_MIN or 2 pi).
    """
    return _state(spring, L)[3]


def elastic_force(spring: LeafSpring, L: Array) -> Array:
    """Elastic force (N) of the n_parallel springs at length L (m); > 0 in compression."""
    return spring.n_parallel * _state(spring, L)[1]


def force(spring: LeafSpring, L: Array, v: Array = 0.0, v_eps: Array = V_EPS) -> Array:
    """Total force (N) of the n_parallel springs, > 0 in compression (pushing the ends apart).

    ``F = F_el(L) - (F_H/100) |F_el(L)| tanh(v / v_eps)`` with ``L`` the length (m), ``v = dL/dt``
    (m/s; < 0 while compressing, which then needs more force) and ``v_eps`` (m/s, default
    ``V_EPS``) the width of the smooth sign. ``v = 0`` gives the elastic force, ``F(0.75 L_R) =
    n_parallel F25``. Loss per quasi-static cycle: ``2 (F_H/100) int |F_el| dL`` (module docstring).
    """
    F_el = elastic_force(spring, L)
    # |F_el| (not F_el) keeps the loss dissipative in tension too; its kink at L = L_R is where
    # F_el = 0, so the force itself stays continuous there.
    return F_el - (spring.F_H / 100.0) * jnp.abs(F_el) * jnp.tanh(v / v_eps)


def energy(spring: LeafSpring, L: Array) -> Array:
    """Elastic energy (J) stored in the n_parallel springs at length L (m); 0 at L_R.

    ``E = n_parallel k (phi - theta)^2 / 2``; equals the integral of :func:`elastic_force` from L
    to L_R, inside and outside :func:`in_range`.
    """
    return spring.n_parallel * _state(spring, L)[0]


def stiffness(spring: LeafSpring, L: Array) -> Array:
    """Stiffness (N/m) of the n_parallel springs: -dF_el/dL = dF_el/d(compression).

    Regressive: falls with compression from L_R to the minimum near 35 % (module docstring).
    Outside :func:`in_range` it is the constant stiffness of the continuation.
    """
    return spring.n_parallel * _state(spring, L)[2]
