"""`skippy simulate` contract: files written, metrics keys, per-batch-element lists, CSV commands,
clear errors for bad input before compiling."""

import json

import numpy as np
import pytest

from skippy_jax.app import cli


def test_simulate_sweep_writes_per_element_metrics(tmp_path, capsys):
    """A 3-radius sweep from a CSV command: every metric is a list of 3; files have stable names."""
    csv = tmp_path / "step.csv"
    t = np.linspace(0, 1.5, 16)
    q = np.where(t > 0.9, 0.05, 0.0)
    csv.write_text("t,q\n" + "\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(t, q)) + "\n")
    out = tmp_path / "run"
    rc = cli.main(["simulate", "models/rolling_dp.toml", "--command", str(csv), "--plant", "ideal",
                   "--controller", "rolling", "--sweep", "contact.radius=0,0.02,0.04", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for k in ("rms_error", "max_error", "max_abs_torque", "max_abs_q1", "balanced"):
        assert isinstance(m[k], list) and len(m[k]) == 3
    assert all(m["balanced"])
    assert (out / "tracking.png").stat().st_size > 1000
    a = np.load(out / "trajectory.npz")
    assert a["y"].shape[0] == 3 and a["y"].shape[2] == 2


@pytest.mark.parametrize("args,words", [
    (["--sweep", "contact.radius=0,0.5"], ["contact.radius", "0.5", "<= 0.28"]),
    (["--set", "control.lambda4=5"], ["control.lambda4", "1/s", "< 0"]),
    (["--sweep", "contact.radius=0.10553"], ["physically unable to balance"]),
])
def test_simulate_bad_input(args, words, tmp_path, capsys):
    rc = cli.main(["simulate", "models/rolling_dp.toml", "--command", "hold", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err
    assert rc == 2
    for w in words:
        assert w in err, err
    assert not (tmp_path / "x").exists()  # nothing half-written


@pytest.mark.parametrize("args,words", [
    (["--command", "jump"], ["--command", "'jump'", "hop", "balance"]),
    (["--command", "hop", "--cx-offset", "0.5"], ["--cx-offset", "0.5", "m", "0.02"]),
    (["--command", "hop", "--imu-latency", "40"], ["--imu-latency", "40", "ms", "<= 20"]),
    (["--command", "hop", "--plant", "ideal"], ["--plant mjx"]),
    (["--command", "hop", "--set", "motor.battery=-3"], ["motor.battery", "-3", "V", "> 0"]),
    (["--command", "hop", "--duration", "0.2"], ["--duration", "0.2", "s", ">= 1"]),
    (["--command", "hop", "--profile", "PROFILE"], ["--profile", "30", "motor.battery", "24"]),
    (["--command", "hop", "--t-land", "3"], ["--t-land", "3", "s", "<= 1"]),
    (["--command", "hop", "--yield-gain", "-1"], ["--yield-gain", "-1", "(m/s)/rad", ">= 0"]),
    (["--command", "hop", "--yield-damping", "0.9"], ["--yield-damping", "0.9", "(m/s)/(rad/s)", "<= 0.5"]),
    (["--command", "hop", "--reengage", "time", "--landing", "yield"], ["--landing yield", "--reengage touchdown"]),
])
def test_simulate_skippy_bad_input(args, words, tmp_path, capsys):
    """skippy2d's hop/balance options are checked (name, value, unit, range) before any compile,
    and nothing is written."""
    prof = tmp_path / "prof.csv"
    prof.write_text("V\n5\n30\n2\n")
    args = [str(prof) if a == "PROFILE" else a for a in args]
    rc = cli.main(["simulate", "models/skippy2d.toml", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err
    assert rc == 2
    for w in words:
        assert w in err, err
    assert not (tmp_path / "x").exists()
