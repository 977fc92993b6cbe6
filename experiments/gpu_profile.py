"""Issue 13: where the Skippy hop's GPU time goes (``jax.profiler``), and what XLA's options and
the inner scans' unrolling change, each variant in its own process (XLA reads its flags once).

    python3 -m experiments.gpu_profile --out DIR [--variants base,cmdbuf,...] [--quick]

The driver measures the MuJoCo C anchor (``mujoco.rollout`` of the skippy2d plant MJCF on all host
threads, as ``skippy bench``) in the same call, then runs one worker per variant with its
``XLA_FLAGS``; each worker times, as ``skippy bench`` does (compile apart from run):

- ``push``: one push forward (``push_rollout``, batch 1, the default profile): the latency case;
- ``plant``: the plant step alone, open loop, scanned at the hop's batch;
- ``hop``: the whole hop (``hop_rollout``) at the hop's batch.

The ``profile`` worker also records ``jax.profiler`` traces of the push and of a short hop and
reads them back (``*.trace.json.gz``): GPU kernels per plant step, their mean length, the GPU's busy
fraction of the wall time, the host-device copies (a ``while`` loop's condition) and the kernels
that take the time. Writes ``DIR/<variant>.json`` and ``DIR/summary.md``.
"""
from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ELEMDOT = 100000
PROFILED = ("profile", "hop_profile", "planar_profile", "planar_oldtree_profile", "planar_lsunroll_profile")  # variants that take traces
GRAD_FORWARD = ("planar_profile", "planar_grad", "planar_elemdot_grad")  # variants that also time jax.jacfwd of the push
CMDBUF = "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
VARIANTS = {
    # name: (extra XLA_FLAGS, unroll the short inner scans (<= 5 steps: the plant's substeps))
    "base": ("", False),
    "profile": ("", False),
    "hop_profile": ("", False),  # only the hop (1 s) and its trace
    "unroll": ("", True),
    "cmdbuf": (f"--xla_gpu_enable_command_buffer={CMDBUF}", False),
    "cmdbuf_unroll": (f"--xla_gpu_enable_command_buffer={CMDBUF}", True),
    "autotune0": ("--xla_gpu_autotune_level=0", False),
    # float32 (README "Float32 Skippy": the hop's events and metrics hold in float32 on the CPU)
    "f32": ("", False),
    "f32_cmdbuf": (f"--xla_gpu_enable_command_buffer={CMDBUF}", False),
    # the plant's step in closed planar form (build_skippy_plant(p, step="planar"))
    "planar": ("", False),
    "planar_profile": ("", False),
    "planar_f32": ("", False),
    "planar_cmdbuf": (f"--xla_gpu_enable_command_buffer={CMDBUF}", False),
    "planar_f32_cmdbuf": (f"--xla_gpu_enable_command_buffer={CMDBUF}", False),
    # the planar step with the controller's small products (the tree's H, C and G' H G) written as
    # broadcast sums: the hop's trace has a third of its GPU time in batched GEMM kernels, most of
    # them the controller's (an experiment only: _broadcast_sum_controller patches this worker).
    # Since 5f20ad4 both controllers call physics.planar.tree_reduced, whose products are per body
    # already, and no longer tree_H_C or reduce: this variant now measures the same as "planar"
    "planar_ctrl_bsum": ("", False),
    # the planar step with the plant's 5 substeps unrolled (the push is launch-bound: fewer,
    # larger kernels per 1 ms period), alone and with command buffers around the loops
    "planar_unroll": ("", True),
    "planar_cmdbuf_unroll": (f"--xla_gpu_enable_command_buffer={CMDBUF}", True),
    # the hop's trace: 12 GEMM kernels per 1 ms period at ~85 us each (27 % of the hop), the small
    # per-element products (9x9 and smaller) given to Triton GEMMs over the batch. XLA emits a dot
    # as elementwise code below --xla_gpu_gemm_rewrite_size_threshold (default 100 elements of the
    # two operands' non-batch dimensions); raised, every such product fuses with its neighbours
    "planar_elemdot": (f"--xla_gpu_gemm_rewrite_size_threshold={ELEMDOT}", False),
    "planar_elemdot_f32": (f"--xla_gpu_gemm_rewrite_size_threshold={ELEMDOT}", False),
    "planar_elemdot_unroll": (f"--xla_gpu_gemm_rewrite_size_threshold={ELEMDOT}", True),
    # the controllers' tree before its ancestry sums were adds (physics.planar._chain_sums): the
    # baseline of that change, in the same call
    "planar_oldtree": ("", False),
    "planar_oldtree_profile": ("", False),
    "planar_oldtree_f32": ("", False),
    # the planar step's Jacobians and J-dot qd by forward mode (jax.jacfwd / jax.jvp of the points),
    # as before skippy.planar._kinematics wrote them in closed form; with oldtree: the session's start
    "planar_oldkin": ("", False),
    "planar_oldtree_oldkin": ("", False),
    "planar_oldtree_oldkin_f32": ("", False),
    "planar_grad": ("", False),  # planar + the forward-mode gradient of the push (no traces)
    "planar_elemdot_grad": (f"--xla_gpu_gemm_rewrite_size_threshold={ELEMDOT}", False),
    # the same products on cuBLAS instead of Triton
    "planar_cublas": ("--xla_gpu_enable_triton_gemm=false", False),
    # physics.mjx_planar.BARRIERS (where the planar step materialises its intermediates on a GPU):
    # none (the step as at d8c342c), the kinematics only, the solver's inputs only
    "planar_nobar": ("", False),
    "planar_barkin": ("", False),
    "planar_barsolver": ("", False),
    "planar_barchol": ("", False),
    # physics.mjx_planar.LINESEARCH = "unrolled": the line search's points without a reduction each
    # (the equality rows' quadratic summed once, the inequality rows added one by one)
    "planar_lsunroll": ("", False),
    "planar_lsunroll_f32": ("", False),
    "planar_lsunroll_profile": ("", False),
    # the same with each line-search iteration materialised (BARRIERS + "linesearch"): the unrolled
    # push compiled in 63 s against 10 s on an H100 host (run15), its iterations fused into one
    "planar_lsbar": ("", False),
    "planar_lsbar_f32": ("", False),
    # the hop's compile (<= 20 s; run15: 21.5 s with MJX's line search): LINESEARCH "reduce" now that
    # the GPU forms are chosen while tracing, and XLA's GPU compile options on the default step: no
    # autotuning, LLVM's cheaper passes. (--xla_gpu_enable_llvm_module_compilation_parallelism, in
    # the local CPU jaxlib's flag list, is rejected by the device's jaxlib 0.11.2 CUDA: run18.)
    # A hop-only worker needs ~120 s on these hosts: ~30 s of setup (the plant, the reference
    # state), ~36 s of compile, ~5 s of run (run18's 72 s cut all of them before they logged).
    "planar_reduce": ("", False),
    "planar_at0": ("--xla_gpu_autotune_level=0", False),
    # XLA's kernels compiled on 16 threads (deviceless on 2 cores: XLA 19.3 -> 15.5 s with 2
    # threads; on run24's H100 host the same 12.7 s hop compile, XLA 9.8 / 9.5 s: not kept)
    "planar_cpar": ("--xla_gpu_force_compilation_parallelism=16", False),
    "planar_cheapllvm": ("--xla_llvm_disable_expensive_passes=true", False),
    # the IMU calibration's three Newton steps unrolled in Python and the settled start once more,
    # as before they were one fori_loop (the 1 s hop's jaxpr 66.8k equations against 32.2k)
    "planar_newton3": ("", False),
    # the line search's 8 iterations as one fori_loop copy in every program, the push's too
    # (physics.mjx_planar.LINESEARCH_LOOP = True; run20 on an H200: the hop's compile 23.1 -> 19.7 s,
    # the push 0.122 -> 0.165 s; since then the default for the batched programs only)
    "planar_lsloop": ("", False),
    # written out in every program, the hop's too (LINESEARCH_LOOP = False: run20's planar)
    "planar_written": ("", False),
    # the controller's tree frames materialised (physics.mjx_planar.BARRIERS + "frames"): on XLA's
    # deviceless H100 compile the control period's own kernels issue 61 % fewer FP64 instructions
    # (recomputed rotations), for 3 more kernels a period (experiments.ptx_work)
    # (the default since run23: these two now equal planar / planar_f32, kept to rerun run23)
    "planar_frames": ("", False),
    "planar_frames_f32": ("", False),
    # without it (the default before run23, where frames raised the hop 3.39e7 -> 3.60e7 float64,
    # 4.93e7 -> 6.60e7 float32, one H200): the in-call baseline since "frames" is the default
    "planar_noframes": ("", False),
    "planar_noframes_f32": ("", False),
    # the plant's mass matrix materialised as its 45 distinct entries (BARRIERS "mass":
    # physics.mjx_planar.symmetric_barrier; deviceless a substep's FP64 instructions 82.9k -> 59.6k
    # an element, the whole hop 1.654e13 -> 1.272e13, the same 49 kernels a substep); on run24's
    # H100 slower all the same: float64 3.46e7 -> 3.22e7 steps/s, float32 6.41e7 -> 4.82e7
    "planar_mass": ("", False),
    "planar_mass_f32": ("", False),
    # the written-out line search in one fusion (BARRIERS = {"cholesky"}): the default before
    # 2026-12-25, the in-call baseline of the line search's barriers
    "planar_onepiece": ("", False),
    # the planar forms before 2026-12-25 (stacks for the 2-vectors, scatters for single entries,
    # sums for the small products: _stacked_forms): the hop's kernels per 1 ms period 278 -> 424 in
    # XLA's H100 compile (experiments.gpu_aot_compile), the in-call baseline of the change
    "planar_stacked": ("", False),
}
BARRIER_SETS = {"planar_nobar": (), "planar_barkin": ("kinematics",), "planar_barsolver": ("solver",),
                "planar_barchol": ("cholesky",)}


