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
from skippy_jax.physics import mjx_planar as MP
from skippy_jax.physics import planar as PL
from skippy_jax.physics.planar import tree_reduced
from skippy_jax.skippy.model import BODIES, balanced_q, loop_points, skippy_tree_model, tree_geometry
from skippy_jax._compat import mjx

# m, the leg-angle command of the Sec. 7.4 experiment: models/skippy2d.toml hop.q10_ref as shipped
REFERENCE_Q10 = shipped_section("skippy2d", "hop")["q10_ref"]


class SkippyControllerModel(NamedTuple):
    HG: jax.Array  # (3, 3) rows/cols (q1 as joint 0, q4, q10)
    CG: jax.Array  # (3,)
    m: jax.Array  # () kg
    com: jax.Array  # (2,) m
    bal: dyn.Balance
    h5: jax.Array  # (2,): the ankle column (x momentum, angular momentum about the contact) per q5'


def tree_site_order(p: Params) -> tuple[str, ...]:
    """Names of the tree's sites in MuJoCo's site order (bodies in :data:`~skippy_jax.skippy.model.BODIES`
    order, each body's sites as :func:`~skippy_jax.skippy.model.skippy_tree_xml` writes them)."""
    pts = loop_points(p)
    return tuple(n for b in BODIES for n, (body, _) in pts.items() if body == b)


def apply_tree_params(mx, p: Params):
    """Skippy's tree MJX model with every design number set from ``p`` (traced: vmap/grad flow).

    The static tree (:func:`~skippy_jax.skippy.control.build_controller_tree`) is only a structure:
    every number of :func:`~skippy_jax.skippy.model.skippy_tree_xml` that depends on ``p`` is
    written here, from :func:`~skippy_jax.skippy.model.tree_geometry` and
    :func:`~skippy_jax.skippy.model.loop_points`: ``body_pos`` (``kine.*``, ``contact.radius``: the
    toe circle's centre), ``body_quat`` (the lever's and torso's fixed a3 rotations), ``body_ipos``,
    ``body_mass``, ``body_inertia`` (``dyn.*``, the massless bodies' ``EPS_MASS``), ``site_pos``
    (the loop points: read by no controller stage, only by the loop-closure tests; set so that
    the sites follow too),
    ``opt.gravity`` (``sim.gravity``) and ``opt.timestep`` (``sim.dt``; no smooth stage reads it).
    Numbers of the MJCF that do not depend on ``p``: the joint axes and positions (every joint at
    its body's frame), ``body_iquat`` (identity: diaginertia), ``qpos0`` (0), ``dof_armature``
    (0). Not set: the visual capsules/spheres (``geom_pos``/``quat``/``size``: mass 0, no
    contact, only the renderer reads them).

    MJX's derived fields that are not recomputed (``body_subtreemass``, ``body_invweight0``,
    ``dof_invweight0``, ``dof_M0``, ``stat.*``; ``body_sameframe``/``body_simple`` do not change
    here) are unused by the smooth stages the controller model runs
    (:func:`skippy_jax.physics.balance.tree_data`: kinematics, com_pos, crb, com_vel, rne, and
    ``full_m``; :func:`~skippy_jax.skippy.model.tree_com`: kinematics): ``body_subtreemass`` is
    read only by ``subtree_vel`` (sensors), the invweights and ``stat.meaninertia`` only by
    constraints and the solver (the tree has none), ``dof_M0`` and the other statistics by nothing
    here.
    ``tests/test_skippy_traced.py`` checks that every other field of a model rebuilt from an
    edited file equals this one's.
    """
    g = tree_geometry(p)
    dt = mx.body_pos.dtype
    z = jnp.zeros((10, 1), dt)
    pos = jnp.concatenate([g.pos[:, :1], z, g.pos[:, 1:]], axis=1).astype(dt)
    ipos = jnp.concatenate([g.com[:, :1], z, g.com[:, 1:]], axis=1).astype(dt)
    h = 0.5 * g.rot  # rotation about -y (the MJCF's axisangle="0 -1 0 rot")
    quat = jnp.stack([jnp.cos(h), jnp.zeros_like(h), -jnp.sin(h), jnp.zeros_like(h)], axis=1).astype(dt)
    grav = jnp.stack([jnp.zeros((), dt), jnp.zeros((), dt), -jnp.asarray(p.sim.gravity, dt)])
    pts = loop_points(p)
    names = tree_site_order(p)
    if len(names) != mx.site_pos.shape[0]:
        raise ValueError(f"apply_tree_params: the model has {mx.site_pos.shape[0]} sites, the skippy2d "
                         f"tree {len(names)}: mx is not a tree built by skippy_tree_model")
    site = jnp.stack([jnp.stack([pts[n][1][0], jnp.zeros_like(pts[n][1][0]), pts[n][1][1]])
                      for n in names]).astype(dt)
    return mx.replace(
        body_pos=mx.body_pos.at[1:].set(pos), body_quat=mx.body_quat.at[1:].set(quat),
        body_ipos=mx.body_ipos.at[1:].set(ipos), body_mass=mx.body_mass.at[1:].set(g.mass.astype(dt)),
        body_inertia=mx.body_inertia.at[1:].set(jnp.repeat(g.inertia[:, None], 3, axis=1).astype(dt)),
        site_pos=site,
        opt=mx.opt.replace(gravity=grav, timestep=jnp.asarray(p.sim.dt, mx.opt.timestep.dtype)))


