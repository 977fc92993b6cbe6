"""The reaction-wheel pendulum's special-case balance controller (Sec. 4.2, eqs. 4.23-4.31).

The RWP's wheel has its CoM on its axis, so (4.24) ``H11 = m c g Tc^2`` and
``H12 = H21 = H22 = -G_omega H11`` are constants and the controller needs no dynamics software:
with ``M = L/(m c g)`` the state is (4.27-4.28, small ``q1``, ``q1d^2`` neglected)

    M = Tc^2 (q1d - G_omega q2d),   M' = q1,   M'' = q1d,   M''' = q1dd,

the control law is the general one in these units (4.30),

    M''' = k_dd M'' + k_d M' + k_M M + k_q (q2 - u),

with the pole-placement gains of 4.17 for ``Y1 = -1/(Tc^2 G_omega)``, ``Y2 = 1/G_omega``
(4.29), ``k_M = k_L``, and the output is (4.31)

    q2dd = (m c g sin(q1) - H11 M''') / H12,      tau2 = H21 M''' + H22 q2dd.

Poles: ``lambda1 = -1/Tc`` (the RWP's Tc is configuration-independent), ``lambda2 = lambda3 =
-1/Tc*`` (or ``lam23``), ``lambda4 = control.lambda4``; Tc* is ``control.Tc_star`` of the model
file (0.182 s in ``models/rwp.toml``, Table 4.1) or, when that is 0, the model's Tc.

The constants come from :func:`skippy_jax.dp.dynamics.rwp_constants` (the model at q = 0) -- or are
passed in precomputed (``consts``), which is what makes the controller free of any per-step
dynamics computation. :func:`control_law` has the role and the signature of
:func:`skippy_jax.dp.control.control_law`, so a rollout can use either (it returns the same
:class:`~skippy_jax.dp.control.ControlOutput`, with ``L = m c g M`` etc. in the general units).
Relation to the general controller: for the RWP the general ``L`` equals ``m c g M`` exactly,
``Ld = m c g sin(q1)`` vs ``m c g q1``, ``Ldd = m c g cos(q1) q1d`` vs ``m c g q1d``,
``Y1, Y2, Tc`` vary with ``cos(q1)``: the two controllers agree to first order in the state
(``tests/test_rwp.py`` checks that their torques differ at third order in the state, second
order relative to the torque).
"""

from __future__ import annotations

import jax.numpy as jnp

from skippy_jax.dp import dynamics as dyn
from skippy_jax.dp.control import ControlOutput
from skippy_jax.physics.balance import pole_coefficients
from skippy_jax.dp.model import DPModel
from skippy_jax.params import Params

__all__ = ["constants", "rwp_gains", "control_law", "make_control_law", "tc_star"]


def constants(tree: DPModel, ctrl_params: Params) -> dyn.RWPConstants:
    """The RWP constants (Tc, G_omega, m c g, H11, H12, Y1, Y2; eqs. 4.24-4.29) of the model at q = 0."""
    return dyn.rwp_constants(tree, ctrl_params)


def tc_star(ctrl_params: Params, consts: dyn.RWPConstants):
    """Tc* (s): ``control.Tc_star`` when set (> 0), else the model's Tc (4.25)."""
    given = ctrl_params.control.Tc_star
    return jnp.where(given > 0, given, consts.Tc)


def rwp_gains(consts: dyn.RWPConstants, l1, l2, l3, l4):
    """(k_dd, k_d, k_M, k_q) of 4.30: the gains 4.17 with the RWP's Y1, Y2 (4.29).

    Units (M in s rad, M' rad, M'' rad/s, M''' rad/s^2): k_dd 1/s, k_d 1/s^2, k_M 1/s^3 and
    k_q = -a0/Y1 1/s^2 (a0 in 1/s^4, Y1 = -1/(Tc^2 G_omega) in 1/s^2).
    """
    a0, a1, a2, a3 = pole_coefficients(l1, l2, l3, l4)
    return -a3, -a2 + a0 * consts.Y2 / consts.Y1, -a1, -a0 / consts.Y1