def _unrolled_newton():
    """Patch ``skippy.hop.settled_imu_calibration`` with the form before 2026-12-24: the Newton
    steps unrolled in Python, then the settled start evaluated once more at the result (the
    baseline of the loop, in the same call)."""
    import jax
    import jax.numpy as jnp

    from skippy_jax.skippy import hop as H

    def settled_imu_calibration(ctrl, pc, seen, q_ref, mx, cx_offset=0.0, iterations=3):
        def start(dq):
            return ctrl.init(pc, seen._replace(q4=seen.q4 - dq), q_ref, mx=mx, settled=True, cx_offset=cx_offset)

        dq = jnp.zeros((), seen.q4.dtype)
        for _ in range(iterations):
            c, dc = jax.jvp(lambda d: start(d).cxo, (dq,), (jnp.ones_like(dq),))
            dq = dq - c / dc
        return dq, start(dq)

    H.settled_imu_calibration = settled_imu_calibration


def _stacked_forms():
    """Patch the planar helpers with their forms before 2026-12-25: ``_perp`` and ``rotate`` as
    stacks, ``_crm`` / ``_crf`` as concatenates, ``set_entries`` as ``.at[].set`` scatters,
    ``mv`` / ``mm`` as sums over the contracted axis, wherever they were imported by name."""
    import jax.numpy as jnp

    from skippy_jax.physics import planar as PL
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import kinematics as K
    from skippy_jax.skippy import planar as SPL
    from skippy_jax.skippy import plant as SP

    def _perp(v):
        return jnp.stack([-v[..., 1], v[..., 0]], -1)

    def rotate(th, v):
        c, s = jnp.cos(th), jnp.sin(th)
        return jnp.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)

    def _crm(m, s):
        return jnp.concatenate([jnp.zeros_like(m[..., :1]),
                                m[..., :1] * _perp(s[..., 1:]) - s[..., :1] * _perp(m[..., 1:])], -1)

    def _crf(m, f):
        return jnp.concatenate([PL._cross2(m[..., 1:], f[..., 1:])[..., None], m[..., :1] * _perp(f[..., 1:])], -1)

    def set_entries(x, entries):
        x = jnp.asarray(x)
        for idx, v in entries:
            x = x.at[idx].set(jnp.asarray(v, x.dtype))
        return x

    def mv(A, x):
        return jnp.sum(A * x[..., None, :], -1)

    def mm(A, B):
        return jnp.sum(A[..., :, :, None] * B[..., None, :, :], -2)

    for mod in (PL, SPL, K, SC, SP):
        for name, f in (("_perp", _perp), ("rotate", rotate), ("_crm", _crm), ("_crf", _crf),
                        ("set_entries", set_entries), ("mv", mv), ("mm", mm)):
            if hasattr(mod, name):
                setattr(mod, name, f)


