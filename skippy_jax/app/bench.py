"""``skippy bench``: the product's throughput beside its anchors, measured in the same run.

Speed targets live here, never in timed tests. Two groups, each with its own anchors on the same
MJCF, measured in one run (one process) so that every ratio is between numbers of the same machine
and the same run; a run of one group keeps the other group's cases from an earlier run on the same
device (:func:`merge_earlier`), each group still against its own anchor:

* ``dp`` (float32, as the product runs the double pendulums): the rolling DP plant MJCF
  (``dp.model.plant_xml``) stepped open loop by MuJoCo C (``mujoco.rollout`` on all host
  threads, float64 as MuJoCo C always is) and by generic MJX (``mjx.step`` vmapped and scanned,
  MuJoCo's default solver settings, 100 iterations / 50 line-search iterations, and the MJCF as
  written, ``iterations = 1``); then ours: the closed loop (``dp.loop.closed_loop``, rolling
  controller, torque mode, a smooth-step command) on the ideal plant and on the MJX plant.
* ``skippy`` (float64, as the product runs Skippy): the skippy2d plant MJCF
  (``skippy.plant.skippy_plant_xml``, what ``skippy model skippy2d --xml`` writes) open loop by
  MuJoCo C and generic MJX (both without the JAX-side springs), then ours: the balance
  (``skippy.control.balance_rollout``), the whole hop (``skippy.hop.hop_rollout``) batched, our
  plant step alone open loop at the hop's batch (how much of the hop is the plant), one push
  (``skippy.hop.push_rollout``, the 11-sample profile) forward, and the take-off velocity's
  gradient by reverse mode (``jax.grad``), forward mode (``jax.jacfwd``: 11 tangents vmapped)
  and central finite differences (22 pushes vmapped).

Each case: compile time (trace + lower + XLA compile) apart from run time (best of ``repeats``
steady calls), plant steps per second, the ratio to its group's MuJoCo C anchor (the gradient
cases: time in forward passes), and FLOPs per plant step from XLA's ``cost_analysis`` of one step
(XLA counts a loop body once, so one step is lowered on its own; a closed loop adds its
controller's evaluation / substeps) times steps/s against the card's FP32 or FP64 peak
(:data:`PEAKS`). Written atomically: ``<out>/<device>.json`` and ``<out>/<device>.md``, with
``<device>`` the JAX device kind and the host CPU.
"""

from __future__ import annotations

import copy
import json
import os
import platform
import re
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# Datasheet peaks (FLOP/s, non-tensor-core) by device kind: NVIDIA H100 SXM5 67 TFLOP/s FP32,
# 34 TFLOP/s FP64 (the H200 has the same GH100 SMs and clocks); None where unknown (CPUs).
PEAKS = {"H100": {"float32": 67e12, "float64": 34e12}, "H200": {"float32": 67e12, "float64": 34e12}}

GROUPS = ("dp", "skippy")

# batch sizes and horizons; --quick: tiny, for a 2-core CPU
SIZES = {
    False: dict(c_batch=4096, c_steps=1000, mjx_batch=65536, mjx_steps=500, dp_batch=65536, dp_duration=1.0,
                sk_c_batch=4096, sk_c_steps=1000, sk_mjx_batch=4096, sk_mjx_steps=250, sk_repeats=1, bal_batch=4096,
                bal_duration=0.5, hop_batch=16384, hop_total=2.0, hop_repeats=0, plant_steps=2000, t_push=None, repeats=1,
                before=True, hop_batch_big=65536, f32=True),
    True: dict(c_batch=64, c_steps=200, mjx_batch=8, mjx_steps=50, dp_batch=8, dp_duration=0.05,
               sk_c_batch=16, sk_c_steps=200, sk_mjx_batch=2, sk_mjx_steps=20, sk_repeats=1, bal_batch=2,
               bal_duration=0.02, hop_batch=2, hop_total=1.0, hop_repeats=0, plant_steps=50, t_push=0.02, repeats=1,
               before=False, hop_batch_big=None, f32=False),
}


# --------------------------------------------------------------------------------------------
# The machine
# --------------------------------------------------------------------------------------------


def host_cpu() -> str:
    """The host CPU's model name (Linux /proc/cpuinfo; else platform's)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_threads() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def device_info() -> dict:
    d = jax.devices()
    kind = str(d[0].device_kind)
    cpu, n = host_cpu(), host_threads()
    slug = re.sub(r"[^a-z0-9]+", "-", f"{kind} {cpu} {n}t".lower()).strip("-")
    peak = next((v for k, v in PEAKS.items() if k in kind), {"float32": None, "float64": None})
    return {"name": slug, "backend": jax.default_backend(), "device_kind": kind, "count": len(d),
            "host_cpu": cpu, "host_threads": n, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "peak_flops": peak,
            # a warm persistent compilation cache turns compile_s into cache-load times
            "compilation_cache": jax.config.jax_compilation_cache_dir or None,
            # the XLA options the compile and run times were measured under
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def _finite(tree) -> bool:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
    return bool(all(np.all(np.isfinite(x)) for x in leaves if np.issubdtype(x.dtype, np.floating)))


def _sharded(x):
    """The batch axis over all local devices (one GPU, several, or the CPU run the same code)."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devs = np.array(jax.devices())
    if len(devs) == 1 or x.shape[0] % len(devs):
        return x
    return jax.device_put(x, NamedSharding(Mesh(devs, ("batch",)), PartitionSpec("batch")))


