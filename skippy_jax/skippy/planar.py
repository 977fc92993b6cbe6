"""The Skippy plant's step in closed planar form: MJX's algorithm, a fraction of its operations.

:func:`planar_step` computes exactly what :func:`skippy_jax.skippy.plant.skippy_step` computes
(``mjx.step`` on the plant's MJCF with the springs, the motor and the loops' J' qvel term), for
the same :class:`~skippy_jax.skippy.plant.SkippyPlant` and :class:`~skippy_jax.params.Params`,
but written for the plane: every body moves in MuJoCo's x-z plane, every hinge turns about -y.
Chosen with ``build_skippy_plant(p, step="planar")``; every rollout that takes a plant (the
balance, the hop, the push, the robustness runs) then uses it unchanged.

What is the same as MJX (``iterations = 1`` as the product runs it, or more):

* the smooth dynamics: the mass matrix M = sum_b m_b Jc_b' Jc_b + I_b Jt_b' Jt_b + armature, the
  bias qfrc_bias = sum_b m_b Jc_b' (Jc_b' qvel + g) (in the plane there is no gyroscopic term),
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
offsets), the Jacobians and the velocity-product accelerations come from forward-mode derivatives
of those points (``jax.jacfwd``, ``jax.jvp``), and the two 9x9 (10x10 with main springs) solves
are Cholesky factorisations unrolled into scalar operations, so that XLA can fuse a step into a
few kernels on a GPU instead of MJX's ~200 (README "GPU benchmarks"). ``tests/test_planar.py``
compares it step by step with ``skippy_step`` (and so with MuJoCo C, which ``skippy_step`` is
tested against).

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
from mujoco.mjx._src import math as _mjmath

__all__ = ["planar_step", "chol_solve", "kbi"]

_MINVAL = mujoco.mjMINVAL
_MINIMP, _MAXIMP = mujoco.mjMINIMP, mujoco.mjMAXIMP


def kbi(solref, solimp, pos, dt):
    """Stiffness, damping and impedance of a constraint row (MJX's ``constraint._kbi``, REFSAFE
    on: the time constant at least 2 dt)."""
    timeconst, dampratio = solref[0], solref[1]
    timeconst = jnp.maximum(timeconst, 2 * dt)
    dmin, dmax, width, mid, power = (solimp[i] for i in range(5))
    dmin = jnp.clip(dmin, _MINIMP, _MAXIMP)
    dmax = jnp.clip(dmax, _MINIMP, _MAXIMP)
    width = jnp.maximum(_MINVAL, width)
    mid = jnp.clip(mid, _MINIMP, _MAXIMP)
    power = jnp.maximum(1, power)
    k = 1 / (dmax * dmax * timeconst * timeconst * dampratio * dampratio)
    b = 2 / (dmax * timeconst)
    k = jnp.where(solref[0] <= 0, -solref[0] / (dmax * dmax), k)
    b = jnp.where(solref[1] <= 0, -solref[1] / dmax, b)
    imp_x = jnp.abs(pos) / width
    imp_a = (1.0 / jnp.power(mid, power - 1)) * jnp.power(imp_x, power)
    imp_b = 1 - (1.0 / jnp.power(1 - mid, power - 1)) * jnp.power(1 - imp_x, power)
    imp = dmin + jnp.where(imp_x < mid, imp_a, imp_b) * (dmax - dmin)
    imp = jnp.clip(imp, dmin, dmax)
    imp = jnp.where(imp_x > 1.0, dmax, imp)
    return k, b, imp


def chol_solve(A, b):
    """x = A^-1 b for a small symmetric positive definite A (n, n), b (n,): the Cholesky
    factorisation and the two triangular solves unrolled into scalar operations (n static), so
    that under ``vmap`` they are elementwise over the batch and fuse (no batched LAPACK call)."""
    n = A.shape[-1]
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    L = [[None] * n for _ in range(n)]
    inv = [None] * n
    for j in range(n):
        s = a[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = jnp.sqrt(s)
        inv[j] = 1.0 / d
        L[j][j] = d
        for i in range(j + 1, n):
            s = a[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv[j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s * inv[i]
    return jnp.stack(x)


def _rot(t):
    c, s = jnp.cos(t), jnp.sin(t)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def _points(plant, D, q):
    """Planar kinematics at q: (com (nb, 2), angle (nb,), sites (nsite, 2) in MuJoCo's site
    order, foot origin (2,)). The same chain as ``plant.planar_frames`` (tested against MuJoCo's
    xpos), written on the design ``D`` already evaluated."""
    dt = q.dtype
    pos, rot = D.pos.astype(dt), D.rot.astype(dt)
    o, th = [q[0:2]], [q[2]]
    parent = {1: 0, 2: 1, 3: 2, 4: 3, 5: 3, 6: 5, 7: 6}
    hinge = {1: 3, 2: 4, 3: 5, 4: 6, 5: 7}
    nb = 8 if plant.main_springs else 7
    R = [_rot(th[0])]
    for i in range(1, nb):
        j = parent[i]
        oi = o[j] + R[j] @ pos[i]
        ti = th[j] + rot[i]
        if i in hinge:
            ti = ti + q[hinge[i]]
            Ri = _rot(ti)
        else:  # slides along the body's own x: nut (q10) on the rocker, rod (qs) on the nut
            Ri = _rot(ti)
            oi = oi + Ri[:, 0] * q[8 if i == 6 else 9]
        o.append(oi)
        th.append(ti)
        R.append(Ri)
    com = jnp.stack([o[i] + R[i] @ D.com[i].astype(dt) for i in range(nb)])
    sites = jnp.stack([o[b] + R[b] @ xy.astype(dt) for b, xy in _site_list(plant, D)])
    return com, jnp.stack(th), sites, o[0]


def _site_list(plant, D):
    """(body index, body-frame xy) of every site in MuJoCo's site order (P5_nut on the push rod
    with main springs, as the MJCF)."""
    from skippy_jax.skippy.plant import _BODIES

    names = sorted(plant.site, key=plant.site.get)
    out = []
    for nm in names:
        body, xy = D.sites[nm]
        if plant.main_springs and nm == "P5_nut":
            body = "rod"
        out.append((_BODIES.index(body), xy))
    return out


def _perp(v):
    """The velocity direction of a CCW rotation at offset v: (-v_z, v_x)."""
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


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

    # --- kinematics, Jacobians and velocity-product accelerations (forward mode)
    def pts(qq):
        com, th, sites, _ = _points(plant, D, qq)
        return com, th, sites

    (com, th, sites), vel = jax.jvp(pts, (q,), (qd,))
    acc = jax.jvp(lambda qq: jax.jvp(pts, (qq,), (qd,))[1], (q,), (qd,))[1]
    Jc, Jt, Js = jax.jacfwd(pts)(q)  # (nb, 2, nv), (nb, nv), (ns, 2, nv)
    acc_c, _, acc_s = acc
    nb = com.shape[0]
    mass, inertia = D.mass[:nb].astype(dt_), D.inertia[:nb].astype(dt_)
    o_foot = q[0:2]

    # --- smooth dynamics
    arm = jnp.zeros(nv, dt_).at[i10].set(mc.armature.astype(dt_))
    M = (jnp.einsum("b,bin,bim->nm", mass, Jc, Jc) + jnp.einsum("b,bn,bm->nm", inertia, Jt, Jt)
         + jnp.diag(arm))
    up = jnp.stack([jnp.zeros((), dt_), g])
    bias = jnp.einsum("b,bin,bi->n", mass, Jc, acc_c + up)

    # springs (the laws of plant.passive_forces)
    s8, s9 = plant.site["P8"], plant.site["P9"]
    delta = sites[s8] - sites[s9]
    L = jnp.sqrt(jnp.maximum(delta @ delta, 1e-12))
    w = (Js[s8] - Js[s9]).T @ (delta / L)
    qf = sp.force(SP.ankle_spring(p), L, w @ qd) * w
    if plant.main_springs:
        ms = SP.main_spring(p)
        iq = plant.dof["qs"]
        qf = qf.at[iq].add(sp.force(ms, ms.L_R + q[iq], qd[iq]))
    if nut_force is not None:
        qf = qf.at[i10].add(jnp.asarray(nut_force, dt_))
    qf = qf.astype(dt_)

    # the motor (MJX fwd_actuation: ctrl clipped to ctrlrange, force clipped to forcerange)
    ctrl = jnp.reshape(voltage, (1,)).astype(dt_)
    vb, fl = mc.battery.astype(dt_), mc.force_limit.astype(dt_)
    force = mc.gain * jnp.clip(ctrl[0], -vb, vb) + mc.bias_v * (mc.gear * qd[i10])
    force = jnp.clip(force, -fl, fl).astype(dt_)
    qfrc_act = jnp.zeros(nv, dt_).at[i10].set(mc.gear * force)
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
    J7 = jnp.zeros(nv, dt_).at[i7].set(jnp.where(dmin_ < dmax_, 1.0, -1.0) * act7)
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
    Jo = jnp.zeros((2, nv), dt_).at[0, 0].set(1.0).at[1, 1].set(1.0)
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
    eqmask = jnp.arange(nefc) < ne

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


def _solve(mx, M, J, aref, D, eqmask, qfrc_smooth, qacc_smooth, qacc_warm):
    """MJX's Newton solver (pyramidal cone, no friction loss): warm start, ``opt.iterations``
    Newton steps each with MJX's zoom line search. Returns (qacc, qfrc_constraint)."""
    opt = mx.opt
    iters, ls_iters = int(opt.iterations), int(opt.ls_iterations)
    tol, ls_tol = opt.tolerance, opt.ls_tolerance
    trace_m = jnp.maximum(_MINVAL, jnp.trace(M))
    eps = jnp.finfo(M.dtype).eps

    def constraint(qacc):
        Ma = M @ qacc
        Jaref = J @ qacc - aref
        active = (Jaref < 0) | eqmask
        efc_force = D * -Jaref * active
        qfrc_c = J.T @ efc_force
        gauss = 0.5 * jnp.dot(Ma - qfrc_smooth, qacc - qacc_smooth)
        cost = 0.5 * jnp.sum(D * Jaref * Jaref * active) + gauss
        return dict(qacc=qacc, Ma=Ma, Jaref=Jaref, active=active, qfrc_c=qfrc_c, gauss=gauss,
                    cost=cost)

    def gradient(c):
        grad = c["Ma"] - qfrc_smooth - c["qfrc_c"]
        H = M + (J.T * (D * c["active"])) @ J
        H = (H + H.T) * 0.5
        return grad, chol_solve(H, grad)

    warm = constraint(qacc_warm)
    smth = constraint(qacc_smooth)
    qacc0 = jnp.where(warm["cost"] < smth["cost"], qacc_warm, qacc_smooth)
    c = constraint(qacc0)
    grad, mgrad = gradient(c)
    search = -mgrad
    prev_cost = jnp.asarray(jnp.inf, M.dtype)

    def linesearch(c, search):
        smag = jnp.linalg.norm(search) * trace_m
        gtol = tol * ls_tol * smag
        mv = M @ search
        jv = J @ search
        qg = jnp.stack([c["gauss"], jnp.dot(search, c["Ma"]) - jnp.dot(search, qfrc_smooth),
                        0.5 * jnp.dot(search, mv)])
        quad = (jnp.stack([0.5 * c["Jaref"] * c["Jaref"], jv * c["Jaref"], 0.5 * jv * jv]) * D).T

        def point(alpha):
            x = c["Jaref"] + alpha * jv
            act = (x < 0) | eqmask
            qt = qg + jnp.sum(quad * act[:, None], axis=0)
            cost = alpha * alpha * qt[2] + alpha * qt[1] + qt[0]
            d0 = 2 * alpha * qt[2] + qt[1]
            d1 = 2 * qt[2] + (qt[2] == 0) * _MINVAL
            return (alpha, cost, d0, d1)

        p0 = point(jnp.zeros((), M.dtype))
        rows_0 = jnp.maximum(p0[1] - qg[0], 0.0)
        rows_2 = jnp.maximum(0.5 * p0[3] - qg[2], 0.0)
        dmag = 2.0 * jnp.sqrt(rows_0 * rows_2) + jnp.abs(qg[1])
        gacc = jnp.maximum(gtol, 8 * eps * dmag)
        sel = lambda cnd, a, b: tuple(jnp.where(cnd, x, y) for x, y in zip(a, b))  # noqa: E731

        lo = point(p0[0] - p0[2] / p0[3])
        lesser = lo[2] < p0[2]
        hi = sel(lesser, p0, lo)
        lo = sel(lesser, lo, p0)
        swap = jnp.asarray(True)
        it = 0

        def cond(lo, hi, swap, it):
            done = (it >= ls_iters) | ~swap
            done = done | ((jnp.abs(lo[2]) < gacc) & (lo[1] < p0[1]))
            done = done | ((jnp.abs(hi[2]) < gacc) & (hi[1] < p0[1]))
            return ~done

        def in_bracket(x, y):
            return ((x < y) & (y < 0)) | ((x > y) & (y > 0))

        go = cond(lo, hi, swap, it)
        for it in range(ls_iters):  # MJX's _while_loop_scan: a gated fixed loop
            lo_next = point(lo[0] - lo[2] / lo[3])
            hi_next = point(hi[0] - hi[2] / hi[3])
            mid = point(0.5 * (lo[0] + hi[0]))
            nlo, nhi = lo, hi
            s1 = in_bracket(nlo[2], lo_next[2])
            nlo = sel(s1, lo_next, nlo)
            s2 = in_bracket(nlo[2], mid[2])
            nlo = sel(s2, mid, nlo)
            s3 = in_bracket(nlo[2], hi_next[2])
            nlo = sel(s3, hi_next, nlo)
            s4 = in_bracket(nhi[2], hi_next[2]) | ((nhi[2] < 0) & (hi_next[2] > 0))
            nhi = sel(s4, hi_next, nhi)
            s5 = in_bracket(nhi[2], mid[2])
            nhi = sel(s5, mid, nhi)
            s6 = in_bracket(nhi[2], lo_next[2])
            nhi = sel(s6, lo_next, nhi)
            nswap = s1 | s2 | s3 | s4 | s5 | s6
            cand = [lo_next, hi_next, mid]
            conv = [(jnp.abs(cc[2]) < gacc) & (cc[1] < p0[1]) for cc in cand]
            ccost = [jnp.where(cv, cc[1], jnp.inf) for cv, cc in zip(conv, cand)]
            # argmin with the first minimum winning (jnp.argmin's tie rule)
            b01 = ccost[1] < ccost[0]
            best = sel(b01, cand[1], cand[0])
            bcost = jnp.where(b01, ccost[1], ccost[0])
            best = sel(ccost[2] < bcost, cand[2], best)
            done = conv[0] | conv[1] | conv[2]
            nlo = sel(done, best, nlo)
            nhi = sel(done, best, nhi)
            nswap = nswap & ~done
            lo, hi, swap = sel(go, nlo, lo), sel(go, nhi, hi), jnp.where(go, nswap, swap)
            go = go & cond(lo, hi, swap, it + 1)

        improved = (lo[1] < p0[1]) | (hi[1] < p0[1])
        alpha = jnp.where(lo[1] < hi[1], lo[0], hi[0])
        return c["qacc"] + improved * search * alpha

    go = jnp.asarray(True)
    for k in range(iters):  # MJX: one unconditional iteration, or its while loop's gate
        if iters > 1:
            go = go & ((prev_cost - c["cost"]) / trace_m >= tol) & (jnp.linalg.norm(grad) / trace_m >= tol)
        qacc = linesearch(c, search)
        c_new = constraint(qacc)
        cost_before = c["cost"]
        c = jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b), c_new, c)
        prev_cost = jnp.where(go, cost_before, prev_cost)
        if k < iters - 1:
            grad_n, mgrad_n = gradient(c)
            grad = jnp.where(go, grad_n, grad)
            search = jnp.where(go, -mgrad_n, search)
    return c["qacc"], c["qfrc_c"]
