"""Skippy hop: the landing phase's length and gains against plant errors (README "Which fault fells it").

For each t_land (s, comma-separated; static, one compile each) and each yield gain pair (k_y, k_d),
11 plant variants (ankle F25 x0.92..1.06, torso mass x0.95..1.05, the controller given the true
model; :func:`experiments.hop_model_sweep.variant_hop`), one vmapped call per t_land. Prints Y/.
(re-balanced) and the highest toe point after the re-engagement (mm) per variant.

    python -m experiments.hop_landing_grid 0.2,0.35[,0.5] [ms]
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from experiments.hop_model_sweep import setup, variant_hop

VARIANTS = [(a, 1.0) for a in (0.92, 0.94, 0.96, 0.98, 1.0, 1.02, 1.04, 1.06)] + [(1.0, 0.95), (1.0, 0.97), (1.0, 1.05)]
GAINS = [(0.1, 0.01), (0.1, 0.03), (0.2, 0.03), (0.05, 0.05), (0.2, 0.08)]


def main(t_lands, main_springs=False):
    for t_land in t_lands:
        p, plant, tree, cfg = setup(main_springs, t_land=t_land)

        def one(a, b, ky, kd):
            tr, m = variant_hop(p, plant, tree, cfg, a, b, ky, kd)
            return m.rebalanced, jnp.max(jnp.where(tr.phase == 3, tr.toe_z, -1.0))

        rows = [(a, b, ky, kd) for (ky, kd) in GAINS for (a, b) in VARIANTS]
        ok, toe = (np.asarray(x) for x in jax.jit(jax.vmap(one))(*(jnp.asarray(c) for c in zip(*rows))))
        for gi, (ky, kd) in enumerate(GAINS):
            sl = slice(gi * len(VARIANTS), (gi + 1) * len(VARIANTS))
            print(f"t_land {t_land} ky {ky} kd {kd}: ok {ok[sl].sum()}/{len(VARIANTS)} " +
                  " ".join(f"{'Y' if o else '.'}{1e3*t:.0f}" for o, t in zip(ok[sl], toe[sl])), flush=True)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main([float(x) for x in sys.argv[1].split(",")], len(sys.argv) > 2 and sys.argv[2] == "ms")
