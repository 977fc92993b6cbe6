"""Batches sharded over several devices give one device's results (app/sharding.py, issue 13).

CI has one CPU; XLA can split it into N host "devices" (``--xla_force_host_platform_device_count``),
which must be set before JAX starts, so the 4-device runs are subprocesses. What they compare:

* a ``--sweep`` of three radii (dp_run.run: the batch padded to 4 and sharded over a 4-device
  mesh by XLA's SPMD partitioner) against the same sweep on this process's single device: every
  element's RMS error and final state to 1e-12 relative (the same per-element arithmetic; only a
  different fusion of the partitioned program could add round-off);
* ``skippy optimise --starts 4`` (the starts sharded) against one device: every step to 1e-12;
* ``skippy robustness`` (its own sharded vmapped call, 25 rollouts padded to 28) on 4 devices
  against 1 device, both in subprocesses with the same seed, in float64 (``JAX_ENABLE_X64``: the
  command's dtype is ``jnp.result_type(float)``): the same outcome of every trial and the same
  group rates, its drawn sizes exactly (the same PRNG draws), its metrics to 1e-9 relative. The
  partitioned program may fuse differently, and its round-off is carried through 300 closed-loop
  periods with encoder noise: in float32 that reached 4.7e-3 relative on a small RMS error (a
  run on 2026-12-22; 2e-4 before), which is why the comparison is made in float64, where the
  same amplification leaves 1.7e-12 (measured); a mixed-up element differs at 1e-2 or more.
"""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

SWEEP = '''
import json, jax, numpy as np
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.app import dp_run, sharding
from skippy_jax.signals import commands
p = skippy_jax.load("models/rolling_dp.toml")
c = commands.get_command("smooth_step", 1e-3, amplitude=0.2, t_step=0.1, rise=0.1, duration=0.3)
tr, m, info = dp_run.run(p, c, controller="rolling", sweep={"contact.radius": [0.0, 0.02, 0.04]})
x, B = sharding.shard_batch(jax.numpy.zeros((3, 2)))
print(json.dumps({"n_dev": jax.local_device_count(), "sharded_over": len(x.sharding.device_set), "B": B,
                  "rms": np.asarray(m.rms_error).tolist(), "y_end": np.asarray(tr.y)[:, -1].tolist()}))
'''


def _env(n, x64=False):
    # this process's XLA flags (conftest: -O0, the classic emitters: cheap compiles, the same
    # numbers to round-off) with the device count replaced
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT),
               XLA_FLAGS=" ".join([f"--xla_force_host_platform_device_count={n}", *flags]))
    if x64:  # the commands' own dtype (jnp.result_type(float)) becomes float64
        env["JAX_ENABLE_X64"] = "1"
    env.pop("SKIPPY_TEST_JAX_CACHE", None)
    return env


def _python(code_or_args, n, x64=False):
    args = ["-c", code_or_args] if isinstance(code_or_args, str) else code_or_args
    r = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=_env(n, x64), cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_sweep_on_4_devices_equals_one_device():
    import jax

    from skippy_jax import load
    from skippy_jax.app import dp_run
    from skippy_jax.signals import commands

    out = json.loads(_python(SWEEP, 4).strip().splitlines()[-1])
    assert out["n_dev"] == 4 and out["sharded_over"] == 4 and out["B"] == 3
    assert jax.local_device_count() == 1
    p = load("models/rolling_dp.toml")
    c = commands.get_command("smooth_step", 1e-3, amplitude=0.2, t_step=0.1, rise=0.1, duration=0.3)
    tr, m, _ = dp_run.run(p, c, controller="rolling", sweep={"contact.radius": [0.0, 0.02, 0.04]})
    np.testing.assert_allclose(out["rms"], np.asarray(m.rms_error), rtol=1e-12)
    np.testing.assert_allclose(out["y_end"], np.asarray(tr.y)[:, -1], rtol=1e-12, atol=1e-15)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_robustness_on_4_devices_equals_one_device(tmp_path):
    args = ["-m", "skippy_jax.app.cli", "robustness", "idp", "--command", "hold", "--duration", "0.3",
            "--trials", "8", "--fault", "imu_offset=0.01", "--fault", "encoder_noise=0.0073", "--seed", "0",
            "--quiet"]
    for n in (1, 4):
        _python(args + ["--out", str(tmp_path / f"d{n}")], n, x64=True)
    a, b = _rows(tmp_path / "d1" / "trials.csv"), _rows(tmp_path / "d4" / "trials.csv")
    assert len(a) == len(b) == 1 + 3 * 8 and a[0].keys() == b[0].keys()
    worst = 0.0
    for ra, rb in zip(a, b):
        for k in ra:
            try:
                x, y = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], k  # outcomes, group names
                continue
            tol = 0.0 if k.startswith("size_") or k == "element" else 1e-9
            assert (np.isnan(x) and np.isnan(y)) or abs(x - y) <= tol * max(abs(x), abs(y), 1e-30), (k, x, y)
            if not np.isnan(x):
                worst = max(worst, abs(x - y) / max(abs(x), abs(y), 1e-30))
    print(f"\nrobustness, 4 devices against 1 (float64): worst relative difference {worst:.1e}")
    ma = json.loads((tmp_path / "d1" / "metrics.json").read_text())
    mb = json.loads((tmp_path / "d4" / "metrics.json").read_text())
    assert ma["groups"] == mb["groups"]


def test_optimiser_starts_on_4_devices_equal_one_device(tmp_path):
    """``skippy optimise --starts 4`` (the starts' batch sharded over a 4-device mesh,
    optimise.run) against the same run on this process's one device: every step's best objective
    and varied values to 1e-12 relative (measured ~1e-15: the same per-start arithmetic)."""
    from skippy_jax.app.cli import main

    args = ["optimise", "rolling_dp", "--objective", "tracking", "--command",
            "smooth_step:amplitude=0.3,t_step=0.35,rise=0.2,duration=0.8", "--max-torque", "0.5",
            "--steps", "3", "--starts", "4", "--quiet"]
    _python(["-m", "skippy_jax.app.cli", *args, "--out", str(tmp_path / "d4")], 4)
    assert main(args + ["--out", str(tmp_path / "d1")]) == 0
    a, b = _rows(tmp_path / "d1" / "history.csv"), _rows(tmp_path / "d4" / "history.csv")
    assert len(a) == len(b) == 3
    for ra, rb in zip(a, b):
        assert ra["start"] == rb["start"]
        for k in ("objective", "control.lambda4", "contact.radius"):
            np.testing.assert_allclose(float(rb[k]), float(ra[k]), rtol=1e-12, err_msg=k)
