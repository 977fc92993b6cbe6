"""``skippy bench``: throughput of batched closed-loop rollouts, recorded with the device named.

Speed targets live here, never in timed tests. Each case is one jit-compiled, vmapped call over a
batch of contact radii (rolling_dp, rolling controller, torque mode, a smooth-step command); the
batch axis is sharded over all local devices (``jax.sharding``), so one GPU, several GPUs or the
CPU run the same code. Reported: compile time, steady run time (best of ``repeats``), rollouts per
second and simulated plant steps per second.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import skippy_jax as sj
from skippy_jax.signals import commands as cmds
from skippy_jax.dp.control import controller_params
from skippy_jax.dp.model import build_tree
from skippy_jax.dp.plants import make_plant
from skippy_jax.dp.loop import TORQUE, closed_loop, metrics


def device_info() -> dict:
    d = jax.devices()
    return {"backend": jax.default_backend(), "devices": [str(x.device_kind) for x in d], "count": len(d),
            "jax": jax.__version__, "host": platform.processor() or platform.machine()}


def _sharded(x):
    devs = np.array(jax.devices())
    if x.shape[0] % len(devs):
        return x
    mesh = Mesh(devs, ("batch",))
    return jax.device_put(x, NamedSharding(mesh, PartitionSpec("batch")))


def bench_case(plant_kind: str, batch: int, duration: float, repeats: int = 3, dtype=jnp.float32) -> dict:
    p = sj.load("models/rolling_dp.toml")
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), p)
    c = cmds.smooth_step(1e-3, amplitude=0.2, t_step=0.6, rise=0.3, duration=duration)
    qc, dqc, ddqc = (jnp.asarray(x, dtype) for x in (c.q, c.dq, c.ddq))
    pl = make_plant(p, plant_kind)
    tree = build_tree(p)

    def one(r):
        pp = p.set("contact.radius", r)
        pc, contact = controller_params(pp, "rolling")
        return metrics(closed_loop(pl, tree, pp, pc, contact, qc, dqc, ddqc, options=TORQUE)).rms_error

    f = jax.jit(jax.vmap(one))
    radii = _sharded(jnp.linspace(0.0, 0.08, batch, dtype=dtype))
    t0 = time.perf_counter()
    out = f(radii).block_until_ready()
    t_compile = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(radii).block_until_ready()
        runs.append(time.perf_counter() - t0)
    t = min(runs)
    steps = batch * qc.shape[0] * 5
    return {"plant": plant_kind, "batch": batch, "sim_seconds": duration, "dtype": str(np.dtype(dtype)),
            "first_call_s": t_compile, "run_s": t, "rollouts_per_s": batch / t, "plant_steps_per_s": steps / t,
            "finite": bool(np.all(np.isfinite(np.asarray(out))))}


def run_bench(out: str | Path, batches=(1, 64), duration: float = 1.0, plants=("ideal", "mjx")) -> dict:
    res = {"device": device_info(), "cases": []}
    for pk in plants:
        for b in batches:
            r = bench_case(pk, b, duration)
            res["cases"].append(r)
            print(json.dumps(r))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(res, indent=2))
    return res
