"""One process, one compile: the 1 s planar hop (batch 2, every metric) traced, lowered and
compiled, with the design values as constants or traced, on whatever ``skippy_jax`` is first on
the path (so that one script times two checkouts, alternated, on a machine whose speed drifts):

    cd CHECKOUT && PYTHONPATH=$PWD python /path/to/experiments/hop_compile_once.py LABEL const|traced

(README, "Issue 13's goals ... seventeenth session": 19a7966 against b09b704.)"""
import sys
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
import skippy_jax as sj  # noqa: E402
from skippy_jax.skippy import control as SC  # noqa: E402
from skippy_jax.skippy import hop as H  # noqa: E402
from skippy_jax.skippy import plant as SP  # noqa: E402


def main(label: str, mode: str) -> None:
    if mode not in ("const", "traced"):
        raise SystemExit(f"mode {mode!r}: const or traced")
    p = sj.load("models/skippy2d.toml")
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    ref = SC.reference_state(plant, p, SC.REFERENCE_Q10)
    prof = jnp.asarray(H.DEFAULT_PROFILE)
    cfg = H.HopConfig(t_total=1.0)
    if mode == "traced":
        def f(s, pp):
            return jax.vmap(lambda s_: H.hop_rollout(plant, tree, pp, s_ * prof, config=cfg, ref=ref)[1])(s)
        args = (jnp.ones(2), p)
    else:
        f = jax.vmap(lambda s: H.hop_rollout(plant, tree, p, s * prof, config=cfg, ref=ref)[1])
        args = (jnp.ones(2),)
    t0 = time.perf_counter()
    tr = jax.jit(f).trace(*args)
    t1 = time.perf_counter()
    lo = tr.lower()
    t2 = time.perf_counter()
    c = lo.compile()
    t3 = time.perf_counter()
    m = c(*args)
    print(label, mode, f"trace {t1 - t0:.2f} lower {t2 - t1:.2f} xla {t3 - t2:.2f} total {t3 - t0:.2f} "
          f"v_takeoff {float(m.v_takeoff[0]):.15f}", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:3])
