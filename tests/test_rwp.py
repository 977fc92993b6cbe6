"""The RWP special-case controller (Sec. 4.2, eqs. 4.23-4.31) on models/rwp.toml.

* its constants reproduce Table 4.1 and the structure of 4.24/4.29 (closed forms);
* it equals the general controller (4.3-4.22) to small-angle order: at states of size eps the two
  torques differ by O(eps^3), i.e. relatively O(eps^2) (the sin q1 ~ q1 and cos q1 ~ 1 of 4.28
  and the configuration dependence of Y1, Y2, Tc that 4.29 drops);
* in closed loop (torque mode, exact sensors) on both plants it tracks a 1 rad smooth step of
  the wheel angle q2 like the theoretical response q_t = q_c / (1 + s/20) (4.21).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.signals import commands
from skippy_jax.dp import control as controller
from skippy_jax.dp import model as mjcf
from skippy_jax.dp import loop as ml
from skippy_jax.dp import plants as pl
from skippy_jax.dp import rwp

STEP = 1.0  # rad, wheel-angle step (the wheel is symmetric: any q2 balances, Sec. 4.2)


@pytest.fixture(scope="module")
def model():
    p = sj.load("models/rwp.toml")
    return p, mjcf.build_tree(p)


def test_constants_reproduce_table_4_1(model):
    """Tc = 0.182 s, G_omega = -0.071, m c = 0.55 kg m (Table 4.1, tuned; the file's body values
    are chosen to reproduce them to 1e-8), H11 = m c g Tc^2 and Y2/Y1 = -Tc^2 (4.24, 4.29)."""
    p, tree = model
    k = jax.jit(lambda p: rwp.constants(tree, p))(p)
    np.testing.assert_allclose(k.Tc, 0.182, rtol=1e-8)
    np.testing.assert_allclose(k.G_omega, -0.071, rtol=1e-7)
    np.testing.assert_allclose(k.mcg / 9.81, 0.55, rtol=1e-8)
    np.testing.assert_allclose(k.H11, k.mcg * k.Tc**2, rtol=1e-12)
    np.testing.assert_allclose(k.H12, -k.G_omega * k.H11, rtol=1e-12)
    np.testing.assert_allclose(k.Y2 / k.Y1, -k.Tc**2, rtol=1e-12)
    assert float(rwp.tc_star(p, k)) == pytest.approx(0.182)  # control.Tc_star of the file


def test_equivalent_to_the_general_controller_to_small_angle_order(model):
    """Torques (and accelerations) of rwp.control_law and controller.control_law (point contact)
    at 16 random states y, yd, u of size eps. The difference must scale as eps^3: d/eps^3 is the
    same at eps = 1e-2 and 1e-3 to 1 % (measured 57.65 and 57.65 N m), and it is small: relative
    to the torque, < 1e-4 at eps = 1e-2 (measured 5.2e-5). Tc* = 0.182 s for both."""
    p, tree = model
    k = jax.jit(lambda p: rwp.constants(tree, p))(p)
    Ts = 0.182
    V = jnp.asarray(np.random.default_rng(0).standard_normal((16, 5)))

    def both(v):
        a = rwp.control_law(tree, p, v[:2], v[2:4], v[4], Ts, consts=k)
        b = controller.control_law(tree, p, v[:2], v[2:4], v[4], Ts, contact="point")
        return jnp.stack([a.tau, b.tau, a.qdd, b.qdd])

    f = jax.jit(jax.vmap(both))
    scaled = []
    for eps in (1e-2, 1e-3):
        r = np.asarray(f(V * eps))
        dtau, dqdd = np.max(np.abs(r[:, 0] - r[:, 1])), np.max(np.abs(r[:, 2] - r[:, 3]))
        scaled.append((dtau / eps**3, dqdd / eps**3))
        if eps == 1e-2:
            assert dtau / np.max(np.abs(r[:, 1])) < 1e-4
            assert dqdd / np.max(np.abs(r[:, 3])) < 1e-4
    np.testing.assert_allclose(scaled[0], scaled[1], rtol=1e-2)


def test_rejects_a_rolling_contact(model):
    p, tree = model
    with pytest.raises(ValueError, match="must be 'point'"):
        rwp.control_law(tree, p, jnp.zeros(2), jnp.zeros(2), 0.0, 0.182, contact="rolling")


@pytest.mark.parametrize("kind", ["ideal", "mjx"])
def test_tracks_a_smooth_step_of_the_wheel(model, kind):
    """1 rad minimum-jerk step of q2 (0.3 s rise at t = 1.2 s: more than 3 Tc* of advance notice)
    on the pinned RWP, torque mode, exact sensors, the RWP controller with its constants computed
    once. Reference: q_t (4.21). Bound: RMS(q2 - q_t) < 0.2 % of the step (measured 0.039 % on both
    plants: what remains is the small-angle model of 4.28 at |q1| < 0.02 rad; the mjx plant's Euler
    step adds nothing visible), and q2 settles within 1e-3 rad of the command by 2.5 s."""
    p, tree = model
    plant = pl.make_plant(p, kind)
    pc, contact = controller.controller_params(p, "rwp")
    c = commands.smooth_step(1e-3, amplitude=STEP, t_step=1.2, rise=0.3, duration=2.5)
    qc, dqc, ddqc = map(jnp.asarray, (c.q, c.dq, c.ddq))
    opts = ml.LoopOptions(actuation="torque", q2d_source="true", q2_counts=None, motor_counts=None)

    def run(p, pc):
        law = rwp.make_control_law(rwp.constants(tree, pc))
        return ml.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc, options=opts, law=law)

    tr = jax.jit(run)(p, pc)
    m = ml.metrics(tr)
    assert bool(m.balanced)
    assert float(m.rms_error) < 2e-3 * STEP
    assert abs(float(tr.y[-1, 1]) - STEP) < 1e-3
    assert float(m.max_abs_q1) < 0.05  # the small-angle regime the special case assumes
