"""Skippy's balance (the hop loop's no-push schedule, MJX plant, motor mode) after a 5 mm q10
command step at 0.5 s, 5 s: the IMU latency's ringing and its compensation. Prints q10 every 0.1 s
after the step (relative to its final value) and the zero crossings.

    python -m experiments.latency_step ELEMENTS [FIELD=VALUE]... [set:KEY=VALUE]...

ELEMENTS: comma-separated trial indices of the all-faults run (seed 0; the plant gets that trial's
model errors, masses, CoMs and F25, the controller keeps the nominal model; the sensor faults are
off), -1 the nominal plant. FIELD=VALUE: a :class:`skippy_jax.skippy.control.BalanceConfig` field
(``imu_latency=0``, ``imu_predict=momentum``, ``observer=false``, ...); set:KEY=VALUE a model value.
Measured (README, Robustness): the nominal plant at 5 ms rings at ~0.5 Hz with 55 % overshoot
(the peak over the value at 5 s);
``imu_latency=0`` and ``imu_predict=momentum`` do not.
"""
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import skippy_jax  # noqa: E402
from skippy_jax.app import robustness as R  # noqa: E402
from skippy_jax.app import skippy_run as K  # noqa: E402
from skippy_jax.params import parse_value  # noqa: E402
from skippy_jax.signals import faults as F  # noqa: E402
from skippy_jax.skippy import control as SC  # noqa: E402


def main():
    p = skippy_jax.load("models/skippy2d.toml")
    els = [int(x) for x in sys.argv[1].split(",")]
    kw = {}
    for a in sys.argv[2:]:
        k, v = a.split("=", 1)
        if k.startswith("set:"):
            p = p.set(k[4:], parse_value(v))
        else:
            kw[k] = parse_value(v)  # the CLI's --set parser: bools, numbers, else the string
    faults = R.parse_faults(None, p.kind)
    bc = dataclasses.replace(SC.BalanceConfig.from_params(p, imu_latency=0.005, imu_predict="none"), **kw)
    plant, tree = K._models(p)
    q_ref, N, k_step = float(np.asarray(p.hop.q10_ref)), 5000, 500
    u = jnp.where(jnp.arange(N) >= k_step, q_ref + 0.005, q_ref)
    model_errors = ("mass", "com", "spring_f25")

    def element(key, values):
        fz, _ = R._element_faults(jax, jnp, F, key, values, N * 1e-3, 1e-3)
        pp = F.perturb_params(p, fz)
        keep = ("key", "mass_err", "com_err", "f25_err")
        fz0 = fz._replace(**{k: jnp.zeros_like(getattr(fz, k)) for k in fz._fields if k not in keep})
        bt, _ = SC.balance_rollout(plant, tree.obj, pp, u, config=bc, faults=fz0, p_ctrl=p)
        return bt.q10[::10] - q_ref

    base = jax.random.PRNGKey(0)
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(np.array(els)))
    vals = {n: jnp.asarray(np.array([0.0 if (e < 0 or n not in model_errors) else faults.get(n, 0.0)
                                     for e in els]), float) for n in R.FAULTS}
    t = time.time()
    q, _ = R._batched(element, keys, vals)
    print(f"{bc.imu_latency * 1e3:g} ms latency, imu_predict {bc.imu_predict}, {kw}: {time.time() - t:.0f} s")
    q = np.asarray(q) * 1e3
    for i, e in enumerate(els):
        x = q[i, k_step // 10:] - q[i, -1]
        tt = np.arange(len(x)) * 0.01
        zc = tt[1:][np.sign(x[1:]) != np.sign(x[:-1])]
        over = (q[i, k_step // 10:].max() - q[i, -1]) / q[i, -1] * 100  # of the final value, at 5 s
        print(f" trial {e:4d}: final {q[i, -1]:.2f} mm, overshoot {over:.0f} %, zero crossings (s after the step) "
              f"{np.round(zc, 2).tolist()[:8]}")
        print("   q10 - final every 0.1 s (mm):", np.round(x[::10], 2).tolist()[:45])


if __name__ == "__main__":
    main()
