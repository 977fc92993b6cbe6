"""The balance quantities shared by every machine (eqs. 4.3-4.22, 6.4-6.5, 6.13-6.28, 7.2-7.4).

* H, C: the joint-space inertia matrix and bias vector of a kinematic tree, from MJX itself
  (``qM`` via :func:`mujoco.mjx.full_m`, ``qfrc_bias``) (eqs. 4.1, 6.1, 7.2);
* H_G = G^T H G, C_G = G^T (C + H g) (6.4-6.5, 7.3-7.4) for explicit constraints qd = G yd;
* H_R (6.18) / H_alpha (6.33): H_G with m r cos(alpha) added to the (0,1) and (1,0) entries;
* Y1, Y2, D (6.21-6.23), Gv = -D / (m H_R11) (6.28) and Tc, Tc^2 = -H_R11 / (g H_R01);
* the pole-placement gains of the control law (4.16-4.18).

Both families use these: :mod:`skippy_jax.dp.dynamics` (the double pendulums' G of 6.2) and
:mod:`skippy_jax.skippy.info` (Skippy's G from ``hopper6gq``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from skippy_jax._compat import mjx


# --------------------------------------------------------------------------------------------
# H and C from MJX
# --------------------------------------------------------------------------------------------


def tree_data(mx: mjx.Model, q: jax.Array, qd: jax.Array) -> mjx.Data:
    """MJX smooth stages on the tree: kinematics, CoM, composite inertia, velocities, RNE.

    No collision, constraint or factorisation stage runs: the tree has none, and its H is singular
    on flat ground (q0 and q_r are parallel slides) until G reduces it.
    """
    d = mjx.make_data(mx)
    d = d.replace(qpos=q.astype(d.qpos.dtype), qvel=qd.astype(d.qvel.dtype))
    d = mjx.kinematics(mx, d)
    d = mjx.com_pos(mx, d)
    d = mjx.crb(mx, d)
    d = mjx.com_vel(mx, d)
    d = mjx.rne(mx, d)
    return d


def tree_H_C(mx: mjx.Model, q: jax.Array, qd: jax.Array):
    """(H, C, data): H (nv, nv) = MJX ``qM`` as a dense matrix, C (nv,) = ``qfrc_bias``."""
    d = tree_data(mx, q, qd)
    return mjx.full_m(mx, d), d.qfrc_bias, d


def total_mass(mx: mjx.Model) -> jax.Array:
    return jnp.sum(mx.body_mass)


def mass_center(m: jax.Array, x: jax.Array) -> jax.Array:
    """The mass-weighted mean sum_b m_b x_b / sum_b m_b of per-body points (or velocities) ``x``
    (nb, k) with masses ``m`` (nb,): the CoM, written once for every model of both families."""
    return jnp.sum(m[:, None] * x, axis=0) / jnp.sum(m)


def com(mx: mjx.Model, d: mjx.Data) -> jax.Array:
    """Whole-robot CoM (x, z) in the world (m), from the body masses and CoM positions."""
    return mass_center(mx.body_mass, d.xipos)[jnp.array([0, 2])]


# --------------------------------------------------------------------------------------------
# Reduction and balance quantities (shared by every machine)
# --------------------------------------------------------------------------------------------


def reduce(H, C, G, g):
    """H_G = G^T H G and C_G = G^T (C + H g) (eqs. 6.4-6.5, 7.3-7.4)."""
    return G.T @ H @ G, G.T @ (C + H @ g)


def contact_matrix(HG, m, r, alpha):
    """H_alpha (6.33): H_G with m r cos(alpha) added to entries (0,1) and (1,0).

    alpha = 0 gives H_R (6.18); r = 0 gives the point-foot H of eq. 4.8.
    """
    k = m * r * jnp.cos(alpha)
    return HG.at[0, 1].add(k).at[1, 0].add(k)


class Balance(NamedTuple):
    """Configuration-dependent balance quantities (eqs. 6.21-6.23, 6.28)."""

    HX: jax.Array  # (3, 3) H_R / H_alpha / H, rows and columns (joint 0, passive, actuated)
    D: jax.Array  # (), D = H01 H12 - H11 H02 (6.23)
    Y1: jax.Array  # (), 1/(kg m^2) * ..., Y1 = H01 / D (6.22)
    Y2: jax.Array  # (), Y2 = H11 / (g D) (6.22)
    Gv: jax.Array  # () m (m/rad for Skippy's prismatic q10), Gv = -D / (m H11) (6.28)
    Tc: jax.Array  # () s, Tc^2 = -H11 / (g H01)


def balance_quantities(HX, m, gravity) -> Balance:
    """Y1, Y2, D, Gv and Tc from the contact matrix (H_R or H_alpha).

    D = 0 (Gv = 0) means the robot is physically unable to balance (Sec. 6.1.5): Y1 and Y2 are
    then infinite; the controller checks ``D`` and reports it (it never divides blindly).
    """
    H01, H02, H11, H12 = HX[0, 1], HX[0, 2], HX[1, 1], HX[1, 2]
    D = H01 * H12 - H11 * H02
    Gv = -D / (m * H11)
    # Tc^2 = H11 / (m g h) with h = -H01/m the CoM height above the rolling centre; clamp so a CoM
    # at or below the centre (no toppling) gives a huge Tc rather than a NaN (gradient-safe).
    h_mg = jnp.maximum(-H01 * gravity, 1e-12)
    Tc = jnp.sqrt(H11 / h_mg)
    return Balance(HX=HX, D=D, Y1=H01 / D, Y2=H11 / (gravity * D), Gv=Gv, Tc=Tc)


def solve_law(HX, CG, Lddd, gravity):
    """(tau, q_passive'', q_actuated'') from the law's three equations (4.22 / 6.27), in closed form.

    The equations are A [tau, qdd_p, qdd_a] = b with A = [[0, H01, H02], [0, H11, H12],
    [-1, H21, H22]] and b = [-Lddd / g - C0, -C1, -C2]. The first two rows do not involve tau, and
    their determinant is D (6.23). So the accelerations are Cramer's rule on that 2x2 system, and
    tau is the third row. This is what ``jnp.linalg.solve(A, b)`` returns, to round-off. It has
    no pivoting and no batched LAPACK call: under ``vmap`` on a GPU, it is a few fused multiplies.
    D = 0 (unable to balance, Sec. 6.1.5) gives infinities, as the LU solve did.
    """
    H01, H02, H11, H12 = HX[0, 1], HX[0, 2], HX[1, 1], HX[1, 2]
    b0, b1 = -Lddd / gravity - CG[0], -CG[1]
    D = H01 * H12 - H11 * H02
    qdd_p = (b0 * H12 - H02 * b1) / D
    qdd_a = (H01 * b1 - H11 * b0) / D
    tau = HX[2, 1] * qdd_p + HX[2, 2] * qdd_a + CG[2]
    return tau, qdd_p, qdd_a


# --------------------------------------------------------------------------------------------
# Pole placement (4.16-4.18)
# --------------------------------------------------------------------------------------------


def pole_coefficients(l1, l2, l3, l4):
    """a0..a3 of the closed-loop characteristic polynomial (4.18)."""
    a0 = l1 * l2 * l3 * l4
    a1 = -(l1 * l2 * l3 + l1 * l2 * l4 + l1 * l3 * l4 + l2 * l3 * l4)
    a2 = l1 * l2 + l1 * l3 + l1 * l4 + l2 * l3 + l2 * l4 + l3 * l4
    a3 = -(l1 + l2 + l3 + l4)
    return a0, a1, a2, a3


def gains(bal: Balance, l1, l2, l3, l4):
    """(kdd, kd, kL, kq) of the control law 4.16 by pole placement (4.17)."""
    a0, a1, a2, a3 = pole_coefficients(l1, l2, l3, l4)
    return -a3, -a2 + a0 * bal.Y2 / bal.Y1, -a1, -a0 / bal.Y1
