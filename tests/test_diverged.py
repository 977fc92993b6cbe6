"""No silent divergence (issue 11, deliverable 4): a batch element that blows up is named, its
non-finite metrics are JSON null, and the plot does not draw it.

What is compared: a 3-element radius sweep of rolling_dp (the shape of test_simulate_cli's sweep:
the same 1.5 s CSV command, ideal plant, rolling controller, so the rollout's compilation is
shared) whose third radius is absurd, r = 1e8 m: params.py refuses it (contact.radius <= 0.28 m),
but a sweep's values enter the library's rollout traced and unchecked, and that element's state
overflows to inf/NaN within the run (measured: max |q'| 1.5e164 rad/s, then non-finite). (The
Gv = 0 design of Sec. 6.1.5, r = 0.10553 m, and lambda4 down to -1800 1/s were tried first: the
ideal plant stays finite with them, and lambda4 = -3000 1/s diverges every element alike.)
That element must be ``diverged`` (non-finite state or a joint rate past dp.loop.DIVERGED_RATE)
with its non-finite metrics null in metrics.json (strict JSON: no NaN/Infinity tokens), the
other two (r = 0, 0.02 m: balancing designs, test_simulate_cli) must not be. No tolerance: flags
and nulls.
"""

import json

import numpy as np

import skippy_jax as sj
from skippy_jax.app import dp_run as S
from skippy_jax.dp import loop
from skippy_jax.signals import commands as cmds


def _strict(text):
    def bad(c):
        raise AssertionError(f"metrics.json holds {c}")
    return json.loads(text, parse_constant=bad)


def test_sweep_names_the_diverged_element(tmp_path, monkeypatch):
    csv = tmp_path / "step.csv"
    t = np.linspace(0, 1.5, 16)
    q = np.where(t > 0.9, 0.05, 0.0)
    csv.write_text("t,q\n" + "\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(t, q)) + "\n")
    p = sj.load("models/rolling_dp.toml")
    cmd = cmds.load_csv(csv, float(p.sim.control_dt))
    monkeypatch.setattr(S, "check_can_balance", lambda *a: None)  # let the absurd design through
    tr, m, info = S.run(p, cmd, plant="ideal", controller="rolling",
                        sweep={"contact.radius": [0.0, 0.02, 1e8]})
    div = np.asarray(m.diverged)
    assert div.tolist() == [False, False, True], div
    assert loop.diverged_elements(m) == [2]
    assert not bool(np.asarray(m.balanced)[2]) and not bool(np.asarray(m.within_limits)[2])
    assert np.asarray(m.balanced)[:2].all()
    md = S.write_outputs(tmp_path / "run", p, tr, m, info)
    saved = _strict((tmp_path / "run" / "metrics.json").read_text())
    assert saved["diverged_elements"] == [2] and saved["diverged"] == [False, False, True]
    for k, v in saved.items():  # every per-element number of the two good elements is a finite number
        if isinstance(v, list) and len(v) == 3 and k not in ("limits_broken",):
            for x in v[:2]:
                assert x is None or isinstance(x, (bool, int, float, str)), (k, v)
    assert md["diverged_elements"] == [2]
    assert saved["max_abs_q1"][2] is None  # inf in the library's metric: null, never a number
    assert (tmp_path / "run" / "tracking.png").stat().st_size > 1000
