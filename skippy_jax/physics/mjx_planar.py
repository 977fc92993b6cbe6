"""``mjx.step`` in closed planar form, and the pieces of MJX's constraint solver it shares.

Both machine families' MJX plants are planar MJCF models: every body moves in MuJoCo's x-z
plane, every hinge turns about +-y, every slide lies in the plane. For such a model the step can
be computed with a small fraction of MJX's operations and no ``while`` loop, which is what a GPU
needs (README "GPU benchmarks"): the tree's H and C in closed form (:func:`skippy_jax.physics.planar.tree_H_C`,
tested against MJX's ``qM`` and ``qfrc_bias``), the constraint rows in the plane, and MJX's own
solver on them, line for line:

* :func:`kbi`: a row's stiffness, damping and impedance (MJX ``constraint._kbi``);
* :func:`solve`: MJX's Newton solver for a pyramidal cone without friction loss: the warm start
  (the cheaper of ``qacc_warmstart`` and the unconstrained acceleration), ``opt.iterations``
  Newton steps, each with MJX's zoom line search (``ls_iterations`` evaluations under the same
  gate, MJX's ``_while_loop_scan`` as selects);
* :func:`chol_solve`: the small SPD solves as unrolled scalar Cholesky factorisations;
* :func:`dp_step`: the double pendulums' contact plant (a sphere on a plane, a motor), one
  ``mjx.step`` of it. Skippy's plant, with its loops and springs, is
  :func:`skippy_jax.skippy.planar.planar_step`.

Both are chosen with ``sim.plant_step = "planar"`` and equal ``mjx.step`` to round-off (tests).
"""

from __future__ import annotations

import contextlib
import contextvars

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import math as _mjmath

__all__ = ["kbi", "chol_solve", "solve", "dp_step", "check_dp_model"]

_MINVAL = mujoco.mjMINVAL
_MINIMP, _MAXIMP = mujoco.mjMINIMP, mujoco.mjMAXIMP


# Where the planar steps materialise intermediate results (``jax.lax.optimization_barrier``):
# "kinematics" (the points and Jacobians before the mass matrix and the rows), "solver" (the
# solver's inputs), "cholesky" (the factor and the forward solve of :func:`chol_solve`),
# "linesearch" (each iteration's bracket, with LINESEARCH "unrolled" or "auto"), "frames" (the
# Skippy controller model's tree frames, :func:`skippy_jax.skippy.info.skippy_controller_model`;
# not in the default: on XLA's deviceless H100 compile it cuts the control period's FP64
# instructions by 61 % for 3 more kernels, experiments.ptx_work, not yet run on a card). On a GPU
# XLA otherwise fuses the producers into consumers with many outputs and recomputes them per
# output element (README "GPU benchmarks"); on a CPU the barriers cost time and are left out
# (:func:`target_platform`).
# Read at trace time. Measured on one H100 in one call (bench/profile/run13): the Cholesky
# barriers alone gave the fastest push (0.155 s, against 0.170 s without barriers) and the hop
# 2.88e7 steps/s, where the kinematics barrier slowed both (0.188 s, 2.21e7): the default.
# Since 2026-12-25 also "linesearch", every 2 iterations (:data:`LINESEARCH_BARRIER_EVERY`): XLA's
# H100 compile of the hop 40.3 / 43.8 -> 28.8 / 27.2 s, the push's 19.2 / 19.7 -> 15.7 / 11.8 s,
# for 3 more kernels a hop substep (44 -> 47) and 12 more a push step (28 -> 40) (deviceless, on
# the 2-core CPU: experiments.gpu_aot_compile); not yet run on a card. The written-out line search was one
# fusion of 2657 instructions, and XLA's priority fusion took 24.5 s of the hop's 45 s to build it.
# Since 2026-12-25 (twenty-first session) also "frames" (skippy.info.skippy_controller_model's tree
# frames materialised): on one NVIDIA H200 in one call (bench/profile/run23, the bench's hop,
# planar, batch 16384) the float64 hop 3.39e7 -> 3.60e7 steps/s and the float32 hop 4.93e7 ->
# 6.60e7, the same take-off velocities; the compile the same (22.0 / 22.1 s).
BARRIERS: frozenset = frozenset({"cholesky", "linesearch", "frames"})