def _broadcast_sum_controller():
    """Patch ``physics.planar.tree_H_C`` and ``dp.dynamics.reduce`` (what Skippy's controller
    model calls) with the same products as multiplies and sums over the shared axis, so that XLA
    emits no batched ``dot`` for them (the same mathematics; round-off differs)."""
    import jax.numpy as jnp

    from skippy_jax.dp import dynamics as dyn
    from skippy_jax.physics import planar as PL

    def tree_H_C(mx, q, qd, st=None):
        st = PL.structure(mx) if st is None else st
        f = PL.frames(mx, q, st)
        dt = f.S.dtype
        qd = jnp.asarray(qd, dt)
        A = jnp.asarray(st.anc, dt)
        Mi = PL._inertias(mx, f.com, dt)
        J = A[:, :, None] * f.S[None, :, :]
        JM = jnp.sum(J[:, :, :, None] * Mi[:, None, :, :], axis=2)
        H = jnp.sum(JM[:, :, None, :] * J[:, None, :, :], axis=(0, 3))
        H = 0.5 * (H + H.T) + jnp.diag(mx.dof_armature.astype(dt))
        V = jnp.sum(J * qd[None, :, None], axis=1)
        Sq = f.S * qd[:, None]
        Vj = jnp.sum(jnp.asarray(st.janc, dt)[:, :, None] * Sq[None], axis=1)
        xi = PL._crm(Vj, Sq)
        g = mx.opt.gravity.astype(dt)
        a0 = jnp.stack([jnp.zeros((), dt), -g[0], -g[2]])
        a = jnp.sum(A[:, :, None] * xi[None], axis=1) + a0
        MV = jnp.sum(Mi * V[:, None, :], axis=-1)
        fb = jnp.sum(Mi * a[:, None, :], axis=-1) + PL._crf(V, MV)
        C = jnp.sum(f.S * jnp.sum(A[:, :, None] * fb[:, None, :], axis=0), -1)
        return H, C

    def reduce(H, C, G, g):
        HG = jnp.sum(H[:, :, None] * G[None, :, :], axis=1)
        return (jnp.sum(G[:, :, None] * HG[:, None, :], axis=0),
                jnp.sum(G * (C + jnp.sum(H * g[None, :], axis=1))[:, None], axis=0))

    from skippy_jax.physics import balance as BAL

    PL.tree_H_C = tree_H_C
    dyn.reduce = BAL.reduce = reduce


