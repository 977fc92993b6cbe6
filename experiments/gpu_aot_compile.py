"""XLA's GPU compile of the bench's hop (or push) measured on a machine without a GPU: JAX's
deviceless ahead-of-time compile for an NVIDIA H100 (``jax.experimental.topologies`` with the
CUDA PJRT plugin and a ``GpuTargetConfigProto``, ``experiments/h100_target_config.txtpb``, the
H100 SXM spec XLA ships, reduced to the fields jaxlib 0.10 reads). The program is traced with the
GPU forms of the planar step (``physics.mjx_planar.target_platform`` made to answer "cuda"), as on
the card, then XLA's GPU pipeline runs here: fusion, LLVM and ptxas, everything but autotuning and
the run. Each variant is compiled in its own process (the flags are read at trace time and
``skippy_step``'s jit keeps a process's first trace), alternated over ROUNDS.

Set-up (the CUDA plugin kept apart from the product's environment; it only compiles here):

    pip install --no-deps --target /tmp/cudasite "jax-cuda12-plugin==$(python -c 'import jax; print(jax.__version__)')" \\
        "jax-cuda12-pjrt==$(python -c 'import jax; print(jax.__version__)')"
    python -m experiments.gpu_aot_compile ROUNDS PROGRAM VARIANT[,VARIANT...] [BATCH [T_TOTAL]]

PROGRAM: ``hop`` (``skippy bench``'s ``ours_skippy_hop_planar_compile_alone``: the planar hop,
float64, every metric, design values as constants) or ``push`` (the planar push, 1200 steps,
K = 11, its take-off velocity). VARIANT: ``default`` (the product as it is: the line search's
bracket materialised every 2 iterations), ``onepiece`` (the written-out line search as one fusion,
the default before 2026-12-25), ``lsbar`` / ``lsbar4`` (materialised every 1 / 4 iterations),
``lsloop`` / ``lsloop2`` / ``lsloop4`` (``LINESEARCH_LOOP``, 1 / 2 / 4 iterations a pass),
``reduce`` (MJX's reduction per point), ``lsloop_reduce``. (XLA's priority fusion cannot be
turned off: jaxlib 0.10 has no ``xla_gpu_enable_priority_fusion`` compile option.) Each line gives the three compile parts and the kernels launched,
loop by loop (:func:`loop_kernels`); ``SKIPPY_AOT_DUMP=DIR`` writes the optimised HLO, and
``TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=gpu_compiler=1,nvptx_compiler=1,hlo_pass_pipeline=1``
gives XLA's time per pass (how the README's split was found). The compile time on this
2-core host is not the card host's (16 cores; XLA's GPU compile is mostly one thread): compare
variants within one run, and confirm on the card (``experiments.gpu_profile``)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

TARGET = Path(__file__).with_name("h100_target_config.txtpb")
CUDASITE = os.environ.get("SKIPPY_CUDASITE", "/tmp/cudasite")
VARIANTS = {
    "default": {},
    "lsloop": {"LINESEARCH_LOOP": True},
    "lsloop2": {"LINESEARCH_LOOP": True, "LINESEARCH_LOOP_UNROLL": 2},
    "lsloop4": {"LINESEARCH_LOOP": True, "LINESEARCH_LOOP_UNROLL": 4},
    "written": {"LINESEARCH_LOOP": False},  # written out in every program (the default on the morning of 2026-12-25)
    "onepiece": {"BARRIERS": frozenset({"cholesky"}), "LINESEARCH_LOOP": False},  # the line search one fusion (the default before 2026-12-25)
    "lsbar": {"LINESEARCH_LOOP": False, "BARRIERS": frozenset({"cholesky", "linesearch"}), "LINESEARCH_BARRIER_EVERY": 1},
    "lsbar4": {"LINESEARCH_LOOP": False, "BARRIERS": frozenset({"cholesky", "linesearch"}), "LINESEARCH_BARRIER_EVERY": 4},
    "lsbar2": {"LINESEARCH_LOOP": False, "BARRIERS": frozenset({"cholesky", "linesearch"}), "LINESEARCH_BARRIER_EVERY": 2},  # = written
    "reduce": {"LINESEARCH": "reduce"},
    # the controller's tree frames materialised (BARRIERS "frames": skippy.info.skippy_controller_model):
    # the hop's FP64 instructions a control period's own kernels 207.7k -> 81.7k an element, for 3
    # more kernels (58 -> 61: experiments.ptx_work); on a card (run23, an H200) the float64 hop
    # 3.39e7 -> 3.60e7 steps/s, float32 4.93e7 -> 6.60e7: the default since then, so "frames" now
    # equals "default" ("noframes" is the form before)
    "frames": {"BARRIERS": frozenset({"cholesky", "linesearch", "frames"})},
    "noframes": {"BARRIERS": frozenset({"cholesky", "linesearch"})},
    # the plant's mass matrix materialised as its 45 distinct entries (BARRIERS "mass":
    # physics.mjx_planar.symmetric_barrier), against the fused 81 recomputing the Jacobians each
    "mass": {"BARRIERS": frozenset({"cholesky", "linesearch", "frames", "mass"})},
    # and the solver's inputs (M, J, aref, D, ...) materialised too (BARRIERS "solver", off since
    # run13): deviceless a substep 59.6k -> 161.8k FP64 instructions an element, 49 -> 65 kernels
    "mass_solver": {"BARRIERS": frozenset({"cholesky", "linesearch", "frames", "mass", "solver"})},
    # with the plant step's kinematics materialised too (BARRIERS "kinematics", off since run13, where
    # it slowed the hop 2.88e7 -> 2.21e7 steps/s on an H100): the substep's FP64 instructions
    # 82.9k -> 153.4k an element, its kernels 49 -> 56 (experiments.ptx_work)
    "frames_kin": {"BARRIERS": frozenset({"cholesky", "linesearch", "frames", "kinematics"})},
    "lsloop_reduce": {"LINESEARCH_LOOP": True, "LINESEARCH": "reduce"},
    # the hop without its IMU calibration (HopConfig.imu_calibration = False: the settled start
    # read as the IMU gives it): what the calibration's loop (the controller and its jvp,
    # unbatched, 17 % of the optimised HLO and the largest kernel's PTX) costs the compile
    "nocalib": {"HopConfig": {"imu_calibration": False}},
}


def loop_kernels(hlo: str) -> str:
    """The kernels the optimised HLO ``hlo`` launches, loop by loop: ``K[...]`` is a computation
    launching K kernels (fusions, custom calls, copies) of its own, ``N*[...]`` a ``while`` loop
    run N times (``known_trip_count``) inside it. The innermost loop holding the plant step gives
    its kernels per step (the push: ``240*[3 1200*[K ...]]``, 5 steps a chunk)."""
    from experiments.hlo_bytes import _KERNEL, entry, loops, parse

    comps = parse(hlo)

    def tree(c: str) -> str:
        lines = comps.get(c, [])
        # an instruction's shape may be a tuple (a multi-output fusion): _KERNEL matches up to the opcode
        k = sum(1 for line in lines[1:] if _KERNEL.match(line))
        inner = [f"{'?' if n is None else n}*{tree(b)}" for n, b in loops(lines)]
        return f"[{k}{' ' if inner else ''}{' '.join(inner)}]"

    return tree(entry(hlo))


def gpu_device():
    """A compile-only H100 (``jax.experimental.topologies``), or SystemExit saying what is missing."""
    from jax.experimental import topologies

    try:
        topo = topologies.get_topology_desc(platform="cuda", target_config=TARGET.read_text(), topology="1x1x1")
    except Exception as e:  # noqa: BLE001  (the plugin missing or too old: say how to get it)
        raise SystemExit(f"no deviceless CUDA compile here ({type(e).__name__}: {e}); install the CUDA plugin "
                         f"into {CUDASITE} as this module's docstring says") from e
    return topo.devices[0]


def one(variant: str, program: str, batch: int, t_total: float) -> None:
    import jax
    import jax.numpy as jnp

    dp = program.startswith("dp_")
    jax.config.update("jax_enable_x64", not dp)  # the DP in float32 as the bench runs it, Skippy in float64
    import skippy_jax as sj
    import skippy_jax.physics.mjx_planar as MP
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    dev = gpu_device()
    hop_kw = {}
    for k, v in VARIANTS[variant].items():
        if k == "HopConfig":  # the hop's options (not physics.mjx_planar's flags)
            hop_kw = v
        else:
            setattr(MP, k, v)
    if not dp:
        p = sj.load("models/skippy2d.toml")
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
        plant = SP.build_skippy_plant(p, step="planar")
        tree = SC.build_controller_tree(p)
        ref = jax.block_until_ready(SC.reference_state(plant, p, SC.REFERENCE_Q10))  # on the CPU, as concrete values
        prof = jnp.asarray(H.DEFAULT_PROFILE)
    MP.target_platform = lambda: "cuda"  # trace the GPU forms from here on, as on the card
    s = jax.sharding.SingleDeviceSharding(dev)
    if program == "hop":
        cfg = H.HopConfig(t_total=t_total, **hop_kw)
        f = jax.vmap(lambda x: H.hop_rollout(plant, tree, p, x * prof, config=cfg, ref=ref)[1])
        args = (jax.ShapeDtypeStruct((batch,), jnp.float64, sharding=s),)
    elif program == "push":
        d0 = ref.d
        f = lambda x: H.push_rollout(plant, p, x, d0, H.DEFAULT_T_PUSH, 0.0).vcom[1]  # noqa: E731
        args = (jax.ShapeDtypeStruct(prof.shape, jnp.float64, sharding=s),)
    elif program in ("dp_ideal", "dp_planar"):  # skippy bench's DP closed loop (float32, 1 s)
        from skippy_jax.dp.control import controller_params
        from skippy_jax.dp.loop import TORQUE, closed_loop, metrics
        from skippy_jax.dp.model import build_tree
        from skippy_jax.dp.plants import make_plant
        from skippy_jax.signals import commands as cmds

        pd = sj.load("models/rolling_dp.toml")
        pd = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), pd)
        c_ = cmds.smooth_step(1e-3, amplitude=0.2, t_step=0.2, rise=0.3, duration=1.0)
        qc, dqc, ddqc = (jnp.asarray(x, jnp.float32) for x in (c_.q, c_.dq, c_.ddq))
        tree_d = build_tree(pd)
        pl_ = make_plant(pd, "ideal" if program == "dp_ideal" else "mjx")
        pk = pd.set("sim.plant_step", "planar") if program == "dp_planar" else pd

        def f(rr):
            def one(r_):
                pp = pk.set("contact.radius", r_)
                pc, ct = controller_params(pp, "rolling")
                tr = closed_loop(pl_, tree_d, pp, pc, ct, qc, dqc, ddqc, options=TORQUE)
                return metrics(tr).rms_error, tr.y[-1]
            return jax.vmap(one)(rr)
        args = (jax.ShapeDtypeStruct((batch,), jnp.float32, sharding=s),)
    else:
        raise SystemExit(f"PROGRAM {program!r}: hop, push, dp_ideal or dp_planar")
    t0 = time.perf_counter()
    tr = jax.jit(f, out_shardings=s).trace(*args)
    t1 = time.perf_counter()
    lo = tr.lower()
    t2 = time.perf_counter()
    c = lo.compile()
    t3 = time.perf_counter()
    hlo = c.as_text()
    if os.environ.get("SKIPPY_AOT_DUMP"):  # the optimised HLO, for loop_kernels below
        Path(os.environ["SKIPPY_AOT_DUMP"], f"{program}_{variant}.hlo.txt").write_text(hlo)
    print(f"{variant:14s} {program}{'' if program == 'push' else f' batch {batch}'} trace {t1 - t0:6.2f} lower {t2 - t1:5.2f} xla {t3 - t2:7.2f} s  "
          f"kernels {loop_kernels(hlo)}", flush=True)


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--one":
        return one(argv[1], argv[2], int(argv[3]), float(argv[4]))
    rounds, program, variants = int(argv[0]), argv[1], argv[2].split(",")
    batch = argv[3] if len(argv) > 3 else "16384"
    t_total = argv[4] if len(argv) > 4 else "2.0"
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"VARIANT {v!r}: one of {', '.join(VARIANTS)}")
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_SKIP_CUDA_CONSTRAINTS_CHECK="1", TF_CPP_MIN_LOG_LEVEL="2",
               PYTHONPATH=os.pathsep.join([CUDASITE, str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    for _ in range(rounds):
        for v in variants:
            subprocess.run([sys.executable, "-m", "experiments.gpu_aot_compile", "--one", v, program, batch, t_total],
                           check=True, env=env, cwd=Path(__file__).parents[1])


if __name__ == "__main__":
    main()
