"""Featherstone's balance controller and its rolling / slope extensions (eqs. 4.3-4.22, 6.7-6.33).

The controller runs on its *own* model (``ctrl_params``), which may differ from the plant's: the
point-foot controller is the plant's model with r = 0 (Fig. 6.3), the flat rolling controller the
plant's with slope 0 (Fig. 6.15). Every control step it evaluates H_G, C_G and the contact matrix
(H, H_R or H_alpha) at the measured state, the gains Y1, Y2 (6.22) and pole-placement gains
(4.17-4.18) from the configuration-dependent Tc, and outputs the actuated joint's torque and
acceleration (4.22 / 6.27).

Pole strategy (Sec. 5.2 / 6.1.2): lambda1 = -1/Tc(q) in the current configuration,
lambda2 = lambda3 = -1/Tc* (or ``control.lambda23`` when set), lambda4 = ``control.lambda4``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from skippy_jax.dp import dynamics as dyn
from skippy_jax.physics.balance import gains, solve_law
from skippy_jax.dp.model import DPModel, apply_params, dp_geometry
from skippy_jax.params import ParamError, Params


class ControlOutput(NamedTuple):
    tau: jax.Array  # () N m, actuated-joint torque (4.22 / 6.27)
    qdd: jax.Array  # () rad/s^2, actuated-joint acceleration
    L: jax.Array  # () kg m^2/s, angular momentum about the contact (6.11)
    Ld: jax.Array  # () N m (6.30)
    Ldd: jax.Array  # () N m/s (6.20)
    D: jax.Array  # () D of eq. 6.23 (0: unable to balance)
    Tc: jax.Array  # () s, current toppling time constant
    cx: jax.Array  # () m, CoM x (world)
    lean: jax.Array  # () rad, angle of the CoM about the contact point from the vertical


def control_law(tree: DPModel, ctrl_params: Params, y, yd, u, Tc_star, *, contact: str = "rolling",
                mx=None, lam23=None, cx_offset=0.0) -> ControlOutput:
    """One evaluation of the balance controller at the measured state.

    y, yd: measured [q1, q2] and rates; u: the controller input of eq. 4.19 (rad); Tc_star (s).
    ``cx_offset`` (m) is subtracted from the model's CoM x (the CoM observer's estimate, 7.8).
    """
    p = ctrl_params
    if mx is None:
        mx = apply_params(tree, p)
    geo = dp_geometry(p)
    g = p.sim.gravity
    cm = dyn.dp_controller_model(tree, p, y, yd, contact=contact, mx=mx)
    HX, CG, m, bal = cm.bal.HX, cm.CG, cm.m, cm.bal
    alpha = geo.alpha if contact == "slope" else jnp.zeros_like(geo.alpha)
    r = geo.r if contact in ("rolling", "slope") else jnp.zeros_like(geo.r)
    cx = cm.com[0] - cx_offset
    L = HX[1, 1] * yd[0] + HX[1, 2] * yd[1]  # 6.11
    Ld = -m * g * (cx + r * y[0] * jnp.cos(alpha))  # 6.8 / 6.30
    Ldd = -g * (HX[0, 1] * yd[0] + HX[0, 2] * yd[1])  # 6.20
    l1 = -1.0 / bal.Tc
    l23 = -1.0 / Tc_star if lam23 is None else lam23
    kdd, kd, kL, kq = gains(bal, l1, l23, l23, p.control.lambda4)
    Lddd = kdd * Ldd + kd * Ld + kL * L + kq * (y[1] - u)  # 4.16 / 6.24
    tau, _, qdd = solve_law(HX, CG, Lddd, g)  # [tau2, q1dd, q2dd] (6.27)
    # the fall indicator: the CoM's angle about the contact point (q1 itself is the wheel's roll
    # angle on the stick-on-a-wheel, so it is no measure of falling)
    rg = geo.r
    lean = jnp.arctan2(cm.com[0] + rg * y[0] * jnp.cos(geo.alpha), cm.com[1] + rg * y[0] * jnp.sin(geo.alpha))
    return ControlOutput(tau=tau, qdd=qdd, L=L, Ld=Ld, Ldd=Ldd, D=bal.D, Tc=bal.Tc, cx=cx, lean=lean)


def controller_params(plant_params: Params, kind: str) -> tuple[Params, str]:
    """The controller's own model for ``kind`` (DESIGN.md ``--controller`` values).

    point: the plant's model with r = 0 and no slope term; rolling: flat-ground rolling (H_R);
    slope: H_alpha with the plant's slope; rwp uses the point model at the pivot.
    """
    if kind == "point" or kind == "rwp":
        return plant_params.set("contact.radius", 0.0), "point"
    if kind == "rolling":
        return plant_params, "rolling"
    if kind == "slope":
        return plant_params, "slope"
    raise ParamError(f"controller = {kind!r} is unknown: must be one of 'rwp', 'point', 'rolling', 'slope'")


@functools.partial(jax.jit, static_argnames=("tree", "contact"))
def _dp_info_jit(tree: DPModel, ctrl_params: Params, contact: str):
    """:func:`dyn.dp_info` compiled once per tree structure (an eager call recompiles its scans)."""
    return dyn.dp_info(tree, ctrl_params, contact=contact)


def check_can_balance(tree: DPModel, ctrl_params: Params, contact: str):
    """Raise a clear error when D = 0 at the balanced reference (Gv = 0, Sec. 6.1.5)."""
    import numpy as np

    info = _dp_info_jit(tree, ctrl_params, contact)
    gv = float(np.asarray(info.Gv))
    if abs(gv) < 2e-5:
        raise ParamError(
            f"{ctrl_params.source}: contact.radius = {float(np.asarray(ctrl_params.contact.radius)):g} m gives "
            f"Gv = {gv:.2e} m (D = {float(np.asarray(info.D)):.2e}): the robot is physically unable to "
            f"balance (Sec. 6.1.5); choose a radius with |Gv| >= 2e-5 m (e.g. away from 0.1055 m for rolling_dp)")
    return info


def tc_star(tree: DPModel, ctrl_params: Params, contact: str):
    """Tc* (s): ``control.Tc_star`` if set (> 0), else Tc of the controller model at its balanced
    reference (q2 = 0, Sec. 5.2). Differentiable in the design parameters."""
    info = dyn.dp_info(tree, ctrl_params, contact=contact)
    given = ctrl_params.control.Tc_star
    return jnp.where(given > 0, given, info.Tc)
