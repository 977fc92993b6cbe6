"""The controller's model: H and C from MJX, explicit constraints, and the balance quantities.

Pure JAX functions of (model, params, q, qd) that the balance controller calls every control step;
they jit, vmap over designs and differentiate. Thesis equations:

* H, C: the joint-space inertia matrix and bias vector of the kinematic tree, from MJX itself
  (``qM`` via :func:`mujoco.mjx.full_m`, ``qfrc_bias``) (eqs. 4.1, 6.1, 7.2);
* G, g: explicit constraints qd = G yd, qdd = G ydd + g (6.2-6.3; Skippy: ``hopper_gq``);
* H_G = G^T H G, C_G = G^T (C + H g) (6.4-6.5), with the fictitious joint 0 (a slide along x
  between the ground and the robot, eqs. 4.8/6.13) as the first column of G;
* H_R (6.18) / H_alpha (6.33): H_G with m r cos(alpha) added to the (0,1) and (1,0) entries
  (alpha = 0: rolling; r = 0: the point-foot matrix H of 4.8);
* Y1, Y2, D (6.21-6.23), the linear velocity gain Gv = -D / (m H_R11) (6.28) and the toppling time
  constant Tc, Tc^2 = -H_R11 / (g H_R01): the rate at which the robot starts to fall with the
  actuated joint locked (Sec. 4.1); H_R01 = -m h with h the CoM's height above the circle's centre,
  so this is Tc^2 = I_contact / (m g h), exact in any configuration;
* the RWP constants of eqs. 4.24-4.29 (H11 = m c g Tc^2, G_omega = -H12 / H11, Y1, Y2).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from skippy_jax._compat import mjx

from skippy_jax.dp.model import DPModel, apply_params, build_tree, dp_geometry
from skippy_jax.physics.balance import (  # noqa: F401  (the DP controller model's vocabulary)
    Balance, balance_quantities, com, contact_matrix, reduce, total_mass, tree_data, tree_H_C)
from skippy_jax.params import Params
from skippy_jax.physics import planar


# --------------------------------------------------------------------------------------------
# Double pendulum family
# --------------------------------------------------------------------------------------------


def dp_full_q(r, qbar, qbard):
    """Full tree coordinates [q0, q_r, q1, q2] from the independent [q1, q2] (q_r = -r q1, 6.2)."""
    z = jnp.zeros_like(qbar[0])
    q = jnp.stack([z, -r * qbar[0], qbar[0], qbar[1]])
    qd = jnp.stack([z, -r * qbard[0], qbard[0], qbard[1]])
    return q, qd


def dp_G(r):
    """Explicit constraint matrix (4 x 3): columns joint 0, q1, q2; rows q0, q_r, q1, q2 (6.2)."""
    one, z = jnp.ones_like(r), jnp.zeros_like(r)
    return jnp.array([[one, z, z], [z, -r, z], [z, one, z], [z, z, one]])


class DPControllerModel(NamedTuple):
    """Everything the balance controller needs at one instant (a pytree of arrays)."""

    HG: jax.Array  # (3, 3) kg m^2 / kg m / kg, eq. 6.13 (joint 0, q1, q2)
    CG: jax.Array  # (3,) N / N m, eq. 6.13
    m: jax.Array  # () kg, total mass
    com: jax.Array  # (2,) m, CoM (x, y) in the world frame
    com_vel: jax.Array  # (2,) m/s
    bal: Balance


@functools.partial(jax.jit, static_argnums=0, static_argnames="contact")
def dp_controller_model(tree: DPModel, p: Params, qbar, qbard, *, contact: str = "rolling",
                        mx: mjx.Model | None = None) -> DPControllerModel:
    """H_G, C_G and the balance quantities of a double pendulum at (q1, q2, q1d, q2d).

    ``contact``: "rolling" uses H_R (the flat-ground rolling controller, 6.18), "slope" uses
    H_alpha with the model's slope (6.33), "point" uses H of eq. 4.8 (the model should then have
    r = 0). ``mx`` may be passed when the caller already applied the parameters.
    """
    if mx is None:
        mx = apply_params(tree, p)
    geo = dp_geometry(p)
    q, qd = dp_full_q(geo.r, qbar, qbard)
    G = dp_G(geo.r)
    # G' H G and G' C of MJX's qM and qfrc_bias in closed form, without forming H (physics.planar)
    HG, CG = planar.tree_reduced(mx, q, qd, G, jnp.zeros_like(q))
    m = total_mass(mx)
    alpha = geo.alpha if contact == "slope" else jnp.zeros_like(geo.alpha)
    r = geo.r if contact in ("rolling", "slope") else jnp.zeros_like(geo.r)
    HX = contact_matrix(HG, m, r, alpha)
    c = planar.tree_com(mx, q)
    # CoM velocity from momentum: p0 = m cx_dot = H_G0 . yd (4.9 / 6.14)
    yd = jnp.stack([jnp.zeros_like(qbard[0]), qbard[0], qbard[1]])
    vx = (HG[0] @ yd) / m
    cz_dot = jax.jvp(lambda qq: planar.tree_com(mx, qq)[1], (q,), (qd,))[1]
    return DPControllerModel(HG=HG, CG=CG, m=m, com=c, com_vel=jnp.stack([vx, cz_dot]),
                             bal=balance_quantities(HX, m, p.sim.gravity))


def dp_com_x_contact(tree: DPModel, p: Params, q1, q2, mx=None):
    """c_x + r q1 cos(alpha): the CoM's horizontal offset from the contact point (6.30), m."""
    if mx is None:
        mx = apply_params(tree, p)
    geo = dp_geometry(p)
    q, qd = dp_full_q(geo.r, jnp.stack([q1, q2]), jnp.zeros(2, dtype=jnp.result_type(q1, float)))
    return planar.tree_com(mx, q)[0] + geo.r * q1 * jnp.cos(geo.alpha)


