"""The planar step's line search written out (``physics.mjx_planar.LINESEARCH_LOOP = False``, the
default) against one ``fori_loop`` copy (True): the 1 s planar hop (batch 2, every metric), each
form compiled in its own process (the flag is read at trace time, and ``skippy_step``'s jit keeps
the first trace of a process, so both forms in one process compile the first one twice),
alternated, and the two hops' CoM trajectories compared.

    python -m experiments.linesearch_loop_ab ROUNDS"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one(flag: bool, out: str) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import skippy_jax as sj
    import skippy_jax.physics.mjx_planar as MP
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    MP.LINESEARCH_LOOP = flag
    p = sj.load("models/skippy2d.toml")
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    prof = jnp.asarray(H.DEFAULT_PROFILE)
    cfg = H.HopConfig(t_total=1.0)
    f = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref))
    t0 = time.perf_counter()
    lo = jax.jit(f).trace(jnp.ones(2)).lower()
    t1 = time.perf_counter()
    c = lo.compile()
    t2 = time.perf_counter()
    tr, m = jax.block_until_ready(c(jnp.ones(2)))
    t3 = time.perf_counter()
    np.save(out, np.asarray(tr.com))
    print("loop" if flag else "written out", f"while loops {lo.as_text().count('stablehlo.while')} "
          f"trace+lower {t1 - t0:.2f} xla {t2 - t1:.2f} run {t3 - t2:.2f} v_takeoff {float(m.v_takeoff[0]):.15f}",
          flush=True)


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--one":
        return one(argv[1] == "1", argv[2])
    import numpy as np

    d = Path(tempfile.mkdtemp())
    for _ in range(int(argv[0]) if argv else 1):
        for flag in ("0", "1"):
            subprocess.run([sys.executable, "-m", "experiments.linesearch_loop_ab", "--one", flag, str(d / f"{flag}.npy")],
                           check=True)
    print("max |CoM difference| over the 1 s hop (m):", float(np.max(np.abs(np.load(d / "1.npy") - np.load(d / "0.npy")))))


if __name__ == "__main__":
    main()