class _Compiler:
    """Every compile of a run, done ahead in parallel on the host's cores.

    The run goes through the groups twice with the same calls in the same order: a first pass
    (``planning``) only traces and lowers each function (main thread, timed) and hands the XLA
    compile to a thread pool (XLA releases the GIL), returning zeros of the output's shape; the
    second pass takes the n-th compiled executable for its n-th call and times the runs. A case's
    ``compile_s`` is its lowering plus its own compile's wall time, measured while the other
    compiles ran beside it on the other cores (``compile_parallel`` in the JSON says so)."""

    def __init__(self):
        self.planning = False
        self.pool = None
        self.futures: list = []
        self.i = 0

    def compile(self, fn, *args):
        """(compiled, compile_s) of ``jax.jit(fn)`` at ``args``."""
        if self.pool is None:  # not planned: compile here
            t0 = time.perf_counter()
            c = jax.jit(fn).lower(*args).compile()
            return c, time.perf_counter() - t0
        if self.planning:
            t0 = time.perf_counter()
            lowered = jax.jit(fn).lower(*args)
            t_lower = time.perf_counter() - t0

            def job(lowered=lowered, t_lower=t_lower):
                t0 = time.perf_counter()
                c = lowered.compile()
                return c, t_lower + time.perf_counter() - t0

            self.futures.append((self.pool.submit(job), lowered.out_info))
            return None, 0.0
        fut, _ = self.futures[self.i]
        self.i += 1
        return fut.result()

    def dummy(self):
        """Zeros shaped as the output of the last planned function."""
        shape = self.futures[-1][1]
        return jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), shape)


_COMPILER = _Compiler()


def timed(fn, *args, repeats: int = 2):
    """(output, compile_s, run_s): ``jax.jit(fn)`` lowered and compiled (timed apart), then the best
    of ``repeats`` steady calls after a first one (``repeats = 0``: the first call after the
    compile is the time, for the long cases)."""
    compiled, t_compile = _COMPILER.compile(fn, *args)
    if compiled is None:  # planning pass
        return _COMPILER.dummy(), 0.0, 1.0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    runs = [time.perf_counter() - t0] if repeats == 0 else []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return out, t_compile, min(runs)


def _cost_analysis(fn, *args) -> dict:
    compiled, _ = _COMPILER.compile(fn, *args)
    if compiled is None:
        return {}
    try:
        ca = compiled.cost_analysis()
    except Exception:  # noqa: BLE001  (a backend without cost analysis)
        return {}
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else {}
    return ca or {}


def flops(fn, *args) -> float | None:
    """XLA's FLOP count of ``jax.jit(fn)`` at ``args`` (None where the backend gives none)."""
    f = _cost_analysis(fn, *args).get("flops")
    return float(f) if f is not None and f >= 0 else None


def cost(fn, *args) -> dict:
    """FLOPs and bytes accessed of ``jax.jit(fn)`` at ``args`` (XLA's cost analysis)."""
    ca = _cost_analysis(fn, *args)
    return {"flops": float(ca.get("flops", float("nan"))), "bytes": float(ca.get("bytes accessed", float("nan")))}


def case(group, what, *, batch, steps, dtype, compile_s, run_s, finite, flops_per_step=None, **extra) -> dict:
    sps = batch * steps / run_s
    return {"group": group, "what": what, "batch": int(batch), "steps": int(steps), "dtype": np.dtype(dtype).name,
            "compile_s": float(compile_s), "run_s": float(run_s), "steps_per_s": float(sps),
            "flops_per_step": flops_per_step, "finite": bool(finite), **extra}


# --------------------------------------------------------------------------------------------
# Anchors: MuJoCo C rollout and generic MJX on the same MJCF
# --------------------------------------------------------------------------------------------


def mujoco_c_case(group, what, mj, qpos, qvel, ctrl, nstep, repeats):
    """``mujoco.rollout`` of ``mj`` open loop on all host threads: ``qpos`` (B, nq) start states,
    ``ctrl`` (B, nu) held. No JAX compile (compile_s is the first call's extra time)."""
    from mujoco import rollout

    B = qpos.shape[0]
    if _COMPILER.planning:
        return case(group, what, batch=B, steps=nstep, dtype="float64", compile_s=0.0, run_s=1.0, finite=True)
    n = host_threads()
    data = [mujoco.MjData(mj) for _ in range(n)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(mj)
    size = mujoco.mj_stateSize(mj, spec)
    init = np.empty((B, size))
    for i in range(B):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        mujoco.mj_getState(mj, d, init[i], spec)
    u = np.repeat(np.asarray(ctrl, float)[:, None, :], nstep, axis=1)
    out = np.empty((B, nstep, size))
    t0 = time.perf_counter()
    rollout.rollout(mj, data, init, u, state=out)
    t_first = time.perf_counter() - t0
    runs = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        rollout.rollout(mj, data, init, u, state=out)
        runs.append(time.perf_counter() - t0)
    t = min(runs)
    return case(group, what, batch=B, steps=nstep, dtype="float64", compile_s=max(t_first - t, 0.0),
                run_s=t, finite=np.all(np.isfinite(out[:, -1])), threads=n)


def _solver_settings(mj: mujoco.MjModel, default: bool) -> mujoco.MjModel:
    m = copy.deepcopy(mj)
    if default:  # MuJoCo's defaults (the MJCF's <option> says 1 / 8)
        m.opt.iterations, m.opt.ls_iterations = 100, 50
    return m


def mjx_generic_case(group, what, mj, qpos, qvel, ctrl, nstep, repeats, *, default_solver: bool):
    """Generic MJX: ``mjx.step`` vmapped over the batch and scanned open loop, ctrl held."""
    from skippy_jax._compat import mjx

    mx = mjx.put_model(_solver_settings(mj, default_solver))
    d0 = mjx.make_data(mx)
    dt = d0.qpos.dtype

    def one(qp, qv, u):
        d = d0.replace(qpos=qp, qvel=qv, ctrl=u)
        return jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=nstep)[0].qpos

    args = tuple(_sharded(jnp.asarray(a, dt)) for a in (qpos, qvel, ctrl))
    out, tc, tr = timed(jax.vmap(one), *args, repeats=repeats)
    f = flops(lambda qp, qv, u: mjx.step(mx, d0.replace(qpos=qp, qvel=qv, ctrl=u)).qpos,
              *(a[0] for a in args))
    return case(group, what, batch=qpos.shape[0], steps=nstep, dtype=dt, compile_s=tc, run_s=tr,
                finite=_finite(out), flops_per_step=f,
                solver=f"Newton, iterations {mx.opt.iterations}, ls_iterations {mx.opt.ls_iterations}")


