"""The float32 hop's take-off against float64 on this CPU, with the CPU's or the GPU's forms of the
planar step (``physics.mjx_planar.target_platform`` made to answer "cuda": the unrolled line
search and the GPU's barriers, which then go into the CPU's program too and change how XLA fuses
it, so its rounding): how much of a card's float32 drift is float32's own round-off in the
program's form, and not the card. As ``skippy bench`` runs it: the
whole model in float32 with its own float32 ``reference_state``, the 2 s hop, the profile scaled by
0.99, 1.00, 1.01.

    python -m experiments.f32_forms FORM DTYPE [BARRIERS|none]   # FORM cpu|cuda, DTYPE float32|float64

One process per reading (``jax_enable_x64`` and the forms are read at trace time)."""
from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    form, dt = argv[0], argv[1]
    jax.config.update("jax_enable_x64", dt == "float64")
    import skippy_jax as sj
    import skippy_jax.physics.mjx_planar as MP
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    fdt = jnp.float64 if dt == "float64" else jnp.float32
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, fdt), sj.load("models/skippy2d.toml"))
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    if len(argv) > 2:
        MP.BARRIERS = frozenset() if argv[2] == "none" else frozenset(argv[2].split(","))
    MP.target_platform = lambda: form
    cfg = H.HopConfig(t_total=2.0)
    prof = jnp.asarray(H.DEFAULT_PROFILE, fdt)
    scales = 1.0 + 0.01 * jnp.linspace(-1.0, 1.0, 3, dtype=fdt)
    f = jax.jit(jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1].v_takeoff))
    t0 = time.perf_counter()
    v = np.asarray(f(scales))
    print(f"{form} {dt} barriers {sorted(MP.BARRIERS)}: v_takeoff {v.tolist()} m/s ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