def _dense_ancestry_tree():
    """The controllers' tree as before its ancestry sums became adds along the tree (the "before"
    of ``planar_oldtree``): ``physics.planar._chain_sums`` as the products with the 0/1 ancestry
    matrices it replaced (``anc @ X``, ``janc @ X``), which XLA gives GEMM kernels of their own
    under ``vmap`` on a GPU (the same mathematics; round-off differs): 10 of the period's 12 GEMMs
    before (C_G's last contraction stays the elementwise sum it is now; ``janc @ X`` where only
    ``anc @ X`` is used is dropped by XLA)."""
    import jax.numpy as jnp

    from skippy_jax.physics import planar as PL

    def dense(st, X):
        anc, janc = (jnp.asarray(m, X.dtype) for m in (st.anc, st.janc))
        return jnp.tensordot(anc, X, 1), jnp.tensordot(janc, X, 1)

    PL._chain_sums = dense


def _forward_mode_kinematics():
    """The planar step's points' Jacobians and velocity-product accelerations by forward mode, as
    before ``skippy.planar._kinematics`` (the "before" of ``planar_oldkin``; equal to round-off)."""
    import jax

    from skippy_jax.skippy import planar as PS

    def kinematics(plant, p, D, q, qd):
        def pts(qq):
            return PS._points(plant, p, D, qq)

        com, th, sites = pts(q)
        acc_c, _, acc_s = jax.jvp(lambda qq: jax.jvp(pts, (qq,), (qd,))[1], (q,), (qd,))[1]
        Jc, Jt, Js = jax.jacfwd(pts)(q)
        return com, th, sites, Jc, Jt, Js, acc_c, acc_s

    PS._kinematics = kinematics


def _unroll_inner_scans():
    """``lax.scan`` of <= 5 steps (the plant's substeps in a control period, a push's 1 ms chunk)
    fully unrolled; longer scans as they are."""
    import jax

    scan = jax.lax.scan

    def patched(f, init, xs=None, length=None, **kw):
        n = length
        if n is None and xs is not None:
            n = jax.tree_util.tree_leaves(xs)[0].shape[0]
        if n is not None and n <= 5 and "unroll" not in kw:
            kw["unroll"] = True
        return scan(f, init, xs, length, **kw)

    jax.lax.scan = patched


SPLIT: dict = {}


def _compile(fn, *args):
    import jax

    t0 = time.perf_counter()
    tr = jax.jit(fn).trace(*args)
    t1 = time.perf_counter()
    lo = tr.lower()
    t2 = time.perf_counter()
    c = lo.compile()
    t3 = time.perf_counter()
    SPLIT.update(trace_s=t1 - t0, lower_s=t2 - t1, xla_s=t3 - t2)  # the last compile's parts
    return c, t3 - t0


def _run(c, *args, repeats=1):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(c(*args))  # the first call: the time when repeats = 0
    best = time.perf_counter() - t0 if repeats == 0 else float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(c(*args))
        best = min(best, time.perf_counter() - t0)
    return out, best


_FUSION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+) = [^\n]*?\b(?:fusion|custom-call)\([^\n]*?metadata=\{([^}]*)\}",
                     re.M)


def _stack_tables(hlo_text: str):
    """The module's FileNames / FunctionNames / FileLocations / StackFrames tables (XLA's text
    form names a source location by ``stack_frame_id``)."""
    tab, cur = {"FileNames": {}, "FunctionNames": {}, "FileLocations": {}, "StackFrames": {}}, None
    for line in hlo_text.splitlines():
        if line in tab:
            cur = line
            continue
        if cur and not line.strip():
            if line == "" and tab[cur]:
                cur = None
            continue
        if cur:
            k, _, v = line.partition(" ")
            if not k.isdigit():
                cur = None
                continue
            tab[cur][int(k)] = v.strip().strip('"') if cur in ("FileNames", "FunctionNames") else dict(
                (a, b) for a, b in re.findall(r"(\w+)=([^\s}]+)", v))
    return tab


def hlo_sources(hlo_text: str) -> dict:
    """Each fusion (and custom call) of an optimised HLO module's text -> ``file:line (op)`` of the
    JAX operation its metadata names (the fusion's root; the innermost frame in this package),
    keyed by the name a kernel gets in a trace (``.`` as ``_``)."""
    tab = _stack_tables(hlo_text)

    def frame(fid):
        first, seen = None, set()
        while fid in tab["StackFrames"] and fid not in seen:
            seen.add(fid)
            fr = tab["StackFrames"][fid]
            loc = tab["FileLocations"].get(int(fr["file_location_id"]), {})
            fn = tab["FileNames"].get(int(loc.get("file_name_id", -1)), "?")
            here = f"{fn.split('skippy_jax/')[-1]}:{loc.get('line', '?')} ({tab['FunctionNames'].get(int(loc.get('function_name_id', -1)), '?')})"
            first = first or here
            if "skippy_jax" in fn:
                return here
            parent = int(fr["parent_frame_id"])
            if parent == fid:
                break
            fid = parent
        return first or "?"

    out = {}
    for m in _FUSION.finditer(hlo_text):
        meta = m.group(2)
        sf = re.search(r"stack_frame_id=(\d+)", meta)
        op = re.search(r'op_name="([^"]*)"', meta)
        src = frame(int(sf.group(1))) if sf else "?"
        out[m.group(1).replace(".", "_")] = f"{src} [{op.group(1).split('/')[-1] if op else '?'}]"
    return out


