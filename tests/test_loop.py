"""The double pendulums' one closed loop (skippy_jax.dp.loop): compiled once per structure, and
the model file's actuator limits checked in every mode.

What is compared: the number of XLA compilations during a second ``skippy simulate``-equivalent
run (``app.dp_run.run``) of the same structure, counted through JAX's public monitoring events
(conftest.CompileCounter) -- it must be exactly 0, not "small"; and the limit flags against the
numbers the same run reports (max |torque| against ``actuator.slip_torque``).
"""

import json

import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.app import dp_run as S
from skippy_jax.signals import commands as cmds


@pytest.fixture(scope="module")
def wide_foot():
    """rolling_dp with r = 0.1 m (Gv near zero, Sec. 6.1.5): a 0.5 rad step rising in 50 ms asks
    the crossbar for more torque (3.9 N m, measured) than the capstan's 3 N m slip limit."""
    p = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.1})
    cmd = cmds.smooth_step(1e-3, amplitude=0.5, t_step=0.1, rise=0.05, duration=0.6)
    first = S.run(p, cmd, plant="ideal", controller="rolling")
    return p, cmd, first


def test_second_run_of_the_same_structure_compiles_nothing(wide_foot, compile_counter):
    """Same model structure, controller, plant, options and duration: the jitted rollout of
    ``dp.loop.run`` is reused (its LoopSpec hashes by value, DPModel by its MJCF text). A new
    value of a traced parameter (lambda4) is not a new structure either. The results of the
    repeated call equal the first (same compiled code, same inputs)."""
    p, cmd, (tr1, m1, _) = wide_foot
    with compile_counter as c:
        tr2, m2, _ = S.run(p, cmd, plant="ideal", controller="rolling")
    assert c.compiles == 0, f"{c.compiles} compilations on a repeated run"
    np.testing.assert_array_equal(np.asarray(tr1.y), np.asarray(tr2.y))
    with compile_counter as c:
        _, m3, _ = S.run(p.set("control.lambda4", -15.0), cmd, plant="ideal", controller="rolling")
    assert c.compiles == 0, f"{c.compiles} compilations for a new lambda4 value"
    assert float(m3.rms_error) != float(m1.rms_error)  # the new value did reach the rollout


def test_torque_beyond_the_slip_limit_is_reported(wide_foot, tmp_path):
    """Torque mode on the r = 0.1 m foot: |tau| exceeds actuator.slip_torque (3 N m), so the run
    is not within the model's limits and metrics.json names the limit, whatever ``balanced``
    says (an ideal actuator cannot fall for lack of torque)."""
    p, cmd, (tr, m, info) = wide_foot
    slip = float(p.actuator.slip_torque)
    assert float(m.max_abs_torque) > slip
    assert not bool(m.torque_within_slip) and not bool(m.within_limits)
    md = S.write_outputs(tmp_path, p, tr, m, info)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["within_limits"] is False and md["within_limits"] is False
    assert "actuator.slip_torque" in " ".join(saved["limits_broken"])
    # the gentle small step of the nominal robot stays inside every limit
    q = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.1})
    small = cmds.smooth_step(1e-3, amplitude=0.01, t_step=0.1, rise=0.3, duration=0.6)
    _, ms, _ = S.run(q, small, plant="ideal", controller="rolling")
    assert bool(ms.within_limits), ms


def test_skippy_runs_are_keyed_by_structure_not_by_object():
    """The Skippy hop and balance runs (app.skippy_run) are module-level jits with the plant, the
    controller tree and the config static: two plants built from the same model compare and
    hash equal (by their MJCF text), as do the wrapped trees, so the second run of a model finds
    the first's compiled rollout whatever its traced values that the MJCF does not hold (poles,
    profile, offsets); a model with other nominal numbers or another structure (the main springs)
    is a new key. This
    checks the keys without compiling a Skippy rollout (the compile count itself is measured on
    the DP loop above)."""
    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import plant as SP

    p = sj.load("models/skippy2d.toml")
    a, b = SP.build_skippy_plant(p), SP.build_skippy_plant(sj.load("models/skippy2d.toml"))
    assert a == b and hash(a) == hash(b)
    (pa, ta), (pb, tb) = K._models(p), K._models(p.set("control.lambda4", -7.0))  # not in the MJCF
    assert pa == pb and ta == tb and hash(ta) == hash(tb)
    # a design number is written into the MJCF (the static model's nominal values): a new key
    assert K._models(p.set("dyn.torso_m", 4.5))[0] != pa
    assert K._jitted() is K._jitted()
    pm = p.set("springs.main_enabled", True)
    assert SP.build_skippy_plant(pm) != a