# --------------------------------------------------------------------------------------------
# Double pendulum (float32)
# --------------------------------------------------------------------------------------------


def _ideal_step_mjx(tree, p, s, tau2):
    """The ideal plant's RK4 step with H and C from MJX (``plants.dp_ideal_accel_mjx``): the
    ideal plant as it was before the closed form, kept for the benchmark's before/after."""
    from skippy_jax.dp import plants as pl
    from skippy_jax.dp.model import apply_params

    mx = apply_params(tree, p)
    return pl.rk4_step(lambda y, yd: pl.dp_ideal_accel_mjx(tree, p, y, yd, tau2, mx=mx), s, p.sim.dt)


def dp_group(sz: dict, log) -> dict:
    import skippy_jax as sj
    from skippy_jax.signals import commands as cmds
    from skippy_jax.dp.control import control_law, controller_params, tc_star
    from skippy_jax.dp.loop import TORQUE, closed_loop, metrics
    from skippy_jax.dp.model import apply_params, build_plant, build_tree
    from skippy_jax.dp.plants import make_plant

    out = {}
    dtype = jnp.float32
    p = sj.load("models/rolling_dp.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), p)
    r = float(p.contact.radius)
    mj = build_plant(p).mj  # the mjx plant's MJCF (planar free body, sphere foot, plane)
    R = sz["repeats"]

    def starts(B):  # leans 0..0.05 rad, at rest, on the ground (x, z, q1, q2)
        q1 = np.linspace(0.0, 0.05, B)
        qpos = np.stack([np.zeros(B), np.full(B, r), q1, np.zeros(B)], axis=1)
        return qpos, np.zeros_like(qpos), np.zeros((B, mj.nu))

    out["mujoco_c_dp"] = mujoco_c_case("dp", "MuJoCo C rollout, rolling DP plant MJCF, open loop", mj,
                                       *starts(sz["c_batch"]), sz["c_steps"], R)
    log("mujoco_c_dp", out["mujoco_c_dp"])
    for key, default in (("mjx_dp_default", True), ("mjx_dp_iter1", False)):
        out[key] = mjx_generic_case("dp", "generic MJX (mjx.step vmapped), same MJCF, open loop", mj,
                                    *starts(sz["mjx_batch"]), sz["mjx_steps"], R, default_solver=default)
        log(key, out[key])

    T = sz["dp_duration"]
    c = cmds.smooth_step(1e-3, amplitude=0.2, t_step=0.2 * T, rise=0.3 * T, duration=T)
    qc, dqc, ddqc = (jnp.asarray(x, dtype) for x in (c.q, c.dq, c.ddq))
    tree = build_tree(p)
    B = sz["dp_batch"]
    radii = _sharded(jnp.linspace(0.0, 0.08, B, dtype=dtype))
    pc0, contact = controller_params(p, "rolling")
    Ts = jax.jit(lambda pc: tc_star(tree, pc, contact))(pc0)  # jitted: eager MJX dispatches op by op
    y, yd = jnp.asarray([0.01, 0.0], dtype), jnp.zeros(2, dtype)
    f_law = flops(lambda y, yd: control_law(tree, pc0, y, yd, jnp.asarray(0.0, dtype), Ts, contact=contact,
                                            mx=apply_params(tree, pc0)).tau, y, yd)
    ideal = make_plant(p, "ideal")
    # before: the ideal plant with H, C from four MJX evaluations per RK4 step (the reference of
    # the closed form; same loop, same numbers to round-off)
    before = ideal._replace(step=_ideal_step_mjx)
    mjx_plant = make_plant(p, "mjx")
    kinds = [("ideal", ideal), ("ideal_mjx_HC", before), ("mjx", mjx_plant), ("mjx_planar", mjx_plant)]
    if not sz["before"]:  # --quick: the before/after pair and the planar step cost long compiles on a small CPU
        kinds = [kinds[0], kinds[2]]
    for kind, pl_ in kinds:
        # "mjx_planar": the same MJX plant with sim.plant_step = "planar" (physics.mjx_planar.dp_step)
        p_k = p.set("sim.plant_step", "planar") if kind == "mjx_planar" else p

        def one(rr, pl_=pl_, p=p_k):
            pp = p.set("contact.radius", rr)
            pc, ct = controller_params(pp, "rolling")
            tr = closed_loop(pl_, tree, pp, pc, ct, qc, dqc, ddqc, options=TORQUE)
            return metrics(tr).rms_error, tr.y[-1]

        res, tc, trun = timed(jax.vmap(one), radii, repeats=R)
        # FLOPs per plant step: one plant step + one controller evaluation / 5 substeps
        s0 = jax.eval_shape(lambda pp: pl_.init(pp, 0.01, 0.0), p)  # the cost needs shapes only
        f_step = flops(lambda s: pl_.step(pl_.model, p_k, s, jnp.asarray(0.1, dtype)), s0)
        fps = None if f_step is None or f_law is None else f_step + f_law / 5
        key = f"ours_dp_{kind}"
        what = {"ideal": "ideal plant (closed-form H, C)", "ideal_mjx_HC": "ideal plant, H and C from MJX "
                "(4 evaluations per RK4 step: before)", "mjx": "MJX plant",
                "mjx_planar": "MJX plant, planar step (sim.plant_step = planar)"}[kind]
        out[key] = case("dp", f"ours: closed loop, {what}, rolling controller, torque mode", batch=B,
                        steps=qc.shape[0] * 5, dtype=dtype, compile_s=tc, run_s=trun, finite=_finite(res),
                        flops_per_step=fps, flops_plant_step=f_step, flops_controller=f_law)
        if kind == "ideal":
            res_cf = res
        elif kind == "ideal_mjx_HC":  # the same loop to float32 round-off
            out[key]["max_abs_diff_vs_closed_form"] = float(max(
                np.max(np.abs(np.asarray(a) - np.asarray(b))) for a, b in zip(res, res_cf)))
        elif kind == "mjx":
            res_mjx = res
        elif kind == "mjx_planar":  # the same loop to float32 round-off
            out[key]["max_abs_diff_vs_mjx_step"] = float(max(
                np.max(np.abs(np.asarray(a) - np.asarray(b))) for a, b in zip(res, res_mjx)))
        log(key, out[key])
    return out


# --------------------------------------------------------------------------------------------
# Skippy (float64)
# --------------------------------------------------------------------------------------------


def host_push_case(n_push: int, t_push: float, repeats: int) -> dict:
    """One push (``push_rollout``, planar step, float64) built and run on the host's CPU device
    (``jax.devices("cpu")``) in a GPU run: the latency case where the accelerator is not the
    device for it. Compiled here, not ahead (the parallel compiles target the default device)."""
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    cpu = jax.devices("cpu")[0]
    with jax.default_device(cpu):
        p = sj.load("models/skippy2d.toml")
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
        plant = SP.build_skippy_plant(p, step="planar")
        d0 = SC.reference_state(plant, p, SC.REFERENCE_Q10).d
        x = jnp.asarray(H.DEFAULT_PROFILE)

        def vz(x):
            return H.push_rollout(plant, p, x, d0, t_push, 0.0).vcom[1]

        t0 = time.perf_counter()
        c = jax.jit(vz).lower(x).compile()
        tc = time.perf_counter() - t0
        v = jax.block_until_ready(c(x))
        runs = []
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            jax.block_until_ready(c(x))
            runs.append(time.perf_counter() - t0)
    return case("skippy", f"ours: one push (push_rollout, {n_push} steps, K = 11), planar step, on the host's CPU "
                f"({host_cpu()})", batch=1, steps=n_push, dtype="float64", compile_s=tc, run_s=min(runs),
                finite=_finite(v), device=str(list(v.devices())[0]))


def _scales(B: int, dtype=None):
    """The hops' batch: B profile scalings 1 +- 1 %, over all local devices."""
    return _sharded(1.0 + 0.01 * jnp.linspace(-1.0, 1.0, B, dtype=dtype))


def _hop_case(plant, tree, p, prof, cfg, ref, scales, what: str, dtype: str, f_step, repeats: int):
    """One whole-hop case: ``hop_rollout`` vmapped over the profile scalings ``scales``. Returns
    (the hops' metrics, the case)."""
    from skippy_jax.skippy import hop as H

    B = scales.shape[0]
    n_hop = int(round(cfg.t_total / cfg.balance.control_dt))
    res, tc, trun = timed(jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1]),
                          scales, repeats=repeats)
    return res, case("skippy", f"ours: whole hop (hop_rollout, {cfg.t_total:g} s){what}", batch=B,
                     steps=n_hop * cfg.balance.substeps, dtype=dtype, compile_s=tc, run_s=trun,
                     finite=_finite(res.v_takeoff), flops_per_step=f_step, flops_note="plant step only",
                     hops_per_s=B / trun)


