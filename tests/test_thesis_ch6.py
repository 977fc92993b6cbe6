"""Ch.6 simulation results (Figs. 6.3, 6.4, 6.6, 6.7, 6.12, 6.13, 6.15-6.18) on the Ch.6 trajectory.

Torque mode, ideal plant (the thesis's setting), controller at 1 kHz, float32 (the product's dtype:
the claims are qualitative orderings with margins far above float32 round-off). The thesis gives
figures, not numbers, so each test checks the property the text states, with the margin it implies.
The Ch.6 command's timings are our reconstruction (skippy_jax.signals.commands.ch6).
"""

import jax
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.signals import commands as cmds
from skippy_jax.app import dp_run as S
from skippy_jax.dp import loop


@pytest.fixture(scope="module", autouse=True)
def float32():
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def cmd():
    return cmds.get_command("ch6", 1e-3)


@pytest.fixture(scope="module")
def p002():
    return sj.load("models/rolling_dp.toml", **{"contact.radius": 0.02})


R1 = [0.0, 0.02, 0.04, 0.06, 0.08, 0.10]  # Fig. 6.4
R2 = [0.20, 0.225, 0.25]  # Fig. 6.7


@pytest.fixture(scope="module")
def radius_sweep(cmd, p002):
    """Figs. 6.4 and 6.7's radii in one vmapped call (one compile, as ``skippy reproduce ch6``):
    rolling controller, ideal plant; element 1 is the r = 0.02 robot of Figs. 6.3 and 6.6."""
    return S.run(p002, cmd, plant="ideal", controller="rolling", sweep={"contact.radius": R1 + R2})


def _element(tree, i):
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[i], tree)


def test_fig_6_3_point_vs_rolling(cmd, p002, radius_sweep):
    """Point-foot controller on the r = 0.02 plant: RMS error >= 3x the rolling controller's, both
    balance (Fig. 6.3). Measured: 0.384 vs 0.094 rad (x4.1). The rolling run is the sweep's
    r = 0.02 element."""
    point = S.run(p002, cmd, plant="ideal", controller="point")[1]
    rolling = _element(radius_sweep[1], 1)
    assert bool(point.balanced) and bool(rolling.balanced)
    assert float(point.rms_error) >= 3 * float(rolling.rms_error)


def test_fig_6_4_6_7_radius_sweeps(cmd, radius_sweep):
    """Figs. 6.4/6.7: r = 0..0.10 and 0.20..0.25 (one vmapped sweep). The error grows with r up to
    0.08 and is much larger (> 2x) at 0.10; 0.20-0.25 track, more accurately as r grows.
    Fig. 6.6: the lean in anticipation before the first ramp has opposite signs at r = 0.02 (Gv > 0)
    and r = 0.2 (Gv < 0)."""
    tr, m, _ = radius_sweep
    e = np.asarray(m.rms_error)
    e1, e2 = e[:len(R1)], e[len(R1):]
    assert np.all(np.asarray(m.balanced))
    assert np.all(np.diff(e1[:5]) > 0) and e1[5] > 2 * e1[4]
    assert np.all(np.diff(e2) < 0)
    k = int(np.argmax(np.abs(np.diff(cmd.q)) > 1e-6)) - 50
    y = np.asarray(tr.y)
    assert np.sign(y[1, k, 0]) == -np.sign(y[len(R1), k, 0]) != 0


def test_fig_6_12_6_13_wheel(cmd):
    """Stick on a wheel: tracks the Ch.6 trajectory balanced (Fig. 6.12); with the velocity command
    (q2 = integral of v/r, Sec. 6.1.7) the steady travel speed is within 5 % of v (Fig. 6.13). The
    velocity command lasts as long as the Ch.6 command (same shape: one compiled rollout for both)."""
    w = sj.load("models/wheel.toml")
    _, m, _ = S.run(w, cmd, plant="ideal", controller="rolling")
    assert bool(m.balanced)
    v, r = 0.5, float(w.contact.radius)
    n = len(cmd.q)
    assert n * 1e-3 >= 8.0
    vc = cmds.constant_velocity(1e-3, v=v, r=r, t_ramp=1.0, t_start=1.0, duration=n * 1e-3)
    vc = cmds.Command(*(np.asarray(x)[:n] for x in vc))
    tr, m, _ = S.run(w, vc, plant="ideal", controller="rolling")
    speed = -r * np.asarray(tr.yd)[6000:8000, 0]
    assert bool(m.balanced)
    assert abs(np.mean(speed) - v) < 0.05 * v


def test_fig_6_15_to_6_18_slope(cmd):
    """Sec. 6.2 (Table 6.3 robot, lambda4 = -20): on a -22.5 deg slope the slope controller (RS)
    tracks better than the flat rolling one (RC) (Fig. 6.15); the sweep -pi/4..pi/4 runs balanced in
    one vmapped call (Figs. 6.16-6.18); RS is that sweep's -pi/8 element."""
    h = sj.load("models/rolling_dp_hw.toml", **{"contact.slope": -np.pi / 8, "control.lambda4": -20.0})
    rc = S.run(h, cmd, plant="ideal", controller="rolling")[1]
    slopes = [-np.pi / 4, -np.pi / 8, 0.0, np.pi / 8, np.pi / 4]
    _, m, _ = S.run(h, cmd, plant="ideal", controller="slope", sweep={"contact.slope": slopes})
    rs = _element(m, 1)
    assert bool(rc.balanced) and bool(rs.balanced)
    assert float(rs.rms_error) < float(rc.rms_error)
    assert np.all(np.asarray(m.balanced))


def test_ideal_and_mjx_agree_on_ch6(cmd, p002, radius_sweep):
    """The two plants on the Ch.6 trajectory (r = 0.02, rolling controller): the RMS difference of q2
    is well below (< 10 %) the tracking error itself. Measured 2.1e-3 vs 0.094 rad. The ideal run
    is the sweep's r = 0.02 element.

    The MJX run's rolling-contact residual (the foot's distance from the plane less r,
    ``Trajectory.contact_gap``) stays far inside dp.loop.CONTACT_GAP_TOL (1 mm): measured -22 um
    at most (the soft contact's compression under the run's loads), bound 10 % of the tolerance;
    and the divergence test reads it: one instant past the tolerance makes the run diverged (not
    balanced), one inside it does not (flags: no tolerance)."""
    tri, mi = _element(radius_sweep[0], 1), _element(radius_sweep[1], 1)
    trm, mm, _ = S.run(p002, cmd, plant="mjx", controller="rolling")
    diff = float(np.sqrt(np.mean((np.asarray(trm.y)[:, 1] - np.asarray(tri.y)[:, 1]) ** 2)))
    assert bool(mm.balanced) and not bool(mm.diverged)
    assert diff < 0.1 * float(mi.rms_error)
    assert float(np.max(np.abs(np.asarray(trm.contact_gap)))) < 0.1 * loop.CONTACT_GAP_TOL
    assert float(np.max(np.abs(np.asarray(tri.contact_gap)))) == 0.0  # the ideal plant rolls exactly
    for gap, div in ((1.5 * loop.CONTACT_GAP_TOL, True), (0.5 * loop.CONTACT_GAP_TOL, False)):
        m2 = loop.metrics(trm._replace(contact_gap=trm.contact_gap.at[100].set(gap)))
        assert bool(m2.diverged) is div and bool(m2.balanced) is (not div)