def control_law(tree: DPModel, ctrl_params: Params, y, yd, u, Tc_star, *, contact: str = "point",
                mx=None, lam23=None, cx_offset=0.0, consts: dyn.RWPConstants | None = None
                ) -> ControlOutput:
    """One evaluation of the RWP controller (4.27-4.31) at the measured state.

    Same arguments as :func:`skippy_jax.dp.control.control_law`: ``y, yd`` measured [q1, q2]
    (rad) and rates (rad/s), ``u`` the controller input of 4.19 (rad), ``Tc_star`` (s, the
    lambda2 = lambda3 = -1/Tc* poles unless ``lam23`` is given, 1/s). ``contact`` must be
    ``"point"`` (the RWP pivots on a point); ``mx`` is accepted for signature compatibility and
    unused. ``cx_offset`` (m) is the CoM observer's estimate (7.8): ``M' = -c_x/c`` becomes
    ``q1 + cx_offset m / (m c)``. ``consts`` (:func:`constants`) avoids recomputing the model
    constants at each call (they are evaluated from ``ctrl_params`` when ``None``).

    Returns a :class:`~skippy_jax.dp.control.ControlOutput` with ``tau`` (N m) and ``qdd``
    (rad/s^2) of 4.31, ``L = m c g M``, ``Ld = m c g M'``, ``Ldd = m c g M''`` (the general
    controller's units), ``D = H01 H12 - H11 H02 = -m c H12`` (H02 = 0), ``Tc`` and ``cx``.
    """
    del mx
    if contact != "point":
        raise ValueError(f"rwp.control_law: contact = {contact!r} is not valid: the RWP controller "
                         f"(Sec. 4.2) pivots on a point, must be 'point'")
    p = ctrl_params
    k = constants(tree, p) if consts is None else consts
    g = p.sim.gravity
    m = p.body1.mass + p.body2.mass
    mc = k.mcg / g
    q1, q2 = y[0], y[1]
    q1d, q2d = yd[0], yd[1]
    M = k.Tc**2 * (q1d - k.G_omega * q2d)  # 4.27
    Md = q1 + cx_offset * m / mc  # 4.28 (with the CoM offset of 7.8: Ld = -m g (c_x - cx_offset))
    Mdd = q1d  # 4.28
    l1 = -1.0 / k.Tc
    l23 = -1.0 / Tc_star if lam23 is None else lam23
    kdd, kd, kM, kq = rwp_gains(k, l1, l23, l23, p.control.lambda4)
    Mddd = kdd * Mdd + kd * Md + kM * M + kq * (q2 - u)  # 4.30
    H11, H12 = k.H11, k.H12
    q2dd = (k.mcg * jnp.sin(q1) - H11 * Mddd) / H12  # 4.31
    tau = H12 * Mddd + H12 * q2dd  # 4.31, H21 = H22 = H12 (4.24)
    D = -mc * H12
    one = jnp.ones_like(tau)
    fields = dict(tau=tau, qdd=q2dd, L=k.mcg * M, Ld=k.mcg * Md, Ldd=k.mcg * Mdd, D=D * one,
                  Tc=k.Tc * one, cx=-(k.mcg / (m * g)) * Md)
    if "lean" in ControlOutput._fields:
        # the CoM's angle about the pivot from the vertical, arctan2(c_x, c_y) = -q1 (CoM at c)
        fields["lean"] = -q1 * one
    return ControlOutput(**fields)


def make_control_law(consts: dyn.RWPConstants):
    """:func:`control_law` with its constants bound: a drop-in for ``dp.control.control_law``.

    Build it inside the traced function (``consts`` are traced arrays)::

        law = rwp.make_control_law(rwp.constants(tree, pc))
        out = law(tree, pc, y, yd, u, Ts, contact="point", mx=mxc, lam23=lam23)
    """

    def law(tree, ctrl_params, y, yd, u, Tc_star, **kw):
        return control_law(tree, ctrl_params, y, yd, u, Tc_star, consts=consts, **kw)

    return law