def _f32_cases(sz: dict, log, out: dict, vt64, v64: float) -> None:
    """The whole planar hop and one planar push in float32 (called with ``jax_enable_x64`` off):
    the same batch, profile scalings and configuration as their float64 cases, with the drift of
    the take-off velocities against them (``max_rel_diff_vs_float64``: the largest over the hops)."""
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    p = sj.load("models/skippy2d.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), p)
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    f_step = flops(lambda d: SP.skippy_step(plant, p, d, ref.voltage), ref.d)
    cfg = H.HopConfig(t_total=sz["hop_total"])
    B = sz["hop_batch"]
    prof = jnp.asarray(H.DEFAULT_PROFILE, jnp.float32)
    # at the hop's batch (the drift against its float64 hops) and at twice it (float32 at batch 32768
    # ran 1.94x the rate of batch 8192 on an H100: bench/profile/run17)
    for Bh, key in ((B, "ours_skippy_hop_planar_f32"), (2 * B, f"ours_skippy_hop_planar_f32_b{2 * B}")):
        res, c = _hop_case(plant, tree, p, prof, cfg, ref, _scales(Bh, jnp.float32),
                           ", planar step, float32" + ("" if Bh == B else f", batch {Bh}"), "float32", f_step,
                           sz["hop_repeats"])
        if not _COMPILER.planning and Bh == B:
            vt = np.asarray(res.v_takeoff, np.float64)
            c["max_rel_diff_vs_float64"] = float(np.max(np.abs(vt - vt64) / np.abs(vt64)))
            c["v_takeoff_mean"], c["v_takeoff_mean_float64"] = float(vt.mean()), float(vt64.mean())
        out[key] = c
        log(key, c)
    t_push = H.DEFAULT_T_PUSH if sz["t_push"] is None else sz["t_push"]
    n_push = int(round(t_push / float(p.sim.dt)))
    d0 = ref.d
    v, tc, trun = timed(lambda x: H.push_rollout(plant, p, x, d0, t_push, 0.0).vcom[1], prof, repeats=sz["sk_repeats"])
    c = case("skippy", f"ours: one push (push_rollout, {n_push} steps, K = 11), planar step, float32", batch=1,
             steps=n_push, dtype="float32", compile_s=tc, run_s=trun, finite=_finite(v), flops_per_step=f_step)
    if not _COMPILER.planning:
        c["max_rel_diff_vs_float64"] = float(abs(float(np.asarray(v)) - v64) / abs(v64))
    out["ours_push_forward_planar_f32"] = c
    log("ours_push_forward_planar_f32", c)


def hop_compile_alone(sz: dict) -> dict:
    """The whole planar hop's first-call compile as a user meets it: in this process's main thread
    with nothing else compiling (``skippy bench`` runs it before its parallel compiles), the same
    program as ``ours_skippy_hop_planar`` (float64, the hop's batch and duration). Its parts:
    ``trace_s`` (JAX tracing), ``lower_s`` (to StableHLO), ``xla_s`` (XLA's compile); apart from
    it ``setup_s``, the plant's build and the reference state (``reference_state``: the static
    equilibrium's Newton solve, its own small compiles, which a caller does once per design)."""
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    t0 = time.perf_counter()
    p = sj.load("models/skippy2d.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = jax.block_until_ready(SC.reference_state(plant, p, SC.REFERENCE_Q10))
    t_setup = time.perf_counter() - t0
    cfg = H.HopConfig(t_total=sz["hop_total"])
    prof = jnp.asarray(H.DEFAULT_PROFILE)
    scales = _scales(sz["hop_batch"])
    f = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1])
    t0 = time.perf_counter()
    traced = jax.jit(f).trace(scales)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    res = jax.block_until_ready(compiled(scales))  # its first call (the run's time)
    t4 = time.perf_counter()
    return case("skippy", f"ours: whole hop (hop_rollout, {cfg.t_total:g} s), planar step, float64: its "
                "first-call compile alone (nothing else compiling), then its first call",
                batch=scales.shape[0], steps=int(round(cfg.t_total / cfg.balance.control_dt)) * cfg.balance.substeps,
                dtype="float64", compile_s=t3 - t0, run_s=t4 - t3, finite=_finite(res.v_takeoff),
                trace_s=t1 - t0, lower_s=t2 - t1, xla_s=t3 - t2, setup_s=t_setup,
                jaxpr_eqns=_count_eqns(traced.jaxpr.jaxpr))