def trace_summary(log_dir: str, steps: int, top: int = 15, hlo_text: str | None = None) -> dict:
    """The GPU side of a ``jax.profiler`` trace: kernels per step, busy fraction, the top kernels;
    with the compiled module's HLO text also the top kernel instances and the source lines whose
    kernels take the time (each kernel attributed to its fusion's root operation)."""
    fs = sorted(glob.glob(f"{log_dir}/plugins/profile/*/*.trace.json.gz"), key=os.path.getmtime)
    if not fs:
        return {"error": f"no trace under {log_dir}"}
    ev = json.load(gzip.open(fs[-1]))["traceEvents"]
    names = {e["pid"]: e["args"]["name"] for e in ev if e.get("ph") == "M" and e.get("name") == "process_name"}
    gpu = {pid for pid, n in names.items() if "GPU" in n or "/device:" in n}
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in ev
               if e.get("ph") == "M" and e.get("name") == "thread_name" and e.get("pid") in gpu}
    # the streams' kernels and copies; the derived lines ("XLA Ops", "XLA Modules", "Steps") repeat them
    streams = {k for k, n in threads.items() if n.lower().startswith("stream")}
    xs = [e for e in ev if e.get("ph") == "X" and e.get("pid") in gpu
          and (not streams or (e["pid"], e.get("tid")) in streams)]
    if not xs:
        return {"error": "no GPU events", "processes": sorted(names.values())}
    is_copy = [("memcpy" in e["name"].lower() or "memset" in e["name"].lower()) for e in xs]
    memcpy = [e for e, c in zip(xs, is_copy) if c]
    kern = [e for e, c in zip(xs, is_copy) if not c]  # one pass (``e not in memcpy`` was quadratic)
    t0 = min(e["ts"] for e in xs)
    t1 = max(e["ts"] + e.get("dur", 0) for e in xs)
    iv = sorted((e["ts"], e["ts"] + e.get("dur", 0)) for e in xs)
    busy, cur_s, cur_e = 0.0, None, None
    for s, e in iv:
        if cur_e is None or s > cur_e:
            if cur_e is not None:
                busy += cur_e - cur_s
            cur_s, cur_e = s, e
        else:
            cur_e = max(cur_e, e)
    busy += cur_e - cur_s
    by = collections.defaultdict(lambda: [0, 0.0])
    for e in kern:
        k = re.sub(r"[._]?\d+$", "", e["name"])
        by[k][0] += 1
        by[k][1] += e.get("dur", 0)
    tot = sum(v[1] for v in by.values()) or 1.0
    rows = sorted(by.items(), key=lambda kv: -kv[1][1])[:top]
    where = {}
    if hlo_text:
        src = hlo_sources(hlo_text)
        inst = collections.defaultdict(lambda: [0, 0.0])
        line = collections.defaultdict(lambda: [0, 0.0])
        for e in kern:
            n = e["name"].replace(".", "_")
            inst[n][0] += 1
            inst[n][1] += e.get("dur", 0)
            s_ = src.get(n, "?").split(" [")[0]
            line[s_][0] += 1
            line[s_][1] += e.get("dur", 0)
        where = {"instances": [{"kernel": k, "source": src.get(k, "?"), "per_step": v[0] / steps, "ms": v[1] / 1e3,
                                "share": v[1] / tot} for k, v in sorted(inst.items(), key=lambda kv: -kv[1][1])[:30]],
                 "by_source_line": [{"source": k, "kernels_per_step": v[0] / steps, "ms": v[1] / 1e3, "share": v[1] / tot}
                                    for k, v in sorted(line.items(), key=lambda kv: -kv[1][1])[:30]],
                 "attributed": sum(v[1] for k, v in line.items() if k != "?") / tot}
    return {**where, "threads": sorted(set(threads.values())), "span_ms": (t1 - t0) / 1e3, "busy_fraction": busy / max(t1 - t0, 1e-9),
            "kernels": len(kern), "kernels_per_step": len(kern) / steps,
            "mean_kernel_us": sum(e.get("dur", 0) for e in kern) / max(len(kern), 1),
            "memcpy": len(memcpy), "memcpy_per_step": len(memcpy) / steps,
            "top": [{"kernel": k, "count": v[0], "per_step": v[0] / steps, "ms": v[1] / 1e3,
                     "share": v[1] / tot} for k, v in rows]}


