"""Closed-loop balancing in torque mode: the small-signal tracking test of issue 3.

A 0.05 rad smooth step of q2 (0.3 s minimum-jerk rise at t = 1.2 s, i.e. more than 3 Tc* of advance
notice for the acausal filter, Sec. 4.1) on idp and on rolling_dp (r = 0.03 m), on both plants, with
the rolling controller (on idp, r = 0, it is the point-foot controller). Reference: the theoretical
response q_t = q_c / (1 + s/20) (4.21). Bound: RMS(q2 - q_t) < 2 % of the step (issue 3); the
measured value is ~0.05 %: what remains is the configuration dependence of Y1, Y2 and the soft
contact of the mjx plant.
"""

import jax
import jax.numpy as jnp
import pytest

import skippy_jax as sj
from skippy_jax.signals import commands
from skippy_jax.dp import control as controller
from skippy_jax.dp import model as mjcf
from skippy_jax.dp import plants as pl
from skippy_jax.dp import loop as ro

STEP = 0.05


@pytest.fixture(scope="module")
def cmd():
    c = commands.smooth_step(1e-3, amplitude=STEP, t_step=1.2, rise=0.3, duration=2.5)
    return tuple(map(jnp.asarray, (c.q, c.dq, c.ddq)))


@pytest.mark.parametrize("kind", ["ideal", "mjx"])
@pytest.mark.parametrize("name,over", [("idp", {}), ("rolling_dp", {"contact.radius": 0.03})])
def test_small_step_tracking(name, over, kind, cmd):
    p = sj.load(f"models/{name}.toml", **over)
    plant = pl.make_plant(p, kind)
    tree = mjcf.build_tree(p)
    pc, contact = controller.controller_params(p, "rolling")
    qc, dqc, ddqc = cmd
    tr = jax.jit(lambda p, pc: ro.closed_loop(plant, tree, p, pc, contact, qc, dqc, ddqc,
                                                options=ro.TORQUE))(p, pc)
    m = ro.metrics(tr)
    assert bool(m.balanced)
    assert float(m.rms_error) < 0.02 * STEP
    assert abs(float(tr.y[-1, 1]) - STEP) < 1e-3 * STEP + 1e-5


def test_unable_to_balance_is_a_clear_error():
    """Gv = 0 at r = 0.1055 m (Sec. 6.1.5): a ValueError naming the radius, not a NaN."""
    p = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.10553})
    with pytest.raises(ValueError, match="physically unable to balance"):
        controller.check_can_balance(mjcf.build_tree(p), p, "rolling")


def _rms(plant, tree, p, lam4, r, cmd):
    pp = p.set("control.lambda4", lam4).set("contact.radius", r)
    pc, contact = controller.controller_params(pp, "rolling")
    tr = ro.closed_loop(plant, tree, pp, pc, contact, *cmd, options=ro.TORQUE)
    return ro.metrics(tr).rms_error


def test_derivatives_of_tracking_error_match_finite_differences():
    """The derivatives of the RMS tracking error wrt lambda4 and the contact radius vs central FD.

    rolling_dp (r = 0.03 m), ideal plant, float64, a 0.3 rad smooth step (large enough that the
    configuration dependence of Y1, Y2 gives a non-trivial error) over 1.5 s. The radius enters the
    plant, the controller model, Tc* and the acausal filter. FD steps 1e-4 (relative); tolerance 1e-2
    relative (issue 3). Forward mode (``jax.jvp``, one compile for both directions: two
    parameters, where forward mode compiles in a fraction of reverse mode's time; ``skippy optimise
    --objective tracking`` also differentiates the loop in forward mode). Reverse mode is JAX's
    transpose of the same linearisation; its scan path through the DP plants is checked in
    test_plants. The jvp's primal output gives the FD values.
    """
    c = commands.smooth_step(1e-3, amplitude=0.3, t_step=0.9, rise=0.3, duration=1.5)
    cmd = tuple(map(jnp.asarray, (c.q, c.dq, c.ddq)))
    p = sj.load("models/rolling_dp.toml")
    plant = pl.make_plant(p, "ideal")
    tree = mjcf.build_tree(p)
    fwd = jax.jit(lambda x, dx: jax.jvp(lambda x: _rms(plant, tree, p, x[0], x[1], cmd), (x,), (dx,)))
    x0 = jnp.asarray([-20.0, 0.03])
    gl = fwd(x0, jnp.asarray([1.0, 0.0]))[1]
    gr = fwd(x0, jnp.asarray([0.0, 1.0]))[1]
    f = lambda x: fwd(x, jnp.zeros(2))[0]  # noqa: E731
    hl, hr = 1e-4 * 20, 1e-4 * 0.03
    fdl = (f(x0 + jnp.asarray([hl, 0.0])) - f(x0 - jnp.asarray([hl, 0.0]))) / (2 * hl)
    fdr = (f(x0 + jnp.asarray([0.0, hr])) - f(x0 - jnp.asarray([0.0, hr]))) / (2 * hr)
    assert abs(float(gl) - float(fdl)) <= 1e-2 * abs(float(fdl))
    assert abs(float(gr) - float(fdr)) <= 1e-2 * abs(float(fdr))


def test_solve_law_equals_the_3x3_lu_solve():
    """physics.balance.solve_law (the law's equations 4.22 / 6.27 in closed form: Cramer's rule on
    the two rows without tau, then tau from the third) against ``numpy.linalg.solve`` (LAPACK's
    pivoted LU) of the full 3x3 system A [tau, qdd_p, qdd_a] = b, on 200 random well-conditioned
    contact matrices. Tolerance 1e-12 relative: both are exact up to a few float64 round-offs of a
    system whose condition number stays below ~1e3 here (D bounded away from 0)."""
    import numpy as np

    from skippy_jax.physics.balance import solve_law

    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        HX = rng.uniform(-1, 1, (3, 3))
        HX = HX + HX.T
        if abs(HX[0, 1] * HX[1, 2] - HX[1, 1] * HX[0, 2]) < 0.2:
            continue
        CG, Lddd, g = rng.uniform(-1, 1, 3), rng.uniform(-5, 5), 9.81
        A = np.array([[0.0, HX[0, 1], HX[0, 2]], [0.0, HX[1, 1], HX[1, 2]], [-1.0, HX[2, 1], HX[2, 2]]])
        ref = np.linalg.solve(A, np.array([-Lddd / g - CG[0], -CG[1], -CG[2]]))
        got = np.array([float(v) for v in solve_law(jnp.asarray(HX), jnp.asarray(CG), Lddd, g)])
        worst = max(worst, np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
    assert worst < 1e-12, worst