def _count_eqns(jaxpr) -> int:
    """The equations of ``jaxpr`` and of every jaxpr inside it (each call of a jitted function
    counted where it is called: XLA inlines them)."""
    from jax.extend.core import jaxprs_in_params

    return sum(1 + sum(_count_eqns(j) for j in jaxprs_in_params(e.params)) for e in jaxpr.eqns)


def skippy_group(sz: dict, log) -> tuple[dict, dict]:
    import skippy_jax as sj
    from skippy_jax._compat import mjx
    from mujoco.mjx._src import solver as _solver
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    out = {}
    R = sz["sk_repeats"]
    p = sj.load("models/skippy2d.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
    plant = SP.build_skippy_plant(p)
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    mj = plant.mj
    qpos0, qvel0 = np.asarray(ref.d.qpos), np.asarray(ref.d.qvel)
    v_ref = float(ref.voltage)

    def starts(B):  # the static equilibrium, the holding voltage +-0.1 %
        u = v_ref * (1.0 + 1e-3 * np.linspace(-1.0, 1.0, B))[:, None]
        return np.tile(qpos0, (B, 1)), np.tile(qvel0, (B, 1)), u

    out["mujoco_c_skippy"] = mujoco_c_case("skippy", "MuJoCo C rollout, skippy2d plant MJCF, open loop, no springs",
                                           mj, *starts(sz["sk_c_batch"]), sz["sk_c_steps"], R)
    log("mujoco_c_skippy", out["mujoco_c_skippy"])
    for key, default in (("mjx_skippy_iter1", False),):
        out[key] = mjx_generic_case("skippy", "generic MJX (mjx.step vmapped), same MJCF, open loop, no springs",
                                    mj, *starts(sz["sk_mjx_batch"]), sz["sk_mjx_steps"], R, default_solver=default)
        log(key, out[key])

    # the whole hop, the plant alone and the push with each of skippy_step's implementations:
    # "mjx" (mjx.step) and "planar" (skippy.planar: the same model and solver in closed planar form)
    plant_mjx = plant
    f_steps = {}
    # the planar step first and then its float32 cases: their compiles are the run's longest (the
    # reverse-mode push 204 s, the float32 hop at 32768 120 s in run19's parallel pass), so with
    # every compile planned ahead (_Compiler) they start first and the pass ends sooner
    for impl, sfx in (("planar", "_planar"), ("mjx", "")):
        plant = plant_mjx if impl == "mjx" else SP.build_skippy_plant(p, step="planar")
        what = "" if impl == "mjx" else ", planar step"
        f_step = f_steps[impl] = flops(lambda d: SP.skippy_step(plant, p, d, ref.voltage), ref.d)
        # the whole hop, batched over profile scalings +-1 %
        cfg = H.HopConfig(t_total=sz["hop_total"])
        B = sz["hop_batch"]
        prof = jnp.asarray(H.DEFAULT_PROFILE)
        scales = _scales(B)
        ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)  # the start, as skippy simulate computes it
        hops = [(B, "ours_skippy_hop" + sfx, "")]
        if impl == "planar" and sz["hop_batch_big"]:  # the same hops at a larger batch: how far from saturating the card
            Bb = sz["hop_batch_big"]
            hops.append((Bb, f"ours_skippy_hop_planar_b{Bb}", f", batch {Bb}"))
        for Bh, key, note in hops:
            res, out[key] = _hop_case(plant, tree, p, prof, cfg, ref, scales if Bh == B else _scales(Bh),
                                      what + note, "float64", f_step, sz["hop_repeats"])
            log(key, out[key])
            if key == "ours_skippy_hop_planar":
                vt64 = np.asarray(res.v_takeoff)

        # our plant step alone at the hop's batch, open loop: the plant's share of the hop
        n_pl = sz["plant_steps"]
        d0 = ref.d

        def plant_only(s):
            v = s * ref.voltage
            return jax.lax.scan(lambda d, _: (SP.skippy_step(plant, p, d, v), None), d0, None, length=n_pl)[0].qpos

        res, tc, trun = timed(jax.vmap(plant_only), scales, repeats=R)
        out["ours_skippy_plant" + sfx] = case("skippy", f"ours: plant step alone (skippy_step{what}), open loop, hop's batch",
                                        batch=B, steps=n_pl, dtype="float64", compile_s=tc, run_s=trun,
                                        finite=_finite(res), flops_per_step=f_step)
        log("ours_skippy_plant" + sfx, out["ours_skippy_plant" + sfx])

        # one push: forward, and d v_takeoff / d profile by reverse, forward mode and central FD
        t_push = H.DEFAULT_T_PUSH if sz["t_push"] is None else sz["t_push"]
        n_push = int(round(t_push / float(p.sim.dt)))

        def vz(x):
            return H.push_rollout(plant, p, x, d0, t_push, 0.0).vcom[1]

        x = prof
        v, tc, trun = timed(vz, x, repeats=R)
        out["ours_push_forward" + sfx] = case("skippy", f"ours: one push (push_rollout, {n_push} steps, K = 11){what}", batch=1,
                                        steps=n_push, dtype="float64", compile_s=tc, run_s=trun, finite=_finite(v),
                                        flops_per_step=f_step)
        log("ours_push_forward" + sfx, out["ours_push_forward" + sfx])
        if impl == "planar" and jax.default_backend() != "cpu" and not _COMPILER.planning:
            # the same push on the accelerator host's CPU: a batch-1 push is a chain of 1200
            # dependent steps, which a GPU runs as ~64 dependent kernel launches per step
            out["ours_push_forward_host_cpu"] = host_push_case(n_push, t_push, R)
            log("ours_push_forward_host_cpu", out["ours_push_forward_host_cpu"])
        g_rev, tc, trun = timed(jax.grad(vz), x, repeats=R)
        out["ours_grad_reverse" + sfx] = case("skippy", f"ours: d v / d profile, reverse mode (jax.grad, checkpointed){what}",
                                        batch=1, steps=n_push, dtype="float64", compile_s=tc, run_s=trun,
                                        finite=_finite(g_rev))
        log("ours_grad_reverse" + sfx, out["ours_grad_reverse" + sfx])
        g_fwd, tc, trun = timed(jax.jacfwd(vz), x, repeats=R)
        out["ours_grad_forward" + sfx] = case("skippy", f"ours: d v / d profile, forward mode (jax.jacfwd, 11 tangents vmapped){what}",
                                        batch=1, steps=n_push, dtype="float64", compile_s=tc, run_s=trun,
                                        finite=_finite(g_fwd))
        log("ours_grad_forward" + sfx, out["ours_grad_forward" + sfx])
        h = 1e-4
        E = jnp.eye(x.shape[0])
        xs = _sharded(jnp.concatenate([x + h * E, x - h * E]))

        def fd(xs):
            f = jax.vmap(vz)(xs)
            k = x.shape[0]
            return (f[:k] - f[k:]) / (2 * h)

        g_fd, tc, trun = timed(fd, xs, repeats=R)
        out["ours_grad_fd" + sfx] = case("skippy", f"ours: d v / d profile, central differences (22 pushes vmapped){what}",
                                   batch=1, steps=n_push, dtype="float64", compile_s=tc, run_s=trun,
                                   finite=_finite(g_fd))
        log("ours_grad_fd" + sfx, out["ours_grad_fd" + sfx])
        g_rev, g_fwd, g_fd = (np.asarray(a) for a in (g_rev, g_fwd, g_fd))
        scale = float(np.max(np.abs(g_fd))) or 1.0
        out["ours_grad_forward" + sfx]["max_rel_diff_vs_reverse"] = float(np.max(np.abs(g_fwd - g_rev)) / scale)
        out["ours_grad_fd" + sfx]["max_rel_diff_vs_reverse"] = float(np.max(np.abs(g_fd - g_rev)) / scale)
        if impl == "planar" and sz["f32"]:  # the planar hop and push in float32 (DESIGN: float32 for rollouts), drift against float64
            with jax.enable_x64(False):
                _f32_cases(sz, log, out, vt64, float(np.asarray(v)))
    plant, f_step = plant_mjx, f_steps["mjx"]
    # balance: one vmapped call over CoM-estimate offsets
    bc = SC.BalanceConfig(imu_latency=0.005, observer=True)
    n_bal = int(round(sz["bal_duration"] / bc.control_dt))
    B = sz["bal_batch"]
    offs = _sharded(jnp.linspace(-5e-3, 5e-3, B))
    u_bal = jnp.full(n_bal, SC.REFERENCE_Q10)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    res, tc, trun = timed(jax.vmap(lambda o: SC.balance_rollout(plant, tree, p, u_bal, cx_offset=o, config=bc,
                                                                ref=ref)[1]),
                          offs, repeats=R)
    out["ours_skippy_balance"] = case("skippy", "ours: balance (balance_rollout), motor mode, 5 ms IMU latency",
                                      batch=B, steps=n_bal * bc.substeps, dtype="float64", compile_s=tc,
                                      run_s=trun, finite=_finite(res), flops_per_step=f_step,
                                      flops_note="plant step only")
    log("ours_skippy_balance", out["ours_skippy_balance"])

    for key, default in (("mjx_skippy_default", True),):
        out[key] = mjx_generic_case("skippy", "generic MJX (mjx.step vmapped), same MJCF, open loop, no springs",
                                    mj, *starts(sz["sk_mjx_batch"]), sz["sk_mjx_steps"], R, default_solver=default)
        log(key, out[key])



    # where a plant step's work goes: XLA's cost of each stage of skippy_step (one unbatched step)
    mx = SP.plant_model(plant, p)
    # (the stages' inputs as abstract shapes: the costs need no values)
    dp_ = jax.eval_shape(lambda d: mjx.fwd_position(mx, d), ref.d)
    dv_ = jax.eval_shape(lambda d: mjx.fwd_velocity(mx, d), dp_)
    da_ = jax.eval_shape(lambda d: mjx.fwd_acceleration(mx, mjx.fwd_actuation(mx, SP._connect_jdotv(plant, mx, d))),
                         dv_)
    ds_ = jax.eval_shape(lambda d: _solver.solve(mx, d), da_)
    stages = {
        "fwd_position (kinematics, CRB, contact, constraint rows)": (lambda d: mjx.fwd_position(mx, d), ref.d),
        "springs (passive_forces)": (lambda d: SP.passive_forces(plant, p, d), dp_),
        "fwd_velocity (RNE bias)": (lambda d: mjx.fwd_velocity(mx, d), dp_),
        "loop closures' velocity-product term": (lambda d: SP._connect_jdotv(plant, mx, d), dv_),
        "fwd_actuation + fwd_acceleration": (lambda d: mjx.fwd_acceleration(mx, mjx.fwd_actuation(mx, d)), dv_),
        "constraint solver (Newton, 1 iteration)": (lambda d: _solver.solve(mx, d), da_),
        "integrator (Euler)": (lambda d: mjx.euler(mx, d), ds_),
    }
    breakdown = {k: cost(f, a) for k, (f, a) in stages.items()}
    # one 1 kHz period of the hop by part (unbatched): what the loop adds to its 5 plant steps
    bcfg = cfg.balance
    ctrl = SC.balance_controller(tree, bcfg)
    mxc = SC.apply_controller_params(tree, p)
    meas = jax.eval_shape(lambda d: SC.measure(plant, p, d), ref.d)
    st0 = jax.eval_shape(lambda d: ctrl.init(p, SC.measure(plant, p, d), SC.REFERENCE_Q10, mx=mxc), ref.d)
    period = {
        "measure (sensors from the plant: loop kinematics)": (lambda d: SC.measure(plant, p, d), ref.d),
        "balance controller update (law, observer" + (", aligned law" if bcfg.observer_aligned else "") + ")":
            (lambda s, m: ctrl.update(s, p, m, jnp.asarray(SC.REFERENCE_Q10), 0.0, mx=mxc), st0, meas),
        "plant CoM (plant_com)": (lambda d: SC.plant_com(plant, p, d.qpos, d.qvel), ref.d),
        "one plant step (skippy_step) x 1": (lambda d: SP.skippy_step(plant, p, d, ref.voltage), ref.d),
    }
    breakdown.update({"period: " + k: cost(f, *a) for k, (f, *a) in period.items()})
    return out, breakdown


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


