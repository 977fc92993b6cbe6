"""No silent divergence (issue 11, deliverable 4): a batch element that blows up is named, its
non-finite metrics are JSON null, and the plot does not draw it.

What is compared: a 3-element radius sweep of rolling_dp (the shape of test_simulate_cli's sweep:
the same 1.5 s CSV command, ideal plant, rolling controller, so the rollout's compilation is
shared) whose third radius is NaN: params.py refuses it (contact.radius "is not finite"), but a
sweep's values enter the library's rollout traced and unchecked, so the NaN reaches that element's
state and nothing else (vmap keeps the elements apart). (Physical ways to diverge were tried
first and are not robust: the Gv = 0 design of Sec. 6.1.5, r = 0.10553 m, and lambda4 down to
-1800 1/s stay finite on the ideal plant, lambda4 = -3000 1/s diverges every element alike, and
an absurd r = 1e8 m overflowed with the MJX controller model but gives a finite, motionless run
with the closed-form one of physics.planar.)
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
    monkeypatch.setattr(S, "check_can_balance", lambda *a: None)  # let the NaN design through
    monkeypatch.setattr(S, "_designs", lambda p, sweep: [p])  # (Params.set would refuse r = NaN)
    tr, m, info = S.run(p, cmd, plant="ideal", controller="rolling",
                        sweep={"contact.radius": [0.0, 0.02, float("nan")]})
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
    for k in ("rms_error", "max_error", "max_abs_torque", "max_abs_q1"):  # NaN in the library: null, never a number
        assert saved[k][2] is None and isinstance(saved[k][0], float), (k, saved[k])
        assert np.isnan(np.asarray(getattr(m, k))[2])
    assert (tmp_path / "run" / "tracking.png").stat().st_size > 1000


def _hop_rows(p, cfg, **edit):
    """A hand-made hop trajectory of cfg.t_total (one row per control period): balanced at
    q10 = 48 mm, 10 V, residual 1e-6 m, the toe on the ground; ``edit`` maps a field to
    (row index, value) to spoil one sample."""
    from skippy_jax.skippy import hop as H

    n = int(round(cfg.t_total / cfg.balance.control_dt))
    z = np.zeros(n)
    rows = dict(t=np.arange(n) * cfg.balance.control_dt, phase=np.full(n, 3), com=np.tile([0.0, 0.4], (n, 1)),
                vcom=np.zeros((n, 2)), x_toe=z, toe_z=z - 1e-5, q4=z, q5=z, q10=z + 0.048, u=z + 0.048,
                voltage=z + 10.0, voltage_cmd=z + 10.0, residual=z + 1e-6, cxo=z, cx_ctrl=z, qdd=z, force=z,
                D=z + 1.0, Tc=z + 0.3, current=z + 2.0)
    for k, (i, v) in edit.items():
        rows[k] = rows[k].copy()
        rows[k][i] = v
    return H.HopTrajectory(**rows)


def test_skippy_hop_and_balance_flags():
    """skippy.hop.hop_metrics and skippy.control.balance_metrics (the metrics of every Skippy
    rollout) on hand-made trajectories, against the definitions of skippy.control.limit_flags:
    a clean one is not diverged and within limits; one NaN sample of q4 makes it diverged (and
    not re-balanced / balanced, not within limits); a loop residual of 2 mm (past the config's
    1 mm residual_limit) is a constraint violation: diverged; 30 V commanded on a 24 V battery,
    q10 = 0.2 m (past kine.q10_max = 0.12 m) and a motor current at the driver's 30 A
    (motor.current_limit) break a limit without diverging. In the metrics
    JSON (app.skippy_run.write_outputs' conversion) the NaN-carrying metrics are null; and
    ``skippy robustness``'s own judge of a hop (app.robustness.hop_flags) agrees with those flags.
    No tolerance: flags."""
    import jax

    import jax.numpy as jnp

    import skippy_jax as sj
    from skippy_jax.app import robustness as RB
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H

    p = sj.load("models/skippy2d.toml")
    cfg = H.HopConfig.from_params(p)
    hm = jax.jit(lambda tr: H.hop_metrics(tr, p, 0.048, cfg))
    bm = jax.jit(lambda tr: SC.balance_metrics(
        SC.BalanceTrajectory(t=tr.t, q4=tr.q4, q5=tr.q5, q10=tr.q10, u=tr.u, cx_true=tr.cx_ctrl, cx_ctrl=tr.cx_ctrl,
                             cxo=tr.cxo, qdd=tr.qdd, force=tr.force, voltage=tr.voltage, voltage_cmd=tr.voltage_cmd,
                             residual=tr.residual, toe_z=tr.toe_z, D=tr.D, Tc=tr.Tc, current=tr.current),
        0.0, cfg.balance, cfg.balance.control_dt, p.motor.battery, (p.kine.q10_min, p.kine.q10_max),
        p.motor.current_limit))
    cases = {  # edit: (diverged, within_limits, voltage ok, stops ok, current ok)
        "clean": ({}, (False, True, True, True, True)),
        "nan q4": ({"q4": (3000, np.nan)}, (True, False, True, True, True)),
        "residual 2 mm": ({"residual": (100, 2e-3)}, (True, False, True, True, True)),
        "30 V on 24 V": ({"voltage_cmd": (100, 30.0)}, (False, False, False, True, True)),
        "q10 past its stop": ({"q10": (100, 0.2)}, (False, False, True, False, True)),
        "current at the driver's 30 A": ({"current": (100, 30.0)}, (False, False, True, True, False)),
    }
    for name, (edit, want) in cases.items():
        tr = _hop_rows(p, cfg, **edit)
        for m in (hm(tr), bm(tr)):
            got = tuple(bool(getattr(m, k)) for k in ("diverged", "within_limits", "voltage_within_battery",
                                                       "q10_within_stops", "current_within_limit"))
            assert got == want, (name, type(m).__name__, got)
        if want[0]:
            assert not bool(hm(tr).rebalanced) and not bool(bm(tr).balanced), name
        # skippy robustness's judge of a hop (app.robustness.hop_flags, computed from the
        # trajectory on its own) agrees with the metrics' flags: diverged the same, and a limit
        # broken or diverged exactly where within_limits is false; never a success then
        fl = {k: bool(v) for k, v in RB.hop_flags(jnp, tr, hm(tr), cfg, p.motor.battery).items()}
        assert fl["diverged"] == want[0], (name, fl)
        assert (fl["limit_broken"] or fl["diverged"]) == (not want[1]), (name, fl)
        if not want[1]:
            assert not fl["success"], (name, fl)
    from skippy_jax.app.skippy_run import _py

    m = bm(_hop_rows(p, cfg, q4=(3000, np.nan)))
    md = {k: _py(v) for k, v in m._asdict().items()}
    assert md["max_q4_error"] is None and md["diverged"] is True
    json.dumps(md, allow_nan=False)
