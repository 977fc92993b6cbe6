"""XLA options the application chooses for itself, as it chooses float64 (``jax_enable_x64``).

:func:`parallel_gpu_compile`: XLA's GPU backend compiles a program's kernels (LLVM, then
``ptxas``) on one thread unless told otherwise. ``--xla_gpu_force_compilation_parallelism=N``
splits the program's LLVM module over N threads. On XLA's deviceless H100 compile of the bench's
hop on a 2-core CPU it took XLA's compile 19.3 s -> 15.5 s with N = 2 (README "GPU benchmarks");
on a card's 16-thread host the backend's share (about half of XLA's time) divides further. The
generated kernels are the same programs, compiled apart. On a CPU the flag is read and unused.

The ``skippy`` command line calls it first, before JAX starts a backend (XLA reads ``XLA_FLAGS``
once per process). A library caller who wants the same sets ``XLA_FLAGS`` before importing JAX.
"""

from __future__ import annotations

import os

FLAG = "--xla_gpu_force_compilation_parallelism"
OPT_OUT = "SKIPPY_XLA_GPU_PARALLEL"  # "0": leave XLA_FLAGS as it is


def host_threads() -> int:
    """The CPU threads this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def parallel_gpu_compile(env=None) -> str:
    """Add ``FLAG=N`` (N = :func:`host_threads`) to ``env["XLA_FLAGS"]`` (default ``os.environ``),
    unless ``XLA_FLAGS`` already sets it (the caller's choice stands) or ``env[OPT_OUT]`` is "0".
    Returns the resulting ``XLA_FLAGS``."""
    env = os.environ if env is None else env
    flags = env.get("XLA_FLAGS", "")
    if env.get(OPT_OUT, "1").strip() == "0" or FLAG in flags:
        return flags
    flags = f"{flags} {FLAG}={host_threads()}".strip()
    env["XLA_FLAGS"] = flags
    return flags