def _trace(fn, args, out: Path, tag: str, steps: int) -> dict:
    """One call of ``fn`` under ``jax.profiler.trace``; the raw trace copied flat to
    ``out/trace_<tag>.json.gz``, its GPU summary returned."""
    import shutil

    import jax

    d = out / f"trace_{tag}"
    t0 = time.perf_counter()
    with jax.profiler.trace(str(d)):
        jax.block_until_ready(fn(*args))
    t1 = time.perf_counter()
    fs = sorted(glob.glob(f"{d}/plugins/profile/*/*.trace.json.gz"), key=os.path.getmtime)
    if fs:
        shutil.copy(fs[-1], out / f"trace_{tag}.json.gz")
    hlo = fn.as_text() if hasattr(fn, "as_text") else None
    r = trace_summary(str(d), steps, hlo_text=hlo)
    shutil.rmtree(d, ignore_errors=True)
    return {**r, "trace_s": t1 - t0, "parse_s": time.perf_counter() - t1}


def parse_spec(spec: str):
    """``name[@batch][:part+part]``: a variant at another batch than the hop's 16384 (plant and hop),
    measuring only some of ``push``, ``plant``, ``hop``. Returns (name, batch or None, parts, tag):
    ``tag`` names its files (``name_b65536_hop``)."""
    m = re.fullmatch(r"([a-z0-9_]+)(?:@(\d+))?(?::([a-z+]+))?", spec)
    if not m or m.group(1) not in VARIANTS:
        raise ValueError(f"variant spec {spec!r}: expected NAME[@BATCH][:PARTS] with NAME in {sorted(VARIANTS)}")
    name, b, parts = m.group(1), m.group(2), m.group(3)
    parts = tuple(parts.split("+")) if parts else ("push", "plant", "hop")
    bad = [x for x in parts if x not in ("push", "plant", "hop")]
    if bad:
        raise ValueError(f"variant spec {spec!r}: unknown parts {bad}; known: push, plant, hop")
    tag = name + (f"_b{b}" if b else "") + ("" if m.group(3) is None else "_" + "_".join(parts))
    return name, (int(b) if b else None), parts, tag


