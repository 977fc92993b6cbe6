"""Skippy hop robustness with a longer balance before the push (README "Which fault fells it").

    python -m experiments.robustness_rest T_BALANCE OUT [ms]

The robustness Monte Carlo (16 trials, seed 0) of the model errors and the IMU offset, with the
hop's t_balance set to T_BALANCE s (and t_total lengthened by the same amount).
"""
import sys, json, dataclasses
import jax
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.skippy import hop as H
from skippy_jax.app import robustness as R

tb = float(sys.argv[1]); out = sys.argv[2]; ms = len(sys.argv) > 3 and sys.argv[3] == "ms"
faults = {k: R.THESIS[k] for k in ("spring_f25", "mass", "com", "imu_offset")}
orig = H.HopConfig.from_params.__func__
def fp(cls, p, balance=None, **kw):
    c = orig(cls, p, balance=balance, **kw)
    return dataclasses.replace(c, t_balance=tb, t_total=round(c.t_total + tb - 0.2, 6))
H.HopConfig.from_params = classmethod(fp)
p = skippy_jax.load("skippy2d", **({"springs.main_enabled": True} if ms else {}))
doc = R.run_robustness(p, "hop", 16, faults, out, seed=0, plant="mjx")
for g, d in doc["groups"].items():
    print(g, d["successes"], "/", d["n"], d["failures"])