# How :func:`solve`'s line search evaluates a point's cost: "reduce" (the rows' quadratic summed
# by one reduction per point, as MJX does), "unrolled" (the equality rows' part summed once per
# line search, the inequality rows' added one by one: no reduction kernel per point, so that on a
# GPU XLA can fuse an iteration's three points and their selects) or "auto" (the default:
# "unrolled" on a GPU, "reduce" on a CPU: :func:`target_platform`). Read at trace time.
# Measured on one H100 in one call (bench/profile/run15, MuJoCo C 2.17e6 steps/s): the push 0.160
# -> 0.112 s, the hop 2.88e7 -> 3.57e7 steps/s, but the push's compile 10 -> 63 s and the hop's
# 21.5 -> 29.5 s; on the 2-core CPU "unrolled" is slower (the push 84 -> 91 ms, its forward-mode
# gradient 465 -> 673 ms), hence "reduce" there.
LINESEARCH: str = "auto"

# The line search's ls_iterations bracket updates: written out (one copy per iteration, as MJX's
# gated fixed loop) or one copy in a ``jax.lax.fori_loop`` (the same operations and gates, so the
# same values: tests; a smaller program for XLA, whose fusions copy each iteration's selections
# into their consumers). True / False force one form; None (the default) leaves the choice to the
# program being traced (:func:`linesearch_loop`, which :func:`skippy_jax.skippy.plant.skippy_step`
# enters: the loop on a GPU for the batched, throughput-bound programs, written out for a program
# of one trajectory, ``latency_bound``), else written out. Read at trace time.
# Measured on one H200 in one call (bench/profile/run20, experiments.gpu_profile, the 2 s hop at
# batch 16384, float64): the loop compiled the hop in 19.7 s against 23.1 s written out (XLA 14.9
# against 20.2 s) at 3.38e7 against 3.48e7 steps/s, but ran the 1200-step push 0.165 s against
# 0.122 s: hence the per-program choice. On one H100 in one call (run21), the choice against the
# line search written out in both: the push 0.124 / 0.123 s, the hop's compile 18.9 / 30.2 s, its
# rate 3.24e7 / 3.33e7 steps/s.
LINESEARCH_LOOP: bool | None = None

_LOOP_CHOICE: contextvars.ContextVar = contextvars.ContextVar("skippy_linesearch_loop", default=False)


@contextlib.contextmanager
def linesearch_loop(loop: bool):
    """While tracing inside this block (this thread's context), :func:`solve`'s line search is a
    ``fori_loop`` (``loop`` True) or written out, unless :data:`LINESEARCH_LOOP` forces one. The
    choice must reach the jit cache key of whatever is traced inside (``skippy_step`` takes it as a
    static argument), or a cached trace of the other form is reused."""
    token = _LOOP_CHOICE.set(bool(loop))
    try:
        yield
    finally:
        _LOOP_CHOICE.reset(token)


def _use_loop() -> bool:
    return bool(LINESEARCH_LOOP) if LINESEARCH_LOOP is not None else _LOOP_CHOICE.get()


# With LINESEARCH_LOOP: the iterations written out in each pass of the loop (``fori_loop``'s
# ``unroll``; 8 passes of 1 by default). Read at trace time.
LINESEARCH_LOOP_UNROLL: int = 1

# With "linesearch" in :data:`BARRIERS` (GPU only): the written-out line search's bracket is
# materialised after every this many iterations (not after the last). Read at trace time. 1 (each
# iteration apart, and after the last) ran the push 0.141 s on an H100 (bench/profile/run17)
# against 0.112 s in one piece (another call); 2, the default, has not run on a card.
LINESEARCH_BARRIER_EVERY: int = 2


def barrier(kind: str, x):
    """``x`` materialised on a GPU when ``kind`` is in :data:`BARRIERS`; unchanged on a CPU
    (:func:`target_platform`, chosen while tracing)."""
    if not _barrier_on(kind):
        return x
    return jax.lax.optimization_barrier(x)


