"""Skippy hop robustness with a longer balance before the push (README "Which fault fells it").

    python -m experiments.robustness_rest T_BALANCE OUT [ms]

The robustness Monte Carlo (16 trials, seed 0) of the model errors and the IMU offset, with the
hop's t_balance set to T_BALANCE s and t_total lengthened by the same amount
(``run_robustness(..., hop=...)``).
"""
import sys

import jax
import numpy as np

import skippy_jax
from skippy_jax.app import robustness as R
from skippy_jax.skippy.hop import HopConfig


def main(t_balance, out, main_springs=False):
    p = skippy_jax.load("skippy2d", **({"springs.main_enabled": True} if main_springs else {}))
    faults = {k: R.THESIS[k] for k in ("spring_f25", "mass", "com", "imu_offset")}
    t_total = round(float(np.asarray(p.hop.t_total)) + t_balance - HopConfig.t_balance, 6)
    doc = R.run_robustness(p, "hop", 16, faults, out, seed=0, plant="mjx",
                           hop={"t_balance": t_balance, "t_total": t_total})
    for g, d in doc["groups"].items():
        print(g, d["successes"], "/", d["n"], d["failures"])


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main(float(sys.argv[1]), sys.argv[2], len(sys.argv) > 3 and sys.argv[3] == "ms")
