"""Observers of the balance controller: balance offset (Sec. 4.3) and centre of mass (Sec. 7.3).

Both observers rest on one fact: the rate of change of the angular momentum about the support
point can be had two ways, from the model (``Ld = -m g c_x``, eqs. 4.3 / 7.6, computed from the
*measured* configuration) and by numerically differentiating the momentum ``L`` (eqs. 4.6 / 7.5,
computed from the measured *rates*). A constant error in the measured configuration (an IMU
offset ``q_o`` on the lower body's angle, or an error ``c_xo`` in the model's CoM) corrupts the
first and not the second, so their difference, low-passed at 1 rad/s, measures the error.

Derivation (general double pendulum, any contact)
-------------------------------------------------
Let ``Ld(y)`` be the controller's model of ``dL/dt`` at the configuration ``y = [q1, q2]`` it is
given (``control_law``'s ``Ld``: ``-m g (c_x + r q1 cos(alpha))``, eqs. 4.3, 6.8, 6.30). The
controller is given ``q1 = q1_hat - a`` where ``q1_hat`` is the IMU's angle and ``a`` the
offset it currently subtracts (the observer's last estimate), while the truth is
``q1 = q1_hat - q_o`` (4.32). Linearising in the offset,

    Ld_true = Ld(q1_hat - q_o) = Ld(q1_hat - a) + k (a - q_o),      k = dLd/dq1  (N m/rad),

and ``Ld_true = dL/dt`` (the momentum is computed from the rates, which the offset does not touch;
for a point foot ``H11``, ``H12`` do not depend on ``q1`` at all, for a rolling foot only at
second order), so

    q_o = a + (Ld(q1_hat - a) - dL/dt) / k,        q_o_hat = LPF(that).              (*)

``k = dLd/dq1 = m g h`` with ``h`` the CoM's height above the contact point (point foot) or the
circle's centre (rolling: ``H_R01 = -m h``); :func:`ld_q1_sensitivity` computes it from the
controller's model by forward-mode differentiation of ``Ld``. Because the controller already
subtracts ``a``, the linearisation is about the current estimate: its error vanishes as the
estimate converges. For the RWP (``Ld = m c g sin(q1)``, ``L = m c g M``, ``k = m c g``) (*)
is exactly eq. 4.35, ``q_o = LPF(q1_hat - dM/dt)`` (with ``sin q1 ~ q1``, 4.28).

The CoM observer (eqs. 7.5-7.9) is the same construction with the unknown entering as
``c_x = c_x_hat - c_xo`` (7.8): ``dLd/dc_x = -m g``, so with ``b`` the CoM offset the
controller already subtracts (``control_law``'s ``cx_offset``)

    c_xo = b + (Ld - dL/dt)/(-m g) = c_x_hat + (1/(m g)) dL/dt,    c_xo_hat = LPF(that)   (7.9).

The two observers see the same innovation ``Ld - dL/dt``: for a rigid robot an angle offset
and a CoM offset are one error (``c_x`` moves by ``h q_o``), so run one of them, not both.

Discretisation
--------------
At the controller rate ``dt``, ``(L[k] - L[k-1])/dt`` is the mean of ``dL/dt`` over the last
interval, i.e. its value at ``k - 1/2`` to O(dt^2). The observers compare it with the *mean* of
the two model samples (``centred=True``, the default), which removes an O(dt) term
``-(dt/2) d2L/dt2 / k`` from the raw estimate; ``centred=False`` is the thesis's literal
``q1_hat[k] - (M[k] - M[k-1])/dt``. The low-pass is :func:`skippy_jax.signals.filters.low_pass` with
``T = 1 s`` (1 rad/s cutoff, Secs. 4.3, 7.3). Its DC gain is 1, so a constant offset is
recovered exactly; after ``t`` seconds the residual of a step is ``exp(-t/T)`` of it.

API
---
Each observer is an ``(init, update)`` pair (:class:`skippy_jax.signals.filters.Filter`):
``init(estimate0=0.0) -> state`` and ``update(state, ..., T, dt) -> (state, estimate)``; the
first ``update`` only stores the samples it needs for differentiating (the estimate is held).
Design parameters (``T``, ``k``, ``m``, ``g``, ``Tc``, ``G_omega``) are ``update`` arguments,
traced; the factories take static options only. Everything is pure and fixed-size, so an
``update`` drops into :func:`jax.lax.scan` (the motor-mode loop of :mod:`skippy_jax.dp.loop`
runs them at 1 kHz).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


from skippy_jax.dp import dynamics as dyn
from skippy_jax.signals.filters import Filter, LowPassState, low_pass
from skippy_jax.dp.model import DPModel, apply_params, dp_geometry
from skippy_jax.params import Params
from skippy_jax.physics import planar

Array = jax.Array
ArrayLike = Any

__all__ = [
    "ObserverState",
    "momentum_observer",
    "balance_offset_observer",
    "rwp_offset_observer",
    "com_observer",
    "ld_q1_sensitivity",
    "T_OBSERVER",
]

T_OBSERVER = 1.0  # s: the observers' low-pass time constant, 1 rad/s cutoff (Secs. 4.3, 7.3)


class ObserverState(NamedTuple):
    L_prev: Array  # previous momentum sample, kg m^2/s (the M of eq. 4.27, s rad, in the RWP form), ()
    z_prev: Array  # previous "applied + model / sensitivity" sample, unit of the estimate, ()
    lpf: LowPassState  # 1 rad/s low-pass of the raw estimate, unit of the estimate
    primed: Array  # (), bool: a previous sample exists (False before the first update)


def momentum_observer(centred: bool = True) -> Filter:
    """The common core of both observers: ``est = LPF(z_mid - (dL/dt)/k)``.

    ``z = applied + Ld/k`` with ``Ld`` the model's momentum rate at the configuration the
    controller was given, ``applied`` the offset it had subtracted and ``k = dLd/d(unknown)``
    (derivation in the module docstring).

    Returns:
      ``Filter(init, update)``:

      * ``init(estimate0=0.0) -> ObserverState``;
      * ``update(state, L, Ld, applied, k, T, dt) -> (state, estimate)``: ``L`` the momentum
        (kg m^2/s), ``Ld`` the model's ``dL/dt`` (N m), ``applied`` the offset subtracted
        (unit U of the estimate), ``k`` (N m / U, nonzero), ``T`` the low-pass time constant (s),
        ``dt`` the sample period (s). All traced, shape ().
    """
    lp = low_pass()
    centred = bool(centred)

    def init(estimate0: ArrayLike = 0.0) -> ObserverState:
        e = jnp.asarray(estimate0)
        if not jnp.issubdtype(e.dtype, jnp.floating):
            e = e.astype(jnp.result_type(float))
        z = jnp.zeros_like(e)
        return ObserverState(L_prev=z, z_prev=z, lpf=lp.init(e), primed=jnp.zeros((), bool))

    def update(state: ObserverState, L, Ld, applied, k, T, dt):
        L, Ld, applied = (jnp.asarray(x) for x in (L, Ld, applied))
        z = applied + Ld / k
        z_mid = 0.5 * (z + state.z_prev) if centred else z
        raw = z_mid - (L - state.L_prev) / (dt * k)
        # Before the first difference exists the filter is fed its own output (the estimate holds);
        # both branches are finite, so the where is gradient-safe.
        x = jnp.where(state.primed, raw, state.lpf.y)
        lpf, est = lp.update(state.lpf, x, T, dt)
        return ObserverState(L_prev=L, z_prev=z, lpf=lpf, primed=jnp.ones((), bool)), est

    return Filter(init, update)


def balance_offset_observer(centred: bool = True) -> Filter:
    """Balance-offset observer, general form (eqs. 4.32-4.35 generalised; module docstring (*)).

    ``q_o_hat = LPF(a + (Ld - dL/dt)/k)``: the IMU's constant offset on ``q1`` (rad), from the
    controller's ``L`` (kg m^2/s) and ``Ld`` (N m) computed at ``q1_hat - a`` (``a`` the offset
    already subtracted, rad) and the sensitivity ``k = dLd/dq1`` (N m/rad,
    :func:`ld_q1_sensitivity`; ``m c g`` for the RWP).

    Returns ``Filter(init, update)``: ``init(q_o0=0.0)``;
    ``update(state, L, Ld, a, k, T, dt) -> (state, q_o_hat)`` (rad). Use ``q1_hat - q_o_hat`` in
    place of ``q1`` in the controller (Sec. 4.3).
    """
    return momentum_observer(centred)


def rwp_offset_observer(centred: bool = True) -> Filter:
    """Balance-offset observer of the RWP, literally eqs. 4.32-4.35: ``q_o = LPF(q1_hat - dM/dt)``.

    ``M = Tc^2 (q1d - G_omega q2d)`` (4.27) from the measured rates, ``dM/dt`` its backward
    difference at the controller rate, ``q1_hat`` the *raw* IMU angle (rad). With
    ``centred=True`` ``q1_hat`` is averaged over the last two samples (module docstring).

    Returns ``Filter(init, update)``: ``init(q_o0=0.0)``;
    ``update(state, q1_hat, q1d, q2d, Tc, G_omega, T, dt) -> (state, q_o_hat)``: ``q1_hat`` rad,
    ``q1d``, ``q2d`` rad/s, ``Tc`` s, ``G_omega`` (1), ``T`` s, ``dt`` s; ``q_o_hat`` rad.
    It is :func:`balance_offset_observer` with ``L = M``, ``Ld = q1_hat``, ``a = 0``, ``k = 1``.
    """
    core = momentum_observer(centred)

    def update(state, q1_hat, q1d, q2d, Tc, G_omega, T, dt):
        M = Tc**2 * (q1d - G_omega * q2d)  # 4.27
        return core.update(state, M, q1_hat, jnp.zeros_like(jnp.asarray(q1_hat)), 1.0, T, dt)

    return Filter(core.init, update)


def com_observer(centred: bool = True) -> Filter:
    """Centre-of-mass observer (eqs. 7.5-7.9): ``c_xo_hat = LPF(c_x_hat + (1/(m g)) dL/dt)``.

    Computed as ``LPF(b - (Ld - dL/dt)/(m g))`` from the controller's ``L`` (kg m^2/s) and ``Ld``
    (N m) evaluated with the CoM offset ``b`` (m) already subtracted (``control_law``'s
    ``cx_offset``): ``Ld = -m g (c_x_hat - b)`` (+ the rolling term, which cancels), so the raw
    value is ``c_x_hat + dL/dt/(m g)``, eq. 7.9.

    Returns ``Filter(init, update)``: ``init(c_xo0=0.0)``;
    ``update(state, L, Ld, b, m, g, T, dt) -> (state, c_xo_hat)``: ``m`` kg, ``g`` m/s^2,
    ``c_xo_hat`` m. Use ``c_x_hat - c_xo_hat`` in place of ``c_x`` (pass it as ``cx_offset``).
    """
    core = momentum_observer(centred)

    def update(state, L, Ld, b, m, g, T, dt):
        return core.update(state, L, Ld, b, -m * g, T, dt)

    return Filter(core.init, update)


def ld_q1_sensitivity(tree: DPModel, ctrl_params: Params, y, *, contact: str = "rolling",
                      mx=None) -> Array:
    """``k = dLd/dq1`` (N m/rad) of the controller's momentum-rate model at ``y = [q1, q2]``.

    ``Ld(q1) = -m g (c_x(q1, q2) + r q1 cos(alpha))`` exactly as ``control_law`` computes it
    (r = 0 for ``contact="point"``, alpha = 0 unless ``"slope"``), differentiated in forward mode;
    ``m g h`` with ``h`` the CoM height above the contact point (point) or circle centre
    (rolling). Positive for every upright machine here (5.3 N m/rad for idp upright).
    """
    p = ctrl_params
    if mx is None:
        mx = apply_params(tree, p)
    geo = dp_geometry(p)
    g = p.sim.gravity
    alpha = geo.alpha if contact == "slope" else jnp.zeros_like(geo.alpha)
    r = geo.r if contact in ("rolling", "slope") else jnp.zeros_like(geo.r)
    m = dyn.total_mass(mx)
    y = jnp.asarray(y)

    def Ld(q1):
        q, _ = dyn.dp_full_q(geo.r, jnp.stack([q1, y[1]]), jnp.zeros_like(y))
        c = planar.tree_com(mx, q)  # mjx.kinematics' CoM in closed form (physics.planar)
        return -m * g * (c[0] + r * q1 * jnp.cos(alpha))

    return jax.jvp(Ld, (y[0],), (jnp.ones_like(y[0]),))[1]