def _barrier_on(kind: str) -> bool:
    """Whether a barrier of ``kind`` goes into the program traced now (:func:`barrier`)."""
    return kind in BARRIERS and target_platform() != "cpu"


def symmetric_barrier(kind: str, A):
    """A symmetric (n, n) ``A`` materialised on a GPU as its n (n + 1) / 2 lower-triangle entries
    (then read back into (n, n) by a constant index map) when ``kind`` is in :data:`BARRIERS`;
    unchanged otherwise (:func:`barrier`). On a GPU XLA computes a fused ``A`` once per output
    entry, recomputing its producers in each: the packed form computes each distinct entry once.
    Not in the default :data:`BARRIERS`: for the planar Skippy step's mass matrix it took 28 % of a
    substep's FP64 instructions away (XLA's deviceless H100 compile) and yet ran the hop slower on
    an H100 (run24: float64 3.46e7 -> 3.22e7 steps/s, float32 6.41e7 -> 4.82e7)."""
    if not _barrier_on(kind):
        return A
    n = A.shape[-1]
    rows, cols = np.tril_indices(n)
    packed = jax.lax.optimization_barrier(A[rows, cols])
    index = np.zeros((n, n), int)
    index[rows, cols] = np.arange(rows.size)
    index[cols, rows] = np.arange(rows.size)
    return packed[index]


