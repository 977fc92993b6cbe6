"""The two plants: energy conservation, MJX vs MuJoCo C, gradients vs finite differences, vmap.

Shapes are shared so each jitted function compiles once per plant (JAX compile time dominates on
2 CPU cores); horizons are short except where a test needs time (energy drift over 2 s).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.dp import plants as pl

N = 100  # steps (20 ms at 0.2 ms) for the gradient and vmap tests


@pytest.fixture(scope="module")
def p():
    return sj.load("models/rolling_dp.toml", **{"contact.radius": 0.03})


@pytest.fixture(scope="module")
def ideal(p):
    return pl.make_plant(p, "ideal")


@pytest.fixture(scope="module")
def mjxp(p):
    return pl.make_plant(p, "mjx")


def test_ideal_energy_conservation(p, ideal):
    """Passive ideal plant (no torque, no damping) conserves energy: drift < 1e-6 over 2 s.

    Rolling DP (r = 0.03 m) released at q1 = 0.1 rad, q2 = -0.2 rad falls over (there is no ground in
    the ideal plant) and swings through large angles; RK4 at 0.2 ms has a local error ~h^5, so the
    relative drift is expected many orders below the 1e-6 bound.
    """
    s0 = ideal.init(p, 0.1, -0.2)
    T = 10000
    run = jax.jit(lambda p, s: pl.open_loop_rollout(ideal, p, s, jnp.zeros(T), checkpoint=False))
    sT, (y, yd) = run(p, s0)
    states = pl.IdealState(y=y[::500], yd=yd[::500], t=jnp.zeros(y[::500].shape[0]))
    E = jax.jit(jax.vmap(lambda s: pl.dp_energy(ideal.model, p, s)))(states)
    E0 = pl.dp_energy(ideal.model, p, s0)
    assert float(jnp.max(jnp.abs(y[:, 0]))) > 1.0  # it really fell: large motion was integrated
    assert float(jnp.max(jnp.abs(E - E0)) / jnp.abs(E0)) < 1e-6


def test_mjx_matches_mujoco_c(p, mjxp):
    """MJX and MuJoCo C step the same MJCF (float64) to the same state: 1e-5 after 100 steps;
    the planar step (``sim.plant_step = "planar"``) equals MJX's to 1e-10.

    A torque sequence rocks the robot on its foot so contact forces and friction are exercised.
    Both run Newton with 1 iteration (the plant's gradient setting); differences are round-off in
    the solver's line search.
    """
    d0 = mjxp.init(p, 0.05, 0.0)
    u = 0.5 * jnp.sin(jnp.arange(N) * 0.05)
    dT, _ = jax.jit(lambda p, d, u: pl.open_loop_rollout(mjxp, p, d, u))(p, d0, u)
    m = mjxp.model.mj
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(d0.qpos)
    d.qvel[:] = np.asarray(d0.qvel)
    mujoco.mj_forward(m, d)
    for k in range(N):
        d.ctrl[0] = float(u[k])
        mujoco.mj_step(m, d)
    assert np.max(np.abs(np.asarray(dT.qpos) - d.qpos)) < 1e-5
    assert np.max(np.abs(np.asarray(dT.qvel) - d.qvel)) < 1e-5
    # the same rollout with sim.plant_step = "planar" (physics.mjx_planar.dp_step: MJX's rows and
    # solver, the tree's H and C in closed form) equals the MJX one to round-off: 1e-10 (float64,
    # measured ~1e-15 over 3000 steps of rocking and falling on a slope), so MuJoCo C too
    pp = p.set("sim.plant_step", "planar")
    dP, _ = jax.jit(lambda p, d, u: pl.open_loop_rollout(mjxp, p, d, u))(pp, d0, u)
    np.testing.assert_allclose(np.asarray(dP.qpos), np.asarray(dT.qpos), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(dP.qvel), np.asarray(dT.qvel), rtol=0, atol=1e-10)
    assert np.max(np.abs(np.asarray(dP.qpos) - d.qpos)) < 1e-5


def _metric(plant, p, r, u):
    """A smooth rollout metric: the final lean and joint angle after N steps from a lean."""
    pp = p.set("contact.radius", r)
    s0 = plant.init(pp, 0.05, 0.0)
    _, (y, yd) = pl.open_loop_rollout(plant, pp, s0, u)
    return y[-1, 0] + 0.3 * y[-1, 1] + 0.01 * jnp.sum(y[:, 0] ** 2)


@pytest.mark.parametrize("kind", ["ideal", "mjx"])
def test_gradients_match_finite_differences(kind, p, ideal, mjxp):
    """jax.grad of a rollout metric wrt the contact radius and the torque sequence vs central FD.

    float64, h = 1e-6 m (radius) and 1e-4 N m (torque): FD truncation ~h^2 and round-off ~1e-16/h
    are both far below the 1e-3 relative tolerance of the issue. On the mjx plant the foot stays in
    contact throughout (the metric is smooth; MJX's solver runs 1 iteration, a fixed scan).
    """
    plant = ideal if kind == "ideal" else mjxp
    r0 = jnp.asarray(0.03)
    u = 0.3 * jnp.cos(jnp.arange(N) * 0.1)
    # one compile: value_and_grad's value serves the central differences
    vg = jax.jit(jax.value_and_grad(lambda r, u: _metric(plant, p, r, u), argnums=(0, 1)))
    f = lambda r, u: vg(r, u)[0]  # noqa: E731
    gr, gu = vg(r0, u)[1]
    h = 1e-6
    fd_r = (f(r0 + h, u) - f(r0 - h, u)) / (2 * h)
    assert abs(float(gr) - float(fd_r)) <= 1e-3 * abs(float(fd_r))
    for k in (0, N // 2, N - 5):
        e = jnp.zeros(N).at[k].set(1e-4)
        fd_u = (f(r0, u + e) - f(r0, u - e)) / 2e-4
        assert abs(float(gu[k]) - float(fd_u)) <= 1e-3 * abs(float(fd_u)) + 1e-12


@pytest.mark.parametrize("kind", ["ideal", "mjx"])
def test_vmap_over_64_radii_equals_single_calls(kind, p, ideal, mjxp):
    """jax.vmap over 64 radii gives the same numbers as 64 single jitted calls (1e-12 relative:
    the same operations in float64, batched or not)."""
    plant = ideal if kind == "ideal" else mjxp
    radii = jnp.linspace(0.0, 0.1, 64)
    u = 0.3 * jnp.cos(jnp.arange(20) * 0.1)
    f = jax.jit(lambda r: _metric(plant, p, r, u))
    batched = jax.jit(jax.vmap(lambda r: _metric(plant, p, r, u)))(radii)
    singles = jnp.stack([f(r) for r in radii])
    np.testing.assert_allclose(np.asarray(batched), np.asarray(singles), rtol=1e-12, atol=1e-14)


def test_one_solver_iteration_accuracy(p):
    """What opt.iterations = 1 (the gradient path) costs: vs a converged solve (50 iterations).

    Over 0.2 s of rocking on the foot, q1 and q2 differ by less than 1e-4 rad; the bound is the
    measured cost (about 1e-6 rad here) with margin. Printed for the record.
    """
    u = 0.5 * jnp.sin(jnp.arange(1000) * 0.02)
    outs = []
    for it in (1, 50):
        plant = pl.make_plant(p, "mjx", iterations=it)
        d0 = plant.init(p, 0.05, 0.0)
        _, (y, _) = jax.jit(lambda p, d: pl.open_loop_rollout(plant, p, d, u, checkpoint=False))(p, d0)
        outs.append(np.asarray(y))
    diff = np.max(np.abs(outs[0] - outs[1]))
    print(f"max |y(iterations=1) - y(iterations=50)| over 0.2 s = {diff:.3e} rad")
    assert diff < 1e-4


def test_ideal_and_mjx_agree_on_passive_rocking(p, ideal, mjxp):
    """The two plants check each other: same initial lean, zero torque, 40 ms: |dq| < 2e-3 rad.

    The mjx plant's contact is soft (5 ms time constant) and its integrator Euler, the ideal plant
    rolls exactly; the bound covers that modelling difference (measured ~1e-4 rad).
    """
    T = 200
    s0 = ideal.init(p, 0.05, 0.0)
    d0 = mjxp.init(p, 0.05, 0.0)
    _, (y1, _) = jax.jit(lambda p, s: pl.open_loop_rollout(ideal, p, s, jnp.zeros(T)))(p, s0)
    _, (y2, _) = jax.jit(lambda p, d: pl.open_loop_rollout(mjxp, p, d, jnp.zeros(T)))(p, d0)
    assert float(jnp.max(jnp.abs(y1 - y2))) < 2e-3


def test_closed_form_H_C_equal_mjx_reduced():
    """The ideal plant's closed-form H_G, C_G (``dp_reduced_H_C``) against MJX's ``qM`` and
    ``qfrc_bias`` of the controller tree reduced by the explicit constraints, G^T H G and G^T C
    (an independent computation: MJX's CRB and RNE on the MJCF). Random states over large angles
    and rates (|q| <= 2 rad, |qd| <= 5 rad/s), on rolling_dp off its nominal (r = 0.07 m, slope
    0.1 rad: the tree is built at the file's values and the design enters traced, as in a sweep)
    and on idp (point-foot keys), with an armature on every reduced dof; the accelerations too.
    float64: equal to round-off, 1e-12 relative (measured ~5e-16)."""
    from skippy_jax.dp import dynamics as dyn
    from skippy_jax.dp.model import apply_params, build_tree, dp_geometry

    rng = np.random.default_rng(3)
    y = jnp.asarray(rng.uniform(-2.0, 2.0, (16, 2)))
    yd = jnp.asarray(rng.uniform(-5.0, 5.0, (16, 2)))
    for name, kw in (("rolling_dp", {"contact.radius": 0.07, "contact.slope": 0.1}), ("idp", {})):
        p0 = sj.load(f"models/{name}.toml")
        tree = build_tree(p0)
        p = sj.load(f"models/{name}.toml", **kw)

        def both(p, y, yd, tree=tree):
            mx = apply_params(tree, p)
            mx = mx.replace(dof_armature=mx.dof_armature + jnp.array([0.0, 0.3, 2e-3, 1.5e-4]))
            r = dp_geometry(p).r
            q, qd = dyn.dp_full_q(r, y, yd)
            H, C, _ = dyn.tree_H_C(mx, q, qd)
            G = dyn.dp_G(r)[:, 1:]
            Hc, Cc = pl.dp_reduced_H_C(p, y, yd, mx.dof_armature)
            a = pl.dp_ideal_accel(tree, p, y, yd, 0.3, mx=mx)
            a_ref = pl.dp_ideal_accel_mjx(tree, p, y, yd, 0.3, mx=mx)
            return G.T @ H @ G, G.T @ C, Hc, Cc, a, a_ref

        Hm, Cm, Hc, Cc, a, a_ref = (np.asarray(x) for x in jax.jit(jax.vmap(both, (None, 0, 0)))(p, y, yd))
        for got, ref in ((Hc, Hm), (Cc, Cm), (a, a_ref)):
            assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref)), (name, got - ref)


def test_planar_step_refuses_models_it_does_not_model():
    """physics.mjx_planar.check_dp_model: Skippy's plant MJCF (equality constraints, a joint
    limit) is refused with a ValueError that names ``sim.plant_step`` and what is missing, before
    anything is traced; the double pendulums' plants pass."""
    from skippy_jax.physics import mjx_planar
    from skippy_jax.skippy import plant as SP

    sk = SP.build_skippy_plant(sj.load("models/skippy2d.toml"))
    with pytest.raises(ValueError, match=r"sim.plant_step = 'planar' cannot step this model: .*no equality constraints, joint limits"):
        mjx_planar.check_dp_model(sk.mj, sk.ground, sk.toe)
    for name in ("rolling_dp", "rwp"):
        m = pl.make_plant(sj.load(f"models/{name}.toml"), "mjx").model
        mjx_planar.check_dp_model(m.mj, m.ground_id, None if m.pinned else m.foot_id)
