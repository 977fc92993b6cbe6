"""Skippy 2D's controller model and ``skippy info`` numbers (eqs. 7.1-7.4 with 6.13-6.28).

The balance controller of Ch.7 uses two independent variables, the foot angle q4 (passive) and the
nut displacement q10 (actuated), with the ankle treated as rigid (q5 fixed) and q1 = q2 = 0
(eq. 7.1). For the balance quantities we keep thesis joint 1 (the contact point's x coordinate) as
the fictitious joint 0 of eq. 6.13, so the reduced matrix has rows/columns (q1, q4, q10):
G_c = G[:, (q1, q4, q10)] of ``hopper_gq``, H_G = G_c^T H G_c, C_G = G_c^T (C + H g), and
H_R = H_G + m rtoe in (0,1)/(1,0) (6.18). Gv is then in m/m (q10 is a length).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.physics import balance as dyn
from skippy_jax.skippy.kinematics import hopper_gq
from skippy_jax.params import Params, shipped_section
from skippy_jax.skippy.model import balanced_q, skippy_H_C, skippy_tree_model, tree_com, tree_geometry
from skippy_jax._compat import mjx

# m, the leg-angle command of the Sec. 7.4 experiment: models/skippy2d.toml hop.q10_ref as shipped
REFERENCE_Q10 = shipped_section("skippy2d", "hop")["q10_ref"]
COLS = jnp.array([0, 3, 9])  # thesis joints 1, 4, 10 (0-based)


class SkippyControllerModel(NamedTuple):
    HG: jax.Array  # (3, 3) rows/cols (q1 as joint 0, q4, q10)
    CG: jax.Array  # (3,)
    m: jax.Array  # () kg
    com: jax.Array  # (2,) m
    bal: dyn.Balance
    h5: jax.Array  # (2,): the ankle column (x momentum, angular momentum about the contact) per q5'


def apply_tree_params(mx, p: Params):
    """Skippy's tree MJX model with every design number set from ``p`` (traced: vmap/grad flow).

    Sets body_pos, body_quat (the lever's and torso's fixed A3 rotations), body_ipos, body_mass,
    body_inertia and gravity from :func:`skippy_model.tree_geometry`. The tree has no constraints,
    so the derived fields MJX does not recompute (invweight0, subtreemass, dof_M0) are unused by the
    smooth stages the controller model runs.
    """
    g = tree_geometry(p)
    dt = mx.body_pos.dtype
    z = jnp.zeros((10, 1), dt)
    pos = jnp.concatenate([g.pos[:, :1], z, g.pos[:, 1:]], axis=1).astype(dt)
    ipos = jnp.concatenate([g.com[:, :1], z, g.com[:, 1:]], axis=1).astype(dt)
    h = 0.5 * g.rot  # rotation about -y (the MJCF's axisangle="0 -1 0 rot")
    quat = jnp.stack([jnp.cos(h), jnp.zeros_like(h), -jnp.sin(h), jnp.zeros_like(h)], axis=1).astype(dt)
    grav = jnp.stack([jnp.zeros((), dt), jnp.zeros((), dt), -jnp.asarray(p.sim.gravity, dt)])
    return mx.replace(
        body_pos=mx.body_pos.at[1:].set(pos), body_quat=mx.body_quat.at[1:].set(quat),
        body_ipos=mx.body_ipos.at[1:].set(ipos), body_mass=mx.body_mass.at[1:].set(g.mass.astype(dt)),
        body_inertia=mx.body_inertia.at[1:].set(jnp.repeat(g.inertia[:, None], 3, axis=1).astype(dt)),
        opt=mx.opt.replace(gravity=grav))


def skippy_controller_model(mx, p: Params, q, qd) -> SkippyControllerModel:
    """H_G, C_G and the balance quantities at a full (10,) configuration (made consistent first)."""
    rtoe = p.contact.radius
    q, qd, G, g = hopper_gq(q, qd, p.kine, rtoe=rtoe)
    Gc = G[:, jnp.array([0, 2, 4])]  # G's columns are the independents (1, 2, 4, 5, 10)
    H, C = skippy_H_C(mx, q, qd)
    HG, CG = dyn.reduce(H, C, Gc, g)
    m = jnp.sum(mx.body_mass)
    HX = dyn.contact_matrix(HG, m, rtoe, jnp.zeros_like(rtoe))
    G5 = G[:, 3]  # the q5 column: p_x and L change by these per unit q5' (rows as HG's q1, q4)
    h5 = jnp.stack([Gc[:, 0] @ H @ G5, Gc[:, 1] @ H @ G5])
    return SkippyControllerModel(HG=HG, CG=CG, m=m, com=tree_com(mx, q),
                                 bal=dyn.balance_quantities(HX, m, p.sim.gravity), h5=h5)


def info(p: Params) -> dict:
    """``skippy info`` for skippy2d at the balanced reference (q10 = 0.048 m, q5 = 0)."""
    mj = skippy_tree_model(p)
    mx = mjx.put_model(mj)

    @jax.jit
    def run(p):
        mx_p = apply_tree_params(mx, p)
        q = balanced_q(mx_p, p.kine, jnp.asarray(REFERENCE_Q10), 0.0, p.contact.radius)
        cm = skippy_controller_model(mx_p, p, q, jnp.zeros(10))
        return q, cm

    q, cm = run(p)
    f = lambda x: np.asarray(x).tolist()  # noqa: E731
    return {
        "machine": p.machine,
        "mass": f(cm.m),
        "com": f(cm.com),
        "Tc": f(cm.bal.Tc),
        "Gv": f(cm.bal.Gv),
        "G_omega": None,
        "lean_q1": f(q[3]),
        "reference_q": f(q),
        "reference_q10": REFERENCE_Q10,
        "Y1": f(cm.bal.Y1),
        "Y2": f(cm.bal.Y2),
        "D": f(cm.bal.D),
        "hip_angle_q67": f(q[5] + q[6]),
        "units": {"mass": "kg", "com": "m", "Tc": "s", "Gv": "m/m (q10 is a length)",
                  "lean_q1": "rad (the foot angle q4 at balance, thesis y1)"},
        "note": "G_omega is an RWP quantity (eq. 4.24); Skippy's reference is balanced at q10 = 0.048 m",
    }
