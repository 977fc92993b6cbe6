"""The IMU calibration's form against the whole hop's XLA compile on this machine (README, "Issue
13's goals ... seventeenth session"): the 1 s planar hop (batch 2, every metric), compiled with
each form of ``skippy.hop.settled_imu_calibration`` in turn, alternated in one process so that a
machine whose speed drifts is compared within a round.

    python -m experiments.calibration_compile_ab ROUNDS const|traced

``const``: the design values closed over (as ``skippy bench`` and ``skippy hop`` build the hop:
XLA may fold what depends on them alone); ``traced``: the design an argument (a sweep's or the
optimiser's program). Forms: ``loop_start`` (the product's: one loop, the start from it),
``fori_sep`` (the Newton steps in a loop, the start evaluated again after it: 2026-12-24
morning), ``unrolled_sep`` (the steps unrolled in Python, the start again: before)."""
from __future__ import annotations

import sys


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    rounds, mode = int(argv[0]), argv[1]
    import jax
    import jax.numpy as jnp

    from experiments.hop_compile_once import compile_split, hop_fn, setup
    from skippy_jax.app.bench import _count_eqns
    from skippy_jax.skippy import hop as H

    hop = setup()

    def start_of(ctrl, pc, seen, q_ref, mx, cx_offset, dq):
        return ctrl.init(pc, seen._replace(q4=seen.q4 - dq), q_ref, mx=mx, settled=True, cx_offset=cx_offset)

    def fori_sep(ctrl, pc, seen, q_ref, mx, cx_offset=0.0, iterations=3):
        def newton(_, dq):
            c, dc = jax.jvp(lambda d: start_of(ctrl, pc, seen, q_ref, mx, cx_offset, d).cxo, (dq,),
                            (jnp.ones_like(dq),))
            return dq - c / dc

        dq = jax.lax.fori_loop(0, iterations, newton, jnp.zeros((), seen.q4.dtype))
        return dq, start_of(ctrl, pc, seen, q_ref, mx, cx_offset, dq)

    def unrolled_sep(ctrl, pc, seen, q_ref, mx, cx_offset=0.0, iterations=3):
        dq = jnp.zeros((), seen.q4.dtype)
        for _ in range(iterations):
            c, dc = jax.jvp(lambda d: start_of(ctrl, pc, seen, q_ref, mx, cx_offset, d).cxo, (dq,),
                            (jnp.ones_like(dq),))
            dq = dq - c / dc
        return dq, start_of(ctrl, pc, seen, q_ref, mx, cx_offset, dq)

    forms = {"loop_start": H.settled_imu_calibration, "fori_sep": fori_sep, "unrolled_sep": unrolled_sep}
    try:
        for _ in range(rounds):
            for name, fn in forms.items():
                H.settled_imu_calibration = fn
                f, args = hop_fn(hop, mode)
                tr, _, c, t = compile_split(f, *args)
                m = c(*args)
                print(mode, name, f"eqns {_count_eqns(tr.jaxpr.jaxpr)} trace {t['trace_s']:.2f} "
                      f"lower {t['lower_s']:.2f} xla {t['xla_s']:.2f} v_takeoff {float(m.v_takeoff[0]):.15f}",
                      flush=True)
    finally:
        H.settled_imu_calibration = forms["loop_start"]


if __name__ == "__main__":
    main()