ANCHOR = {"dp": "mujoco_c_dp", "skippy": "mujoco_c_skippy"}
GRADS = ("ours_grad_reverse", "ours_grad_forward", "ours_grad_fd")


def finish(res: dict) -> dict:
    """Ratios to the group's MuJoCo C anchor (gradients: in forward passes) and the share of the
    card's peak FLOP/s."""
    cases = res["cases"]
    peaks = res["device"]["peak_flops"]
    for name, c in cases.items():
        a = cases.get(ANCHOR[c["group"]])
        c["x_mujoco_c"] = c["steps_per_s"] / a["steps_per_s"] if a else None
        fwd = "ours_push_forward" + ("_planar" if name.endswith("_planar") else "")
        if name.removesuffix("_planar") in GRADS and fwd in cases:
            c["forward_passes"] = c["run_s"] / cases[fwd]["run_s"]
        f = c.get("flops_per_step")
        c["flop_per_s"] = f * c["steps_per_s"] if f else None
        pk = peaks.get(c["dtype"]) if c["dtype"] in peaks else None
        c["fraction_of_peak"] = c["flop_per_s"] / pk if (pk and c["flop_per_s"]) else None
    return res


def merge_earlier(res: dict, path: Path) -> dict:
    """``res`` (a run of some groups, not yet measured) with the cases of the *other* groups kept
    from the earlier file at ``path`` for the same device, so the two groups can be measured in two
    calls (each under a per-call time limit) and still land in one ``<device>.json``. Every ratio
    stays within one run: a case's anchor is its own group's, and a group's cases come from one run
    (``runs[group]``: when, and whether it finished). An unreadable file, another device's or
    another mode's (``--quick``), or one without ``runs`` (written before groups were stamped)
    contributes nothing."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return res
    if (old.get("device", {}).get("name") != res["device"]["name"] or old.get("quick") != res["quick"]
            or not isinstance(old.get("runs"), dict)):
        return res
    keep = [g for g in old["runs"] if g in GROUPS and g not in res["groups"]]
    if not keep:
        return res
    res = copy.deepcopy(res)
    res["cases"] = {k: c for k, c in old.get("cases", {}).items() if c.get("group") in keep}
    res["runs"] = {**{g: old["runs"][g] for g in keep}, **res["runs"]}
    res["groups"] = [g for g in GROUPS if g in res["runs"]]
    if "skippy" in keep and old.get("hop_breakdown"):
        res["hop_breakdown"] = old["hop_breakdown"]
    return res


def _g(x, fmt="{:.3g}"):
    return "" if x is None else fmt.format(x)


def markdown(res: dict) -> str:
    dv = res["device"]
    pk = dv["peak_flops"]
    lines = [f"# skippy bench: {dv['device_kind']} ({dv['backend']}), host {dv['host_cpu']}, "
             f"{dv['host_threads']} threads{' (--quick)' if res['quick'] else ''}", "",
             f"jax {dv['jax']}, mujoco {dv['mujoco']}."
             + (f" Persistent compilation cache {dv['compilation_cache']}: compile times are cache loads "
                "where it was warm." if dv.get("compilation_cache") else "")
             + " Peak used for the FLOP share: "
             + (f"FP32 {pk['float32'] / 1e12:g} TFLOP/s, FP64 {pk['float64'] / 1e12:g} TFLOP/s (datasheet, "
                "non-tensor)." if pk.get("float32") else "none known for this device."),
             *([""] + [f"Group {g} measured {r['utc']}{'' if r['complete'] else ' (cut short: incomplete)'}; its "
                       "ratios are to its own anchor of that run." for g, r in res.get("runs", {}).items()]
               if len(res.get("runs", {})) > 1 else []), "",
             "| case | what | dtype | batch | steps | compile (s) | run (s) | steps/s | x MuJoCo C | "
             "forward passes | FLOP/step | share of peak | finite |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    order = sorted(res["cases"].items(), key=lambda kc: GROUPS.index(kc[1]["group"]))  # dp, skippy, however merged
    for name, c in order:
        lines.append(f"| {name} | {c['what']} | {c['dtype']} | {c['batch']} | {c['steps']} | "
                     f"{c['compile_s']:.1f} | {c['run_s']:.3g} | {c['steps_per_s']:.3g} | {_g(c['x_mujoco_c'])} | "
                     f"{_g(c.get('forward_passes'))} | {_g(c['flops_per_step'], '{:.3g}')} | "
                     f"{_g(c['fraction_of_peak'], '{:.2%}')} | {c['finite']} |")
    if res.get("hop_breakdown"):
        lines += ["", "One Skippy plant step by stage (XLA cost analysis, unbatched):", "",
                  "| stage | FLOPs | bytes accessed |", "| --- | --- | --- |"]
        for k, v in res["hop_breakdown"].items():
            lines.append(f"| {k} | {v['flops']:.3g} | {v['bytes']:.3g} |")
    return "\n".join(lines) + "\n"


def _write(res: dict, out: Path, name: str) -> list[str]:
    """``<out>/<name>.json`` and ``.md`` of ``res``, each replaced atomically (a temp dir beside
    ``out``, then a rename)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".bench-", dir=out.parent))
    try:
        (tmp / f"{name}.json").write_text(json.dumps(res, indent=2))
        (tmp / f"{name}.md").write_text(markdown(res))
        out.mkdir(exist_ok=True)
        for f in tmp.iterdir():
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [str(out / f"{name}.json"), str(out / f"{name}.md")]