@jax.jit
def skippy_controller_model(mx_tree, p: Params, q, qd, *, mx=None, gq=None) -> SkippyControllerModel:
    """H_G, C_G and the balance quantities at a full (10,) configuration (made consistent first).

    ``mx_tree``: the static tree (a structure: its numbers are not used); its values come from
    ``p`` (:func:`apply_tree_params`, traced). ``mx`` may be passed when the caller already applied
    the parameters (once per rollout, outside the scan), as
    :func:`skippy_jax.dp.dynamics.dp_controller_model` does. ``gq``: (G, g) of
    :func:`~skippy_jax.skippy.kinematics.hopper_gq_solved` when the caller's (q, qd) came from it
    (consistent: the loops are not solved again; the values are those of solving them again).
    """
    if mx is None:
        mx = apply_tree_params(mx_tree, p)
    rtoe = p.contact.radius
    if gq is None:
        q, qd, G, g = hopper_gq(q, qd, p.kine, rtoe=rtoe)
    else:
        G, g = gq
    Gc = G[:, jnp.array([0, 2, 4])]  # G's columns are the independents (1, 2, 4, 5, 10)
    # G' H G and G' (C + H g) with the q5 column (p_x and L change by Gc' H G5 per unit q5', rows
    # as HG's q1, q4) as a fourth: one reduction, without the 10x10 H (physics.planar.tree_reduced)
    # the tree's frames once, for the reduction and the CoM
    f = MP.barrier("frames", PL.frames(mx, q))  # materialised on a GPU (physics.mjx_planar.BARRIERS)
    HG4, CG4 = tree_reduced(mx, q, qd, jnp.concatenate([Gc, G[:, 3:4]], 1), g, f=f)
    HG, CG = HG4[:3, :3], CG4[:3]
    m = jnp.sum(mx.body_mass)
    HX = dyn.contact_matrix(HG, m, rtoe, jnp.zeros_like(rtoe))
    h5 = HG4[0:2, 3]
    return SkippyControllerModel(HG=HG, CG=CG, m=m, com=PL.tree_com(mx, q, f=f),
                                 bal=dyn.balance_quantities(HX, m, p.sim.gravity), h5=h5)


def info(p: Params) -> dict:
    """``skippy info`` for skippy2d at the balanced reference (q10 = 0.048 m, q5 = 0)."""
    mj = skippy_tree_model(p)
    mx = mjx.put_model(mj)

    @jax.jit
    def run(p):
        mx_p = apply_tree_params(mx, p)
        q = balanced_q(mx_p, p.kine, jnp.asarray(p.hop.q10_ref), 0.0, p.contact.radius)
        cm = skippy_controller_model(mx, p, q, jnp.zeros(10), mx=mx_p)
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
        "reference_q10": float(np.asarray(p.hop.q10_ref)),
        "Y1": f(cm.bal.Y1),
        "Y2": f(cm.bal.Y2),
        "D": f(cm.bal.D),
        "hip_angle_q67": f(q[5] + q[6]),
        "units": {"mass": "kg", "com": "m", "Tc": "s", "Gv": "m/m (q10 is a length)",
                  "lean_q1": "rad (the foot angle q4 at balance, thesis y1)"},
        "note": "G_omega is an RWP quantity (eq. 4.24); Skippy's reference is balanced at q10 = 0.048 m",
    }