def target_platform() -> str:
    """The platform a program traced now is for: the default device's (``jax.default_device``,
    as ``skippy bench`` places its host-CPU push) or else the default backend's. The GPU and CPU
    forms of the planar steps (:data:`BARRIERS`, :data:`LINESEARCH`) are chosen by it while
    tracing: ``jax.lax.platform_dependent`` would trace and lower both forms into every program
    (measured on the 2-core CPU, the 1 s planar hop: trace 5.5 -> 4.8 s, lowering 1.1 -> 0.8 s,
    XLA compile 16.7 -> 15.5 s; the test suite 12.1 -> 10.3 min). A program jitted onto CPU
    arrays on a GPU machine outside ``jax.default_device`` gets the GPU forms: the same values to
    round-off, only slower there."""
    d = jax.config.jax_default_device
    if d is not None:
        return d if isinstance(d, str) else d.platform
    return jax.default_backend()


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
    that under ``vmap`` they are elementwise over the batch and fuse (no batched LAPACK call). The
    factor and the forward solve are materialised (``optimization_barrier``) before the next
    stage reads them."""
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
    # the factor materialised before the solves (README "GPU benchmarks": fused into the solves'
    # output on a GPU, each of the n results recomputed the whole factorisation)
    L, inv = barrier("cholesky", (L, inv))
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s * inv[i]
    y = barrier("cholesky", y)
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s * inv[i]
    return jnp.stack(x)


def solve(mx, M, J, aref, D, eqmask, qfrc_smooth, qacc_smooth, qacc_warm):
    """MJX's Newton solver (pyramidal cone, no friction loss): warm start, ``opt.iterations``
    Newton steps each with MJX's zoom line search. ``eqmask`` (the equality rows) is static: a
    numpy bool array. Returns (qacc, qfrc_constraint)."""
    eqmask = np.asarray(eqmask, bool)
    use_loop = _use_loop()
    if LINESEARCH not in ("reduce", "unrolled", "auto"):
        raise ValueError(f"physics.mjx_planar.LINESEARCH = {LINESEARCH!r}: must be 'reduce', 'unrolled' or 'auto'")
    ineq = [int(i) for i in np.nonzero(~eqmask)[0]]
    opt = mx.opt
    iters, ls_iters = int(opt.iterations), int(opt.ls_iterations)
    # the inputs materialised: on a GPU XLA fused their producers (the kinematics) into the
    # solver's kernels and recomputed them there, once per output element (README "GPU benchmarks")
    M, J, aref, D, qfrc_smooth, qacc_smooth, qacc_warm = barrier(
        "solver", (M, J, aref, D, qfrc_smooth, qacc_smooth, qacc_warm))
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
        JD = J * (D * c["active"])[:, None]  # (row, nv)
        H = M + jnp.sum(JD[:, :, None] * J[:, None, :], 0)  # + J' D J as a sum (physics.planar.mv's note)
        H = (H + H.T) * 0.5
        return grad, chol_solve(H, grad)

    warm = constraint(qacc_warm)
    smth = constraint(qacc_smooth)
    qacc0 = jnp.where(warm["cost"] < smth["cost"], qacc_warm, qacc_smooth)
    c = constraint(qacc0)
    grad, mgrad = gradient(c)
    search = -mgrad
    prev_cost = jnp.asarray(jnp.inf, M.dtype)

    def _linesearch(c, search, unrolled):
        smag = jnp.linalg.norm(search) * trace_m
        gtol = tol * ls_tol * smag
        mv = M @ search
        jv = J @ search
        qg = jnp.stack([c["gauss"], jnp.dot(search, c["Ma"]) - jnp.dot(search, qfrc_smooth),
                        0.5 * jnp.dot(search, mv)])
        quad = (jnp.stack([0.5 * c["Jaref"] * c["Jaref"], jv * c["Jaref"], 0.5 * jv * jv]) * D).T

        def point_reduce(alpha):
            x = c["Jaref"] + alpha * jv
            act = (x < 0) | eqmask
            qt = qg + jnp.sum(quad * act[:, None], axis=0)
            return qt

        # the unrolled form: the equality rows (always active) summed once, the others added one
        # by one as scalars (the same terms; the sum's order differs, round-off only)
        def row_terms():  # the inequality rows' scalars: (their quad entries, Jaref, J search)
            return ([[quad[i, k] for k in range(3)] for i in ineq], [c["Jaref"][i] for i in ineq],
                    [jv[i] for i in ineq])

        if unrolled:
            q_eq = qg + jnp.sum(quad * jnp.asarray(eqmask, quad.dtype)[:, None], axis=0)
            # written out: sliced once; as a loop: sliced in its body, so that the loop carries the
            # three arrays (each slice taken outside became a loop input, a kernel of its own)
            rows_once = None if use_loop else row_terms()

        def point_unrolled(alpha):
            q_rows, ja, jvs = rows_once if rows_once is not None else row_terms()
            qt = [q_eq[0], q_eq[1], q_eq[2]]
            for r, a0, v in zip(q_rows, ja, jvs):
                on = (a0 + alpha * v) < 0
                qt = [t + jnp.where(on, rk, 0.0) for t, rk in zip(qt, r)]
            return qt

        def point(alpha):
            qt = point_unrolled(alpha) if unrolled else point_reduce(alpha)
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

        def iteration(it, lo, hi, swap, go):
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
            # BARRIERS "linesearch": the bracket materialised every LINESEARCH_BARRIER_EVERY
            # iterations (not after the last, whose alpha is materialised below), so that XLA's
            # GPU fusion builds pieces of the line search instead of one kernel of all of it
            if unrolled and (use_loop or ((it + 1) % LINESEARCH_BARRIER_EVERY == 0 and it + 1 < ls_iters)):
                lo, hi, swap, go = barrier("linesearch", (lo, hi, swap, go))
            return lo, hi, swap, go

        if use_loop:  # one copy of the iteration (the gate as in the written-out form)
            lo, hi, swap, go = jax.lax.fori_loop(0, ls_iters, lambda i, c_: iteration(i, *c_), (lo, hi, swap, go),
                                                 unroll=LINESEARCH_LOOP_UNROLL)
        else:
            for it in range(ls_iters):  # MJX's _while_loop_scan: a gated fixed loop
                lo, hi, swap, go = iteration(it, lo, hi, swap, go)

        improved = (lo[1] < p0[1]) | (hi[1] < p0[1])
        alpha = jnp.where(lo[1] < hi[1], lo[0], hi[0]) * improved
        if unrolled:  # one scalar per element: materialised, or the (nv,) update below recomputes the search per dof
            alpha = jax.lax.optimization_barrier(alpha)
        return c["qacc"] + search * alpha

    unrolled = LINESEARCH == "unrolled" or (LINESEARCH == "auto" and target_platform() != "cpu")
    linesearch = lambda c, search: _linesearch(c, search, unrolled)  # noqa: E731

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


def check_dp_model(mj: mujoco.MjModel, ground: int, foot: int | None) -> None:
    """Raise unless :func:`dp_step` computes exactly what ``mjx.step`` computes for ``mj``: Euler
    with eulerdamp disabled, the Newton solver and a pyramidal cone, hinge and slide joints
    without limits, damping, stiffness or friction loss, no equality constraints, ``motor`` /
    ``general`` actuators on joints, and (``foot`` not None) the one contact, a sphere against
    the ground plane with the same friction, solref and solimp on both geoms and no margin."""
    bad = []
    if mj.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or not mj.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP:
        bad.append("integrator must be Euler with eulerdamp disabled")
    if mj.opt.solver != mujoco.mjtSolver.mjSOL_NEWTON or mj.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
        bad.append("solver must be Newton with a pyramidal cone")
    if mj.neq or np.any(mj.jnt_limited) or np.any(mj.dof_damping) or np.any(mj.jnt_stiffness) or np.any(mj.dof_frictionloss):
        bad.append("no equality constraints, joint limits, damping, stiffness or friction loss")
    if not np.all(np.isin(mj.jnt_type, (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE))):
        bad.append("hinge and slide joints only")
    if not np.all(mj.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT) or np.any(mj.actuator_dyntype) or np.any(mj.actuator_gaintype) or np.any(mj.actuator_biastype > 1):
        bad.append("motor / general actuators on joints, no activation")
    if foot is not None:
        same = all(np.array_equal(a[ground], a[foot]) for a in (mj.geom_friction, mj.geom_solref, mj.geom_solimp))
        if mj.geom_type[ground] != mujoco.mjtGeom.mjGEOM_PLANE or mj.geom_type[foot] != mujoco.mjtGeom.mjGEOM_SPHERE or not same:
            bad.append("the contact must be a sphere on the plane, both geoms with the same friction, solref, solimp")
        if np.any(mj.geom_margin[[ground, foot]]) or np.any(mj.geom_gap[[ground, foot]]) or mj.geom_condim[foot] != 3:
            bad.append("no margin or gap, condim 3")
    others = [g for g in range(mj.ngeom) if g not in (ground, foot)]
    if np.any(mj.geom_contype[others]) or np.any(mj.geom_conaffinity[others]):
        bad.append("no geom but the ground and the foot may collide")
    if bad:
        raise ValueError("sim.plant_step = 'planar' cannot step this model: " + "; ".join(bad))


def dp_step(mj: mujoco.MjModel, mx, d, ground: int, foot: int | None):
    """One ``mjx.step`` of a planar model checked by :func:`check_dp_model` (the double
    pendulums' plant), in closed planar form: ``mx`` with its design fields set (traced), ``d``
    with ``ctrl`` set. Writes qpos, qvel, qacc, qacc_warmstart, qacc_smooth, qfrc_actuator,
    qfrc_bias, qfrc_smooth, qfrc_constraint, actuator_force, time (the rest keep their values).
    ``qfrc_applied`` is applied; ``xfrc_applied`` (Cartesian body forces) is not: nothing in this
    package sets it."""
    from skippy_jax.physics import planar as PL

    q, qd = d.qpos, d.qvel
    dt_ = q.dtype
    nv = q.shape[0]
    h = jnp.asarray(mx.opt.timestep, dt_)
    st = PL.structure(mx)
    M, bias = PL.tree_H_C(mx, q, qd, st)
    M, bias = M.astype(dt_), bias.astype(dt_)

    # actuators (MJX fwd_actuation for gaintype fixed, biastype none/affine, joint transmission)
    ctrl = d.ctrl.astype(dt_)
    lo, hi = mx.actuator_ctrlrange[:, 0].astype(dt_), mx.actuator_ctrlrange[:, 1].astype(dt_)
    ctrl_c = jnp.where(np.asarray(mj.actuator_ctrllimited, bool), jnp.clip(ctrl, lo, hi), ctrl)
    dof = np.asarray(mj.jnt_dofadr)[np.asarray(mj.actuator_trnid)[:, 0]]
    gear = mx.actuator_gear[:, 0].astype(dt_)
    vel = gear * qd[dof]
    bp = mx.actuator_biasprm.astype(dt_)
    force = mx.actuator_gainprm[:, 0].astype(dt_) * ctrl_c + bp[:, 0] + bp[:, 1] * gear * q[dof] + bp[:, 2] * vel
    flo, fhi = mx.actuator_forcerange[:, 0].astype(dt_), mx.actuator_forcerange[:, 1].astype(dt_)
    force = jnp.where(np.asarray(mj.actuator_forcelimited, bool), jnp.clip(force, flo, fhi), force)
    qfrc_act = jnp.zeros(nv, dt_).at[dof].add(gear * force)
    qfrc_smooth = qfrc_act - bias + d.qfrc_applied.astype(dt_)
    qacc_smooth = chol_solve(M, qfrc_smooth)

    # the foot sphere on the ground plane (MJX plane_sphere, _efc_contact_pyramidal)
    if foot is None:
        J = jnp.zeros((0, nv), dt_)
        aref = D = jnp.zeros(0, dt_)
    else:
        f = PL.frames(mx, q, st)
        b = int(mj.geom_bodyid[foot])
        xz = jnp.array([0, 2])
        centre = f.origin[b - 1] + PL.rotate(f.angle[b - 1], mx.geom_pos[foot][xz].astype(dt_))
        n3 = _mjmath.quat_to_mat(mx.geom_quat[ground].astype(dt_))[:, 2]
        n2 = n3[xz]
        r = mx.geom_size[foot, 0].astype(dt_)
        dist = (centre - mx.geom_pos[ground][xz].astype(dt_)) @ n2 - r
        cpos = centre - n2 * (r + 0.5 * dist)
        anc = jnp.asarray(st.anc[b - 1], dt_)
        Jp = anc[None, :] * (f.S[:, 1:].T + PL._perp(cpos)[:, None] * f.S[:, 0][None, :])  # (2, nv)
        frame = _mjmath.make_frame(n3)
        diff = frame[:, 0:1] * Jp[0][None] + frame[:, 2:3] * Jp[1][None]
        mu = mx.geom_friction[foot, 0].astype(dt_)
        active = dist < 0
        J = jnp.stack([diff[0] + mu * diff[1], diff[0] - mu * diff[1],
                       diff[0] + mu * diff[2], diff[0] - mu * diff[2]]) * active
        iw0 = mx.body_invweight0[:, 0].astype(dt_)
        iw = (iw0[int(mj.geom_bodyid[ground])] + iw0[b]) * (1 + mu * mu) * 2 * mu * mu / mx.opt.impratio
        kk, bb, imp = kbi(mx.geom_solref[foot].astype(dt_), mx.geom_solimp[foot].astype(dt_), dist, h)
        rr = jnp.maximum(iw * (1 - imp) / imp, _MINVAL)
        aref = -bb * (J @ qd) - kk * imp * dist * active
        D = jnp.broadcast_to(1 / rr, (4,)).astype(dt_)
    eqmask = np.zeros(J.shape[0], bool)  # static (solve splits the rows by it)
    qacc, qfrc_c = solve(mx, M, J, aref.astype(dt_), D, eqmask, qfrc_smooth, qacc_smooth,
                         d.qacc_warmstart.astype(dt_))
    qvel = qd + qacc * h
    qpos = q + qvel * h
    return d.replace(qpos=qpos, qvel=qvel, qacc=qacc, qacc_warmstart=qacc, qacc_smooth=qacc_smooth,
                     qfrc_actuator=qfrc_act, qfrc_bias=bias, qfrc_smooth=qfrc_smooth,
                     qfrc_constraint=qfrc_c, actuator_force=force, time=d.time + h)