def dp_balanced_lean(tree: DPModel, p: Params, q2=0.0, iters: int = 12, mx=None):
    """The balanced lean q1 (rad) with the actuated joint at q2: CoM above the contact point.

    Newton's method with a fixed iteration count (differentiable, vmappable); converges in a few
    steps from q1 = 0 for every machine here (|q1| < 0.1 rad).
    """
    if mx is None:
        mx = apply_params(tree, p)
    q2 = jnp.asarray(q2, dtype=jnp.result_type(p.contact.radius))
    f = lambda q1: dp_com_x_contact(tree, p, q1, q2, mx=mx)  # noqa: E731
    def newton(_, q1):
        val, der = jax.jvp(f, (q1,), (jnp.ones_like(q1),))
        return q1 - val / der

    # fixed trip count: lowers to a scan, so reverse-mode differentiation works
    return jax.lax.fori_loop(0, iters, newton, jnp.zeros_like(q2))


class DPInfo(NamedTuple):
    mass: jax.Array  # kg
    com: jax.Array  # (2,) m, at the balanced reference configuration
    lean_q1: jax.Array  # rad, balanced lean with q2 = 0
    Tc: jax.Array  # s, at the balanced reference configuration (the thesis's Tc*)
    Tc_upright: jax.Array  # s, at q1 = q2 = 0
    Gv: jax.Array  # m, at the balanced reference configuration
    Gv_upright: jax.Array  # m, at q1 = q2 = 0 (Table 6.2)
    G_omega: jax.Array  # (), -H12/H11 of the point model at q = 0 (eq. 4.24; RWP)
    mc: jax.Array  # kg m, m * c_y at q = 0 (Table 4.1)
    Y1: jax.Array
    Y2: jax.Array
    D: jax.Array


def dp_info(tree: DPModel, p: Params, contact: str = "slope") -> DPInfo:
    """Physical properties at the reference configuration (the ``skippy info`` numbers).

    The reference configuration is the balanced one with q2 = 0 (on a slope q1 = ``lean_q1``,
    Table 6.4); ``contact="slope"`` uses H_alpha, which equals H_R on flat ground.
    """
    mx = apply_params(tree, p)
    dtype = jnp.result_type(p.contact.radius)
    z = jnp.zeros((), dtype)
    lean = dp_balanced_lean(tree, p, z, mx=mx)
    ref = dp_controller_model(tree, p, jnp.stack([lean, z]), jnp.zeros(2, dtype), contact=contact, mx=mx)
    up = dp_controller_model(tree, p, jnp.stack([z, z]), jnp.zeros(2, dtype), contact=contact, mx=mx)
    HG = up.HG
    G_omega = -HG[1, 2] / HG[1, 1]
    mc = up.m * up.com[1]
    return DPInfo(mass=ref.m, com=ref.com, lean_q1=lean, Tc=ref.bal.Tc, Tc_upright=up.bal.Tc,
                  Gv=ref.bal.Gv, Gv_upright=up.bal.Gv, G_omega=G_omega, mc=mc, Y1=ref.bal.Y1,
                  Y2=ref.bal.Y2, D=ref.bal.D)


class RWPConstants(NamedTuple):
    """Constants of the RWP special case (eqs. 4.24-4.29), from the model at q = 0."""

    Tc: jax.Array  # s
    G_omega: jax.Array  # ()
    mcg: jax.Array  # N m, m c g
    H11: jax.Array  # kg m^2, = m c g Tc^2 (4.24)
    H12: jax.Array  # kg m^2, = H21 = H22 = -G_omega H11 (4.24)
    Y1: jax.Array  # -1 / (Tc^2 G_omega) (4.29)
    Y2: jax.Array  # 1 / G_omega (4.29)


def rwp_constants(tree: DPModel, p: Params) -> RWPConstants:
    mx = apply_params(tree, p)
    dtype = jnp.result_type(p.contact.radius)
    z2 = jnp.zeros(2, dtype)
    cm = dp_controller_model(tree, p, z2, z2, contact="point", mx=mx)
    H11, H12 = cm.HG[1, 1], cm.HG[1, 2]
    mcg = cm.m * cm.com[1] * p.sim.gravity
    Tc = jnp.sqrt(H11 / mcg)
    Gw = -H12 / H11
    return RWPConstants(Tc=Tc, G_omega=Gw, mcg=mcg, H11=H11, H12=H12, Y1=-1.0 / (Tc**2 * Gw), Y2=1.0 / Gw)


__all__ = [
    "tree_data", "tree_H_C", "reduce", "contact_matrix", "balance_quantities", "Balance",
    "dp_full_q", "dp_G", "dp_controller_model", "DPControllerModel", "dp_balanced_lean", "dp_info",
    "DPInfo", "rwp_constants", "RWPConstants", "build_tree", "dp_com_x_contact",
]