def run_bench(out: str | Path = "bench", quick: bool = False, groups=GROUPS, log=None, parallel=None) -> dict:
    """Measure ``groups`` ("dp", "skippy") and write ``<out>/<device>.json`` and ``.md``. The
    files are rewritten (atomically) after every case with ``"complete": false`` until the run
    ends, so a run cut short by a time limit keeps what it measured, marked as such. ``parallel``:
    compile everything ahead on the host's cores (default: where it has more than 2 and not
    ``quick``)."""
    bad = [g for g in groups if g not in GROUPS]
    if bad:
        from skippy_jax.params import ParamError

        raise ParamError(f"--groups {','.join(groups)}: {', '.join(bad)} unknown; valid: {', '.join(GROUPS)}")
    show = log or (lambda key, c: print(json.dumps({"case": key, **c}), flush=True))
    sz = SIZES[bool(quick)]
    res = {"device": device_info(), "quick": bool(quick), "groups": list(groups), "complete": False, "cases": {},
           "runs": {g: {"utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "complete": False} for g in groups}}
    out = Path(out)
    name = res["device"]["name"] + ("-quick" if quick else "")
    res = merge_earlier(res, out / f"{name}.json")

    def log_(key, c):
        if _COMPILER.planning:
            return
        c["compile_parallel"] = parallel
        res["cases"][key] = c
        show(key, c)
        _write(finish(copy.deepcopy(res)), out, name)

    def groups_pass():
        if "dp" in groups:
            with jax.enable_x64(False):
                dp_group(sz, log_)
        if "skippy" in groups:
            with jax.enable_x64(True):
                _, breakdown = skippy_group(sz, log_)
            res["hop_breakdown"] = breakdown

    from concurrent.futures import ThreadPoolExecutor

    if "skippy" in groups:  # the hop's compile as a user's first call meets it: before anything else
        with jax.enable_x64(True):
            c = hop_compile_alone(sz)
        c["compile_parallel"] = False
        res["cases"]["ours_skippy_hop_planar_compile_alone"] = c
        show("ours_skippy_hop_planar_compile_alone", c)
        _write(finish(copy.deepcopy(res)), out, name)
    if parallel is None:  # compiles ahead in parallel where there are cores to spare
        parallel = host_threads() > 2 and not quick
    if parallel:  # every compile ahead, in parallel (see _Compiler)
        _COMPILER.__init__()
        _COMPILER.pool = ThreadPoolExecutor(max(1, host_threads() - 1))
        _COMPILER.planning = True
        t0 = time.perf_counter()
        try:
            groups_pass()
        finally:
            _COMPILER.planning = False
        for fut, _ in _COMPILER.futures:
            fut.result()
        res["compile_all_s"] = time.perf_counter() - t0
        for g in groups:  # this run's; a kept group's own stays in its runs entry
            res["runs"][g]["compile_all_s"] = res["compile_all_s"]
        print(json.dumps({"compiled": len(_COMPILER.futures), "compile_all_s": res["compile_all_s"]}), flush=True)
    try:
        groups_pass()
    finally:
        if _COMPILER.pool is not None:
            _COMPILER.pool.shutdown(wait=False)
        _COMPILER.__init__()
    for g in groups:
        res["runs"][g]["complete"] = True
    res["complete"] = all(r["complete"] for r in res["runs"].values())  # a kept group may have been cut short
    finish(res)
    res["files"] = _write(res, out, name)
    return res
