"""The Skippy plant's step in closed planar form: MJX's algorithm, a fraction of its operations.

:func:`planar_step` computes exactly what :func:`skippy_jax.skippy.plant.skippy_step` computes
(``mjx.step`` on the plant's MJCF with the springs, the motor and the loops' J' qvel term), for
the same :class:`~skippy_jax.skippy.plant.SkippyPlant` and :class:`~skippy_jax.params.Params`,
but written for the plane: every body moves in MuJoCo's x-z plane, every hinge turns about -y.
Chosen with ``build_skippy_plant(p, step="planar")`` or the model key ``sim.plant_step =
"planar"``; every rollout that takes a plant (the
balance, the hop, the push, the robustness runs) then uses it unchanged.

What is the same as MJX (``iterations = 1`` as the product runs it, or more):

* the smooth dynamics: the mass matrix M = sum_b m_b Jc_b' Jc_b + I_b Jt_b' Jt_b + armature, the
  bias qfrc_bias = sum_b m_b Jc_b' (Jc_b-dot qvel + g) (in the plane there is no gyroscopic term),
  the actuator (``ctrl`` clipped to the ctrlrange, force = gain V + bias gear q10', clipped to the
  forcerange), the springs (:func:`skippy_jax.skippy.plant.passive_forces`' laws);
* the constraint rows: the two connects (their x and z rows; MJX's third, y row is identically
  zero and drops out of every sum), the q7 end stop, the toe's pyramidal contact (4 rows, condim
  3: the out-of-plane tangent's pair is the normal row twice, as in MJX), each with MJX's
  impedance, stiffness, damping and regularisation (``constraint._kbi``; ``body_invweight0`` and
  ``dof_invweight0`` of the nominal build, as MJX reads them), and the connects' J' qvel term;
* the solver: MJX's warm start (the cheaper of ``qacc_warmstart`` and the unconstrained
  acceleration), the Newton iterations on the same convex cost, and MJX's zoom line search with
  the same bracketing and acceptance rules, ``ls_iterations`` evaluated under the same gate;
* the Euler step (eulerdamp disabled in the MJCF).

What is different: the kinematics are planar closed form (angles add, points are rotated 2-D
offsets), and so are the points' Jacobians and velocity-product accelerations (:func:`_kinematics`,
down the tree; until 2026-12-22 the forward-mode derivatives ``jax.jacfwd`` and ``jax.jvp`` of the
points, which it equals to round-off: 26 % fewer bytes and 1.5x faster on a CPU), and the two 9x9 (10x10 with main springs) solves
are Cholesky factorisations unrolled into scalar operations, with no ``while`` loop, so that XLA
fuses a step into fewer kernels on a GPU (measured: 64-80 kernels per step against MJX's 128-220,
no host round trip; README "GPU benchmarks"). The rows' impedance, the solver and the Cholesky
solve are shared with the double pendulums' planar step (:mod:`skippy_jax.physics.mjx_planar`).
``tests/test_skippy_plant.py`` compares it step by step with ``skippy_step`` and with MuJoCo C.

Data fields written (the rest keep their previous values; nothing in this package reads them):
``qpos``, ``qvel``, ``qacc``, ``qacc_warmstart``, ``qacc_smooth``, ``qfrc_applied``,
``qfrc_actuator``, ``qfrc_bias``, ``qfrc_smooth``, ``qfrc_constraint``, ``actuator_force``,
``ctrl``, ``time`` and ``site_xpos`` (of the configuration the step started from, as MJX's).
Only the Euler integrator is supported.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skippy_jax.physics import springs as sp
from skippy_jax.physics.mjx_planar import (_MINVAL, barrier as _barrier, chol_solve, kbi, solve as _solve,
                                           symmetric_barrier as _symmetric_barrier)
from skippy_jax.physics.planar import _perp, _rot, mv, rotate, set_entries
from mujoco.mjx._src import math as _mjmath

__all__ = ["planar_step", "chol_solve", "kbi"]


def _points(plant, p, D, q):
    """Planar kinematics at q: (com (nb, 2), angle (nb,), sites (nsite, 2) in MuJoCo's site
    order), from :func:`skippy_jax.skippy.plant.planar_frames` (tested against MuJoCo's xpos) and
    the design ``D`` already evaluated."""
    from skippy_jax.skippy import plant as SP

    dt = q.dtype
    o, th = SP.planar_frames(plant, p, q)
    nb = o.shape[0]
    com = o + rotate(th, D.com[:nb].astype(dt))
    names = sorted(plant.site, key=plant.site.get)  # MuJoCo's site order
    body = {nm: SP._BODIES.index(b) for nm, (b, _) in SP.plant_sites(D, plant.main_springs).items()}
    sites = jnp.stack([o[body[nm]] + rotate(th[body[nm]], D.sites[nm][1].astype(dt)) for nm in names])
    return com, th, sites


def _kinematics(plant, p, D, q, qd):
    """The points of :func:`_points` with their Jacobians and velocity-product accelerations in
    closed form: ``(com, th, sites, Jc (nb, 2, nv), Jt (nb, nv), Js (ns, 2, nv), acc_c (nb, 2),
    acc_s (ns, 2))``, what ``jax.jacfwd(_points)`` and the nested ``jax.jvp`` (J-dot qd, qdd = 0)
    give, without their tangents.

    Down the tree (:data:`skippy.plant.FRAME_PARENT`, as :func:`skippy.plant.planar_frames`), with
    ``perp(x) = (-x_z, x_x)`` the velocity of a unit CCW rotation at offset x: a body's angle
    Jacobian is its parent's plus its hinge's unit column; an offset r fixed in the parent frame
    adds ``perp(r) Jth_parent`` to the origin's Jacobian and ``-w_parent^2 r`` to its acceleration
    (no angular acceleration when qdd = 0); a slide by s along the body's own x axis e adds
    ``perp(e s) Jth + e (unit column)`` and ``-w^2 e s + 2 w s-dot perp(e)`` (the Coriolis term). A
    point c fixed in body b: ``Jo_b + perp(R_b c) Jth_b`` and ``a_b - w_b^2 R_b c``. Tested
    against the forward-mode derivatives of :func:`_points` (tests/test_skippy_plant.py)."""
    from skippy_jax.skippy import plant as SP

    dt = q.dtype
    nv = q.shape[0]
    nb = 8 if plant.main_springs else 7
    pos, rot = D.pos.astype(dt), D.rot.astype(dt)
    eye = jnp.eye(nv, dtype=dt)
    zero2 = jnp.zeros(2, dt)
    # per body: origin, angle, their Jacobians, angular rate, origin velocity-product acceleration
    o, th, Jo, Jth, w, a = [q[0:2]], [q[2]], [eye[0:2]], [eye[2]], [qd[2]], [zero2]
    R = [_rot(q[2])]
    for i in range(1, nb):
        j = SP.FRAME_PARENT[i]
        r = mv(R[j], pos[i])
        oi, Joi, ai = o[j] + r, Jo[j] + _perp(r)[:, None] * Jth[j][None, :], a[j] - w[j] ** 2 * r
        ti, Jti, wi = th[j] + rot[i], Jth[j], w[j]
        if i in SP.FRAME_HINGE:
            k = SP.FRAME_HINGE[i]
            ti, Jti, wi = ti + q[k], Jti + eye[k], wi + qd[k]
        Ri = _rot(ti)
        if i in SP.FRAME_SLIDE:
            k = SP.FRAME_SLIDE[i]
            e = Ri[:, 0]  # the body's x axis in the world
            sv = e * q[k]
            oi = oi + sv
            Joi = Joi + _perp(sv)[:, None] * Jti[None, :] + e[:, None] * eye[k][None, :]
            ai = ai - wi ** 2 * sv + 2.0 * wi * qd[k] * _perp(e)
        o.append(oi), th.append(ti), Jo.append(Joi), Jth.append(Jti), w.append(wi), a.append(ai), R.append(Ri)

    def point(b, c):
        rc = mv(R[b], c.astype(dt))
        return o[b] + rc, Jo[b] + _perp(rc)[:, None] * Jth[b][None, :], a[b] - w[b] ** 2 * rc

    coms = [point(b, D.com[b]) for b in range(nb)]
    names = sorted(plant.site, key=plant.site.get)  # MuJoCo's site order
    body = {nm: SP._BODIES.index(b) for nm, (b, _) in SP.plant_sites(D, plant.main_springs).items()}
    sites = [point(body[nm], D.sites[nm][1]) for nm in names]
    st = lambda xs, k: jnp.stack([x[k] for x in xs])  # noqa: E731
    return (st(coms, 0), jnp.stack(th), st(sites, 0), st(coms, 1), jnp.stack(Jth), st(sites, 1),
            st(coms, 2), st(sites, 2))


def _eq_connects(plant):
    """Site indices (in MuJoCo's site order) of the two connects (bar4, screw)."""
    s = plant.site
    return ((s["P4_follower"], s["P4_leg"]), (s["P5_nut"], s["P5_lever"]))


def planar_step(plant, p, d, voltage, nut_force=None):
    """One physics step of ``p.sim.dt`` with the main-motor voltage ``voltage`` (V): the same
    result as :func:`skippy_jax.skippy.plant.skippy_step` (see the module doc)."""
    from skippy_jax.skippy import plant as SP

    if plant.integrator != "Euler":
        raise ValueError(f"integrator = {plant.integrator!r}: the planar step supports 'Euler' only")
    mx = plant.mx
    q, qd = d.qpos, d.qvel
    dt_ = q.dtype
    D = SP._design(p)
    nv = q.shape[0]
    h = jnp.asarray(p.sim.dt, dt_)
    g = jnp.asarray(p.sim.gravity, dt_)
    mc = SP.motor_constants(p)
    i10 = plant.dof["q10"]
    i7 = plant.dof["q7"]

    # --- kinematics, Jacobians and velocity-product accelerations (closed form)
    # materialised (optimization_barrier): on a GPU XLA fused the kinematics into each product
    # below and recomputed them per output element (README "GPU benchmarks")
    com, th, sites, Jc, Jt, Js, acc_c, acc_s = _barrier("kinematics", _kinematics(plant, p, D, q, qd))
    nb = com.shape[0]
    mass, inertia = D.mass[:nb].astype(dt_), D.inertia[:nb].astype(dt_)
    o_foot = q[0:2]

    # --- smooth dynamics
    arm = set_entries(jnp.zeros(nv, dt_), [(i10, mc.armature)])  # (selects, not scatters: physics.planar.set_entries)
    # (sums of products, not einsums: a batched 9x9 product is a GEMM kernel of its own on a GPU;
    # physics.planar.mv's note)
    M = (jnp.sum(mass[:, None, None, None] * Jc[:, :, :, None] * Jc[:, :, None, :], (0, 1))
         + jnp.sum(inertia[:, None, None] * Jt[:, :, None] * Jt[:, None, :], 0) + jnp.diag(arm))
    M = _symmetric_barrier("mass", M)
    up = jnp.stack([jnp.zeros((), dt_), g])
    bias = jnp.sum((mass[:, None] * (acc_c + up))[:, :, None] * Jc, (0, 1))

    # springs (the laws of plant.passive_forces)
    s8, s9 = plant.site["P8"], plant.site["P9"]
    delta = sites[s8] - sites[s9]
    L = jnp.sqrt(jnp.maximum(delta @ delta, 1e-12))
    w = (Js[s8] - Js[s9]).T @ (delta / L)
    qf = sp.force(SP.ankle_spring(p), L, w @ qd) * w
    if plant.main_springs:
        ms = SP.main_spring(p)
        iq = plant.dof["qs"]
        qf = set_entries(qf, [(iq, qf[iq] + sp.force(ms, ms.L_R + q[iq], qd[iq]))])
    if nut_force is not None:
        qf = set_entries(qf, [(i10, qf[i10] + jnp.asarray(nut_force, qf.dtype))])
    qf = qf.astype(dt_)

    # the motor (MJX fwd_actuation: ctrl clipped to ctrlrange, force clipped to forcerange)
    ctrl = jnp.reshape(voltage, (1,)).astype(dt_)
    vb, fl = mc.battery.astype(dt_), mc.force_limit.astype(dt_)
    force = mc.gain * jnp.clip(ctrl[0], -vb, vb) + mc.bias_v * (mc.gear * qd[i10])
    force = jnp.clip(force, -fl, fl).astype(dt_)
    qfrc_act = set_entries(jnp.zeros(nv, dt_), [(i10, mc.gear * force)])
    qfrc_smooth = qf + qfrc_act - bias
    qacc_smooth = chol_solve(M, qfrc_smooth)

    # --- constraint rows: connects (x, z), the q7 stop, the toe's pyramidal contact
    Jrows, arefs, Ds = [], [], []
    eq_solref, eq_solimp = mx.eq_solref, mx.eq_solimp
    iw0 = mx.body_invweight0[:, 0]
    sbody = np.asarray(plant.mj.site_bodyid)
    for k, (a1, a2) in enumerate(_eq_connects(plant)):
        pos = sites[a1] - sites[a2]
        J = Js[a1] - Js[a2]  # (2, nv)
        jdotv = acc_s[a1] - acc_s[a2]
        # MJX's norm (0 below ~1e-8, gradient-safe at 0: a plain sqrt gave NaN forward-mode tangents when a loop closed exactly)
        kk, bb, imp = kbi(eq_solref[k], eq_solimp[k], _mjmath.norm(pos), h)
        r = jnp.maximum((iw0[sbody[a1]] + iw0[sbody[a2]]) * (1 - imp) / imp, _MINVAL)
        Jrows.append(J)
        arefs.append(-bb * (J @ qd) - kk * imp * pos - jdotv)
        Ds.append(jnp.broadcast_to(1 / r, (2,)))
    ne = 4
    # q7 end stop (MJX _efc_limit_slide_hinge)
    lo, hi = D.q7_range[0].astype(dt_), D.q7_range[1].astype(dt_)
    j7 = int(np.nonzero(np.asarray(plant.mj.jnt_dofadr) == i7)[0][0])
    dmin_, dmax_ = q[i7] - lo, hi - q[i7]
    pos7 = jnp.minimum(dmin_, dmax_) - mx.jnt_margin[j7]
    act7 = pos7 < 0
    J7 = set_entries(jnp.zeros(nv, dt_), [(i7, jnp.where(dmin_ < dmax_, 1.0, -1.0) * act7)])
    kk, bb, imp = kbi(mx.jnt_solref[j7], mx.jnt_solimp[j7], pos7, h)
    r = jnp.maximum(mx.dof_invweight0[i7] * (1 - imp) / imp, _MINVAL)
    Jrows.append(J7[None])
    arefs.append((-bb * (J7 @ qd) - kk * imp * pos7 * act7)[None])
    Ds.append((1 / r)[None])
    # the toe on the ground plane (MJX plane_sphere, _efc_contact_pyramidal)
    n3 = _mjmath.quat_to_mat(SP._quat_about_minus_y(p.contact.slope).astype(dt_))[:, 2]
    n2 = n3[jnp.array([0, 2])]
    ground = mx.geom_pos[plant.ground][jnp.array([0, 2])].astype(dt_)
    rr = D.r.astype(dt_)
    dist = (o_foot - ground) @ n2 - rr
    cpos = o_foot - n2 * (rr + 0.5 * dist)
    frame = _mjmath.make_frame(n3)  # (3, 3): normal, two tangents
    # the foot's origin and angle Jacobians: the first three dofs (x, z, q4) are the free body's
    Jo = jnp.asarray(np.eye(2, nv), dt_)
    Jfoot = Jo + _perp(cpos - o_foot)[:, None] * Jt[0][None, :]
    diff = frame[:, 0:1] * Jfoot[0][None] + frame[:, 2:3] * Jfoot[1][None]  # (3, nv)
    mu = jnp.asarray(p.contact.friction, dt_)
    active = dist < 0
    Jn = jnp.stack([diff[0] + mu * diff[1], diff[0] - mu * diff[1],
                    diff[0] + mu * diff[2], diff[0] - mu * diff[2]]) * active
    iwc = iw0[plant.mj.geom_bodyid[plant.ground]] + iw0[plant.mj.geom_bodyid[plant.toe]]
    iwc = iwc * (1 + mu * mu) * 2 * mu * mu / mx.opt.impratio
    solref_c = jnp.stack([p.contact.timeconst, p.contact.dampratio]).astype(dt_)
    solimp_c = mx.geom_solimp[plant.toe]
    kk, bb, imp = kbi(solref_c, solimp_c, dist, h)
    r = jnp.maximum(iwc * (1 - imp) / imp, _MINVAL)
    Jrows.append(Jn)
    arefs.append(-bb * (Jn @ qd) - kk * imp * dist * active)
    Ds.append(jnp.broadcast_to(1 / r, (4,)))
    J = jnp.concatenate(Jrows).astype(dt_)
    aref = jnp.concatenate(arefs).astype(dt_)
    Dv = jnp.concatenate(Ds).astype(dt_)
    nefc = J.shape[0]
    eqmask = np.arange(nefc) < ne  # static (solve splits the rows by it)

    qacc, qfrc_c = _solve(mx, M, J, aref, Dv, eqmask, qfrc_smooth, qacc_smooth, d.qacc_warmstart)

    # --- Euler (eulerdamp disabled)
    qvel = qd + qacc * h
    qpos = q + qvel * h
    z = jnp.zeros(sites.shape[0], dt_)
    site_xpos = jnp.stack([sites[:, 0], z, sites[:, 1]], axis=-1).astype(d.site_xpos.dtype)
    return d.replace(qpos=qpos, qvel=qvel, qacc=qacc, qacc_warmstart=qacc, qacc_smooth=qacc_smooth,
                     qfrc_applied=qf, qfrc_actuator=qfrc_act, qfrc_bias=bias, qfrc_smooth=qfrc_smooth,
                     qfrc_constraint=qfrc_c, actuator_force=force[None], ctrl=ctrl,
                     time=d.time + h, site_xpos=site_xpos)