def worker(spec: str, out: Path, quick: bool):
    name, batch, parts, tag = parse_spec(spec)
    import jax
    import jax.numpy as jnp
    import numpy as np

    f32 = "f32" in name
    step = "planar" if name.startswith("planar") else "mjx"
    jax.config.update("jax_enable_x64", not f32)
    if VARIANTS[name][1]:
        _unroll_inner_scans()
    if name == "planar_ctrl_bsum":
        _broadcast_sum_controller()
    if "oldtree" in name:
        _dense_ancestry_tree()
    if "oldkin" in name:
        _forward_mode_kinematics()
    if name in BARRIER_SETS:
        import skippy_jax.physics.mjx_planar as MP

        MP.BARRIERS = frozenset(BARRIER_SETS[name])
    if name == "planar_newton3":
        _unrolled_newton()
    if name == "planar_stacked":
        _stacked_forms()
    if name == "planar_lsloop":
        import skippy_jax.physics.mjx_planar as MP

        MP.LINESEARCH_LOOP = True
    if name == "planar_reduce":
        import skippy_jax.physics.mjx_planar as MP

        MP.LINESEARCH = "reduce"
    if name == "planar_onepiece":  # the default before 2026-12-25: the line search one fusion
        import skippy_jax.physics.mjx_planar as MP

        MP.BARRIERS = MP.BARRIERS - {"linesearch"}
        MP.LINESEARCH_LOOP = False
    if "planar_frames" in name:
        import skippy_jax.physics.mjx_planar as MP

        MP.BARRIERS = MP.BARRIERS | {"frames"}
    if "planar_noframes" in name:
        import skippy_jax.physics.mjx_planar as MP

        MP.BARRIERS = MP.BARRIERS - {"frames"}
    if "planar_mass" in name:  # the plant's mass matrix materialised packed (BARRIERS "mass")
        import skippy_jax.physics.mjx_planar as MP

        MP.BARRIERS = MP.BARRIERS | {"mass"}
    if name == "planar_written":  # the line search written out in every program (run20's planar)
        import skippy_jax.physics.mjx_planar as MP

        MP.LINESEARCH_LOOP = False
    if "lsunroll" in name or "lsbar" in name:
        import skippy_jax.physics.mjx_planar as MP

        MP.LINESEARCH_LOOP = False
        MP.LINESEARCH = "unrolled"
        if "lsbar" in name:
            MP.BARRIERS = MP.BARRIERS | {"linesearch"}
            MP.LINESEARCH_BARRIER_EVERY = 1  # each iteration apart, as run17 measured it
        else:  # one fusion, as these variants measured before 2026-12-25
            MP.BARRIERS = MP.BARRIERS - {"linesearch"}
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    import skippy_jax.physics.mjx_planar as MP

    res = {"variant": name, "spec": spec, "barriers": sorted(MP.BARRIERS), "linesearch": MP.LINESEARCH, "xla_flags": os.environ.get("XLA_FLAGS", ""), "unroll": VARIANTS[name][1],
           "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
           "dtype": "float32" if f32 else "float64", "step": step}
    p = sj.load("models/skippy2d.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32 if f32 else jnp.float64), p)
    plant = SP.build_skippy_plant(p, step=step)
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    prof = jnp.asarray(H.DEFAULT_PROFILE)
    d0 = ref.d
    B = 2 if quick else (batch or 16384)
    t_push = 0.02 if quick else H.DEFAULT_T_PUSH
    n_push = int(round(t_push / float(p.sim.dt)))

    def log(k, v):
        res[k] = v
        print(name, k, json.dumps(v)[:400], flush=True)

    only_hop = name == "hop_profile" or "push" not in parts
    # one push, batch 1
    vz = lambda x: H.push_rollout(plant, p, x, d0, t_push, 0.0).vcom[1]  # noqa: E731
    if not only_hop:  # hop_profile measures the hop alone (nothing logged for the others)
        c, tc = _compile(vz, prof)
        v, tr = _run(c, prof, repeats=3)
        log("push", {"steps": n_push, "compile_s": tc, **SPLIT, "run_s": tr, "us_per_step": 1e6 * tr / n_push,
                     "v": float(v)})
    if name in GRAD_FORWARD and not only_hop:  # the optimiser's gradient: forward mode (11 tangents vmapped)
        c, tc = _compile(jax.jacfwd(vz), prof)
        g, tr = _run(c, prof, repeats=3)
        log("grad_forward", {"compile_s": tc, "run_s": tr, "forward_passes": tr / res["push"]["run_s"],
                             "finite": bool(np.all(np.isfinite(np.asarray(g))))})
    if name in PROFILED and not only_hop:  # a short push (120 steps): the trace of every step of the whole one is large
        t_s = 0.024
        n_s = int(round(t_s / float(p.sim.dt)))
        cs, _ = _compile(lambda x: H.push_rollout(plant, p, x, d0, t_s, 0.0).vcom[1], prof)
        _run(cs, prof)
        log("push_trace", _trace(cs, (prof,), out, "push", n_s))

    # the plant step alone at the hop's batch
    n_pl = 50 if quick else 2000
    scales = 1.0 + 0.01 * jnp.linspace(-1.0, 1.0, B)

    def plant_only(s):
        return jax.lax.scan(lambda d, _: (SP.skippy_step(plant, p, d, s * ref.voltage), None), d0, None,
                            length=n_pl)[0].qpos

    if name != "hop_profile" and "plant" in parts:
        c, tc = _compile(jax.vmap(plant_only), scales)
        q, tr = _run(c, scales)
        log("plant", {"batch": B, "steps": n_pl, "compile_s": tc, "run_s": tr, "steps_per_s": B * n_pl / tr,
                      "finite": bool(np.all(np.isfinite(np.asarray(q))))})
    if name in PROFILED and "plant" in parts:  # 50 steps of the same batch
        n_s = 50

        def plant_short(s):
            return jax.lax.scan(lambda d, _: (SP.skippy_step(plant, p, d, s * ref.voltage), None), d0, None,
                                length=n_s)[0].qpos

        cs, _ = _compile(jax.vmap(plant_short), scales)
        _run(cs, scales)
        log("plant_trace", _trace(cs, (scales,), out, "plant", n_s))

    # the whole hop at the hop's batch (the bench's: 2 s)
    if "hop" not in parts:
        (out / f"{tag}.json").write_text(json.dumps(res, indent=1))
        return
    total = 1.0 if quick or name in PROFILED else 2.0  # HopConfig's shortest hop is 1 s
    cfg = H.HopConfig(t_total=total)
    n_hop = int(round(cfg.t_total / cfg.balance.control_dt)) * cfg.balance.substeps
    # every metric, as skippy bench's hop cases and `skippy hop` return them (until 2026-12-24 the
    # take-off velocity alone, which let XLA drop the trajectory's other outputs: a smaller program)
    hop = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1])
    c, tc = _compile(hop, scales)
    m, tr = _run(c, scales, repeats=0)
    vt = m.v_takeoff
    log("hop", {"batch": B, "t_total": total, "steps": n_hop, "compile_s": tc, **SPLIT, "run_s": tr,
                "steps_per_s": B * n_hop / tr, "hops_per_s": B / tr,
                "v_takeoff_mean": float(np.nanmean(np.asarray(vt)))})
    if name in PROFILED:  # the profile worker's hop is 1 s (a large trace)
        log("hop_trace", _trace(c, (scales,), out, "hop", n_hop))
    (out / f"{tag}.json").write_text(json.dumps(res, indent=1))


