"""One process, one compile: the 1 s planar hop (batch 2, every metric) traced, lowered and
compiled, with the design values as constants or traced, on whatever ``skippy_jax`` is first on
the path (so that one script times two checkouts, alternated, on a machine whose speed drifts):

    cd CHECKOUT && PYTHONPATH=$PWD python /path/to/experiments/hop_compile_once.py LABEL const|traced

(README, "Issue 13's goals ... seventeenth session": 19a7966 against b09b704.) It imports nothing
but ``skippy_jax``; ``experiments.calibration_compile_ab`` and ``experiments.hop_hlo_size`` build
their hop with its :func:`setup`, :func:`hop_fn` and :func:`compile_split`."""
import sys
import time

import jax
import jax.numpy as jnp


def setup():
    """(p, plant, tree, ref, profile, config): the shipped skippy2d on the planar step, its
    reference state, the shipped profile, a 1 s hop (float64)."""
    jax.config.update("jax_enable_x64", True)
    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    p = sj.load("models/skippy2d.toml")
    plant = SP.build_skippy_plant(p, step="planar")
    tree = SC.build_controller_tree(p)
    return p, plant, tree, SC.reference_state(plant, p, SC.REFERENCE_Q10), jnp.asarray(H.DEFAULT_PROFILE), \
        H.HopConfig(t_total=1.0)


def hop_fn(s, mode: str):
    """(function, args): the hop's metrics vmapped over 2 profile scalings, the design closed over
    (``const``) or an argument (``traced``); ``s``: :func:`setup`'s tuple."""
    from skippy_jax.skippy import hop as H

    p, plant, tree, ref, prof, cfg = s
    if mode == "traced":
        def f(x, pp):
            return jax.vmap(lambda x_: H.hop_rollout(plant, tree, pp, x_ * prof, config=cfg, ref=ref)[1])(x)
        return f, (jnp.ones(2), p)
    if mode == "const":
        return jax.vmap(lambda x: H.hop_rollout(plant, tree, p, x * prof, config=cfg, ref=ref)[1]), (jnp.ones(2),)
    raise SystemExit(f"mode {mode!r}: const or traced")


def compile_split(f, *args):
    """(traced, lowered, compiled, {trace_s, lower_s, xla_s}) of ``jax.jit(f)`` at ``args``."""
    t0 = time.perf_counter()
    tr = jax.jit(f).trace(*args)
    t1 = time.perf_counter()
    lo = tr.lower()
    t2 = time.perf_counter()
    c = lo.compile()
    t3 = time.perf_counter()
    return tr, lo, c, {"trace_s": t1 - t0, "lower_s": t2 - t1, "xla_s": t3 - t2}


def main(label: str, mode: str) -> None:
    f, args = hop_fn(setup(), mode)
    _, _, c, t = compile_split(f, *args)
    m = c(*args)
    print(label, mode, f"trace {t['trace_s']:.2f} lower {t['lower_s']:.2f} xla {t['xla_s']:.2f} "
          f"total {sum(t.values()):.2f} v_takeoff {float(m.v_takeoff[0]):.15f}", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:3])