def anchor(quick: bool) -> dict:
    """MuJoCo C on all host threads on the same MJCF (the bench's anchor), on the CPU."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import skippy_jax as sj
    from skippy_jax.app.bench import mujoco_c_case
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import plant as SP

    p = sj.load("models/skippy2d.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
    plant = SP.build_skippy_plant(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    B, n = (16, 200) if quick else (4096, 1000)
    u = float(ref.voltage) * (1.0 + 1e-3 * np.linspace(-1.0, 1.0, B))[:, None]
    return mujoco_c_case("skippy", "MuJoCo C rollout, skippy2d plant MJCF", plant.mj,
                         np.tile(np.asarray(ref.d.qpos), (B, 1)), np.tile(np.asarray(ref.d.qvel), (B, 1)), u, n, 1)


def summary(out: Path, anc: dict, names) -> str:
    c = anc["steps_per_s"]
    L = [f"MuJoCo C anchor (same call): {c:.3g} steps/s ({anc.get('threads')} threads, batch {anc['batch']})", "",
         "| variant | XLA flags / unroll | push compile (s) | push run (s) | us/step | plant steps/s | "
         "plant x C | hop compile (s) | hop run (s) | hop steps/s | hop x C |", "|" + " --- |" * 11]
    for n in names:
        f = out / f"{parse_spec(n)[3]}.json"
        if not f.exists():
            L.append(f"| {n} | failed (see log) |" + " |" * 9)
            continue
        r = json.loads(f.read_text())
        pu, pl, h = r.get("push", {}), r.get("plant", {}), r.get("hop", {})
        bh = f", batch {h['batch']}" if h.get("batch", 16384) != 16384 else ""
        def g(d, k, fmt, scale=1.0):  # blank where the part was not measured
            return format(d[k] / scale, fmt) if k in d else ""

        L.append(f"| {n} ({r.get('dtype', 'float64')}, hop {h.get('t_total', 0):g} s{bh}) | {r['xla_flags'] or '-'} / {r['unroll']} | "
                 f"{g(pu, 'compile_s', '.1f')} | {g(pu, 'run_s', '.3f')} | {g(pu, 'us_per_step', '.0f')} | "
                 f"{g(pl, 'steps_per_s', '.3g')} | {g(pl, 'steps_per_s', '.1f', c)} | {g(h, 'compile_s', '.1f')} | "
                 f"{g(h, 'run_s', '.2f')} | {g(h, 'steps_per_s', '.3g')} | {g(h, 'steps_per_s', '.1f', c)} |")
        for k in ("push_trace", "plant_trace", "hop_trace"):
            if k in r:
                t = r[k]
                if "error" in t:
                    L.append(f"\n{k}: {t}")
                    continue
                L += ["", f"**{k}** ({n}): {t['kernels_per_step']:.1f} kernels per plant step, mean "
                      f"{t['mean_kernel_us']:.2f} us, GPU busy {100 * t['busy_fraction']:.0f} % of "
                      f"{t['span_ms']:.1f} ms, {t['memcpy_per_step']:.2f} copies per step", "",
                      "| kernel | per step | ms | share |", "| --- | --- | --- | --- |"]
                L += [f"| {x['kernel']} | {x['per_step']:.2f} | {x['ms']:.2f} | {100 * x['share']:.1f} % |"
                      for x in t["top"]]
                if t.get("by_source_line"):
                    L += ["", f"where it goes ({100 * t['attributed']:.0f} % of the kernel time attributed to a source line):", "",
                          "| source line (fusion root) | kernels per step | ms | share |", "| --- | --- | --- | --- |"]
                    L += [f"| {x['source']} | {x['kernels_per_step']:.2f} | {x['ms']:.2f} | {100 * x['share']:.1f} % |"
                          for x in t["by_source_line"][:20]]
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--variants", default="base,profile,cmdbuf,unroll")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--worker")
    ap.add_argument("--timeout", type=float, default=300.0, help="s per worker")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.worker:
        return worker(a.worker, out, a.quick)
    names = [n for n in a.variants.split(",") if n]
    try:
        specs = {n: parse_spec(n) for n in names}
    except ValueError as e:
        ap.error(f"--variants: {e}")
    env0 = dict(os.environ)
    os.environ["JAX_PLATFORMS"] = "cpu"  # the driver leaves the GPU to the workers
    anc = anchor(a.quick)
    print("anchor", json.dumps(anc), flush=True)
    (out / "anchor.json").write_text(json.dumps(anc, indent=1))
    for n in names:
        env = dict(env0)
        name, _, _, tag = specs[n]
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + VARIANTS[name][0]).strip()
        t0 = time.perf_counter()
        try:
            with open(out / f"{tag}.log", "w") as logf:  # kept under --out: a call cut by its limit still returns it
                r = subprocess.run([sys.executable, "-m", "experiments.gpu_profile", "--out", str(out), "--worker", n]
                                   + (["--quick"] if a.quick else []), env=env, timeout=a.timeout,
                                   stdout=logf, stderr=subprocess.STDOUT)
            print((out / f"{tag}.log").read_text()[-3000:], flush=True)
            print(f"worker {n}: rc {r.returncode}, {time.perf_counter() - t0:.0f} s", flush=True)
        except subprocess.TimeoutExpired:
            print(f"worker {n}: timed out after {a.timeout:.0f} s", flush=True)
        md = summary(out, anc, names)
        (out / "summary.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
