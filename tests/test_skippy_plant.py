"""Tests of skippy_jax.skippy.plant: Skippy 2D as an MJX plant (contact, loops, springs, motor).

What each test compares against:

* MuJoCo C stepping the same MJCF (the spring forces recomputed here with MuJoCo C's own point
  Jacobians, not MJX's);
* ``hopper_gq`` (the thesis's kinematics) for the loop closures, and a Gauss-Newton solve of the
  plant's own equality constraints started away from it;
* the ankle spring's energy (finite differences) for its generalized force;
* MuJoCo C's gravity forces for the static equilibrium, and the compiled model for the traced
  design fields.

Compile time dominates (2 CPU cores): one jitted rollout per plant with a traced number of steps
serves every stepping test of that plant.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import skippy_jax
from skippy_jax.skippy import kinematics as K
from skippy_jax.physics import motor as M
from skippy_jax.skippy import plant as SP
from skippy_jax.skippy import planar as PS
from skippy_jax.physics import springs as S
from skippy_jax._compat import mjx

Q10 = 0.048  # m: the thesis's balancing nut position (Sec. 7.4)
T_HOLD = 2500  # steps: 0.5 s at 0.2 ms


def _load(main=False):
    return skippy_jax.load("models/skippy2d.toml", **{"springs.main_enabled": main})


@pytest.fixture(scope="module")
def p():
    return _load()


@pytest.fixture(scope="module")
def plant(p):
    return SP.build_skippy_plant(p)


def _rollout(plant):
    """Jitted n-step rollout at constant voltage; n is traced (one compile for any n). Returns the
    final data, the largest loop residuals (2,) (m) and the largest qpos (nq,) seen."""

    def run(p, d, V, n):
        def body(_, c):
            d, r, qmax = c
            d = SP.skippy_step(plant, p, d, V)
            return d, jnp.maximum(r, SP.loop_residual(plant, d)), jnp.maximum(qmax, d.qpos)

        return jax.lax.fori_loop(0, n, body, (d, jnp.zeros(2, d.qpos.dtype), d.qpos))

    run = jax.jit(run)
    # one signature for every call (a Python float is weakly typed and would compile again)
    return lambda p, d, V, n: run(p, d, jnp.asarray(V, d.qpos.dtype), jnp.asarray(n))


@pytest.fixture(scope="module")
def rollout(plant):
    return _rollout(plant)


@pytest.fixture(scope="module")
def d_hold(plant, p):
    return SP.skippy_init(plant, p, Q10)


# --------------------------------------------------------------------------------------------
# MuJoCo C, MJX
# --------------------------------------------------------------------------------------------


def _c_spring_forces(mj, p, d):
    """The ankle (and main) spring forces with MuJoCo C's kinematics and mj_jac: an independent
    implementation of SP.passive_forces (same spring law, skippy_jax.physics.springs)."""
    mujoco.mj_kinematics(mj, d)
    mujoco.mj_comPos(mj, d)
    s8, s9 = (mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("P8", "P9"))
    jac = []
    for s in (s8, s9):
        jp = np.zeros((3, mj.nv))
        mujoco.mj_jacSite(mj, d, jp, None, s)
        jac.append(jp)
    delta = d.site_xpos[s8] - d.site_xpos[s9]
    L = np.linalg.norm(delta)
    w = (jac[0] - jac[1]).T @ (delta / L)
    qfrc = float(S.force(SP.ankle_spring(p), L, w @ d.qvel)) * w
    if p.springs.main_enabled:
        j = mj.jnt_dofadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, "qs")]
        ms = SP.main_spring(p)
        qfrc[j] += float(S.force(ms, ms.L_R + d.qpos[j], d.qvel[j]))
    return qfrc


def _c_step(mj, p, d0, V):
    """One MuJoCo C step from the state of ``d0`` (qpos, qvel, the warm start) at ``V`` volts,
    the spring forces computed by MuJoCo C (:func:`_c_spring_forces`)."""
    c = mujoco.MjData(mj)
    c.qpos[:], c.qvel[:] = np.asarray(d0.qpos), np.asarray(d0.qvel)
    c.qacc_warmstart[:] = np.asarray(d0.qacc_warmstart)
    c.ctrl[0] = V
    c.qfrc_applied[:] = _c_spring_forces(mj, p, c)
    mujoco.mj_step(mj, c)
    return c


def test_mjcf_loads_and_one_mjx_step_equals_mujoco_c(plant, p, d_hold, rollout):
    """The MJCF compiles in MuJoCo C and MJX; from a moving state (20 steps at 8 V from rest, so
    the motor's back-EMF, the ankle hysteresis and the contact all act), one MJX step equals one
    MuJoCo C step with the spring forces computed by MuJoCo C: 1e-6 in qpos and qvel (float64,
    measured ~1e-12: the same solver iteration, warm-started identically, and the same spring
    forces, so this also checks MJX's point Jacobians in passive_forces against mj_jacSite, and
    the connects' Jdot qvel term skippy_step adds to match MuJoCo C 4)."""
    mj = plant.mj
    assert (mj.nq, mj.nv, mj.neq, mj.nu) == (9, 9, 2, 1)
    assert isinstance(plant.mx, mjx.Model)
    d0, _, _ = rollout(p, d_hold, 8.0, 20)
    d1, _, _ = rollout(p, d0, 8.0, 1)
    c = _c_step(mj, p, d0, 8.0)
    assert np.max(np.abs(np.asarray(d0.qvel))) > 1e-3  # it really moves
    np.testing.assert_allclose(np.asarray(d1.qpos), c.qpos, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d1.qvel), c.qvel, rtol=0, atol=1e-6)


def test_plant_model_reproduces_the_compiled_model(plant, p):
    """plant_model (the traced path for design parameters) writes exactly the compiled model's
    values back with the file's parameters: every field it sets, to 1e-12 (the MJCF numbers are
    printed with repr, so the only difference is the compiler's own arithmetic)."""
    mx = SP.plant_model(plant, p)
    for f in ("body_pos", "body_quat", "body_ipos", "body_mass", "body_inertia", "site_pos",
              "jnt_range", "geom_size", "geom_rbound", "geom_friction", "geom_solref", "geom_quat",
              "dof_armature", "actuator_gear", "actuator_gainprm", "actuator_biasprm",
              "actuator_ctrlrange", "actuator_forcerange"):
        a, b = np.asarray(getattr(mx, f)), np.asarray(getattr(plant.mx, f))
        if f == "geom_rbound":  # only the toe's is written (visual capsules do not collide)
            a, b = a[plant.toe], b[plant.toe]
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=f)


def test_motor_actuator_numbers(plant, p):
    """The main motor as MuJoCo actuator: gear 2 pi/lead = 1570.8 rad/m, gainprm eta kt/R,
    biasprm[2] = -eta kt^2/R, ctrlrange +-battery, and the rotor's inertia reflected through the
    screw as dof_armature = J (2 pi/lead)^2 = 17.96 kg, the same number as motor.py's DCX32L
    (1e-12 relative: the same arithmetic on the same inputs)."""
    mj, m = plant.mj, p.motor
    G = 2 * np.pi / float(m.lead)
    np.testing.assert_allclose(mj.actuator_gear[0, 0], G, rtol=1e-12)
    np.testing.assert_allclose(mj.actuator_gainprm[0, 0], float(m.efficiency * m.kt / m.R), rtol=1e-12)
    np.testing.assert_allclose(mj.actuator_biasprm[0, 2], -float(m.efficiency * m.kt**2 / m.R), rtol=1e-12)
    np.testing.assert_allclose(mj.actuator_ctrlrange[0], [-24.0, 24.0])
    arm = mj.dof_armature[plant.dof["q10"]]
    np.testing.assert_allclose(arm, float(m.rotor_inertia) * G**2, rtol=1e-12)
    np.testing.assert_allclose(arm, float(M.reflected_inertia(M.dcx32l_ballscrew())), rtol=1e-6)
    assert 17.9 < arm < 18.0


# --------------------------------------------------------------------------------------------
# Kinematics against hopper_gq
# --------------------------------------------------------------------------------------------


def _eq_rows(mj, d):
    return np.nonzero(d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)[0]


def test_loops_close_at_hopper_gq_and_solve_back_to_it(plant, p):
    """For 10 q10 values over the valid range with random lean and ankle (5 mm inside the lower
    end, where the 4-bar's two assembly modes meet and a perturbed start may land on the other;
    1 mm inside the upper end):
    (a) with every joint from hopper_gq the plant's equality rows (both connects) have
    |efc_pos| < 1e-6 m (measured ~1e-16: the geometry is the same); (b) starting q6..q9 0.05 rad
    away and solving the plant's own equality constraints by Gauss-Newton on its efc_J (MuJoCo C)
    returns q6..q9 equal to hopper_gq's to 1e-4 rad (measured ~1e-13)."""
    mj = plant.mj
    d = mujoco.MjData(mj)
    lo, hi = (float(x) for x in K.q10_valid_range(p.kine))
    rng = np.random.default_rng(1)
    dep = [plant.dof[n] for n in ("q6", "q7", "q8", "q9")]
    r = float(SP._design(p).r)
    worst_pos, worst_q = 0.0, 0.0
    for q10 in np.linspace(lo + 5e-3, hi - 1e-3, 10):
        q = np.zeros(10)
        q[3], q[4], q[9] = rng.uniform(-0.8, 0.2), rng.uniform(-0.3, 0.3), q10
        qn = np.asarray(K.hopper_gq(jnp.asarray(q), jnp.zeros(10), p.kine, r)[0])
        qpos = np.asarray(SP.plant_qpos(plant, p, jnp.asarray(qn)))
        d.qpos[:] = qpos
        mujoco.mj_forward(mj, d)
        rows = _eq_rows(mj, d)
        assert rows.size == 6  # two connects, 3 rows each (the y rows are identically 0)
        worst_pos = max(worst_pos, np.abs(d.efc_pos[rows]).max())
        # (b) Gauss-Newton on the plant's constraints from a perturbed start
        d.qpos[:] = qpos
        d.qpos[dep] += 0.05 * rng.choice([-1.0, 1.0], 4)
        for _ in range(30):
            mujoco.mj_forward(mj, d)
            rows = _eq_rows(mj, d)
            J = d.efc_J.reshape(d.nefc, mj.nv)[rows][:, dep]
            step, *_ = np.linalg.lstsq(J, -d.efc_pos[rows], rcond=None)
            d.qpos[dep] += step
        worst_q = max(worst_q, np.abs(d.qpos[dep] - qpos[dep]).max())
    print(f"loop closure at hopper_gq: max |efc_pos| = {worst_pos:.2e} m; "
          f"solved back: max |dq6..9| = {worst_q:.2e} rad")
    assert worst_pos < 1e-6
    assert worst_q < 1e-4


def test_planar_frames_match_mujoco(plant, p):
    """planar_frames (the plain-JAX kinematics static_equilibrium uses) against MuJoCo C's xpos
    and body angles at a random configuration: 1e-12 (same transforms, float64)."""
    mj = plant.mj
    d = mujoco.MjData(mj)
    d.qpos[:] = np.random.default_rng(3).uniform(-0.5, 0.5, mj.nq)
    mujoco.mj_kinematics(mj, d)
    o, th = (np.asarray(x) for x in SP.planar_frames(plant, p, jnp.asarray(d.qpos)))
    np.testing.assert_allclose(o, d.xpos[1:, [0, 2]], atol=1e-12)
    ang = np.arctan2(-d.xmat[1:, 2], d.xmat[1:, 0])  # CCW angle about -y from R[:, 0] = (c, 0, s)
    np.testing.assert_allclose(np.angle(np.exp(1j * (th - ang))), 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Static equilibrium, passive hold
# --------------------------------------------------------------------------------------------


def test_static_equilibrium_against_mujoco_c_forces(plant, p, d_hold):
    """skippy_init's configuration is a static equilibrium by MuJoCo C's own forces: with the
    loops' explicit constraint matrix Gp (hopper_gq's G, rolling on the toe), Gp^T (Q_spring -
    qfrc_bias) vanishes for the lean and the ankle (< 1e-6 N m: the energy-based Newton solve
    converges to ~1e-12, MuJoCo's RNE is exact) and its q10 entry is minus the motor force that
    skippy_init's holding voltage supplies (1e-6 relative). The CoM is above the contact point
    (1e-9 m) and the toe touches the plane."""
    mj = plant.mj
    qpos = np.asarray(d_hold.qpos)
    c = mujoco.MjData(mj)
    c.qpos[:] = qpos
    mujoco.mj_forward(mj, c)
    Q = _c_spring_forces(mj, p, c) - c.qfrc_bias
    q = np.asarray(SP.thesis_q(plant, p, jnp.asarray(qpos)))
    r = float(SP._design(p).r)
    G = np.asarray(K.hopper_gq(jnp.asarray(q), jnp.zeros(10), p.kine, r)[2])
    Gp = np.zeros((mj.nv, 3))
    Gp[0, 0], Gp[2, 0], Gp[3, 1] = -r, 1.0, 1.0  # rolling: x = -r q4
    Gp[4:8, 2], Gp[8, 2] = G[5:9, 4], 1.0
    gf = Gp.T @ Q
    eq = SP.static_equilibrium(plant, p, Q10)
    assert abs(gf[0]) < 1e-6 and abs(gf[1]) < 1e-6
    np.testing.assert_allclose(-gf[2], float(eq.force), rtol=1e-6)
    mc = SP.motor_constants(p)
    np.testing.assert_allclose(float(d_hold.ctrl[0]) * float(mc.gear * mc.gain), -gf[2], rtol=1e-9)
    assert abs(c.subtree_com[0][0] - qpos[0]) < 1e-9  # flat ground: contact point below the centre
    assert abs(qpos[1] - r) < 1e-15
    print(f"equilibrium at q10 = {Q10} m: q4 = {q[3]:.4f} rad, q5 = {q[4]:.4f} rad, nut force "
          f"{float(eq.force):.1f} N, holding voltage {float(eq.voltage):.3f} V")


def test_static_equilibrium_agrees_with_balanced_q_and_slope(plant, p, d_hold):
    """The controller tree's balanced_q (same toe radius, the equilibrium's ankle angle) gives the
    same lean to 5e-4 rad: the two models differ only by the plant's 1 g follower, rocker and nut
    (AUX_MASS; measured 1e-4 rad). On a slope of -0.2 rad (the same compiled plant: the slope is
    a traced parameter) the equilibrium puts the CoM above the contact point (1e-9 m) with the
    toe sphere touching the inclined plane (1e-12 m)."""
    from skippy_jax.skippy import model as SM

    r = float(SP._design(p).r)
    q = np.asarray(SP.thesis_q(plant, p, d_hold.qpos))
    pr = p.set("contact.radius", r)
    mxt = mjx.put_model(SM.skippy_tree_model(pr))
    qb = np.asarray(jax.jit(SM.balanced_q)(mxt, pr.kine, Q10, q[4], r))
    assert abs(qb[3] - q[3]) < 5e-4
    np.testing.assert_allclose(qb[5:9], q[5:9], atol=1e-12)  # the same hopper_gq joints
    a = -0.2
    ps = p.set("contact.slope", a)
    eq = SP.static_equilibrium(plant, ps, Q10)
    c = mujoco.MjData(plant.mj)
    c.qpos[:] = np.asarray(eq.qpos)
    mujoco.mj_forward(plant.mj, c)
    centre = c.qpos[:2]
    n = np.array([-np.sin(a), np.cos(a)])
    contact = centre - r * n
    assert abs(centre @ n - r) < 1e-12  # the plane passes through the origin
    assert abs(c.subtree_com[0][0] - contact[0]) < 1e-9


def test_loop_residual_over_half_a_second_holding(plant, p, d_hold, rollout):
    """0.5 s of passive simulation from the static equilibrium, the motor at its holding voltage,
    the foot on the ground: the loop-closure residual (both loops) stays below 1e-4 m (measured
    ~1e-6 m: stiff connects, solref 0.4 ms, solimp 0.9999); the state stays finite, the toe on the
    ground, the nut within 1 mm of where it started (the screw holds)."""
    dT, res, _ = rollout(p, d_hold, d_hold.ctrl[0], T_HOLD)
    res = np.asarray(res)
    print(f"max loop residual over 0.5 s: 4-bar {res[0]:.2e} m, screw {res[1]:.2e} m")
    assert np.all(np.isfinite(np.asarray(dT.qpos)))
    assert res.max() < 1e-4
    r = float(SP._design(p).r)
    assert abs(float(dT.qpos[1]) - r) < 1e-3  # still on the ground (contact compression only)
    assert abs(float(dT.qpos[8] - d_hold.qpos[8])) < 1e-3
    assert float(dT.time) == pytest.approx(T_HOLD * float(p.sim.dt))


def test_full_voltage_drives_the_leg_into_the_stretch_stop(plant, p, d_hold, rollout):
    """24 V from the balanced start: the nut runs out, the leg stretches until the 4-bar's stop
    (q7 = pi/2 - bar4_Bmin, i.e. q10 = q10_stretch) holds it: q7 never passes the stop by more than
    2e-3 rad (measured 5e-4 rad at impact: the stop is a constraint with solref 0.4 ms), the nut
    stops within 1 mm of q10_stretch, and the loops stay closed to 1e-3 m through the impact
    (measured 2.3e-4 m); the robot leaves the ground (a crude hop, z rises > 5 cm)."""
    _, res, qmax = rollout(p, d_hold, 24.0, 1400)
    qmax, res = np.asarray(qmax), np.asarray(res)
    q7_stop = float(np.pi / 2 - p.kine.bar4_Bmin)
    assert q7_stop - 1e-3 < qmax[plant.qpos["q7"]] < q7_stop + 2e-3
    assert abs(qmax[plant.qpos["q10"]] - float(K.q10_stretch(p.kine))) < 1e-3
    assert res.max() < 1e-3
    assert qmax[plant.qpos["z"]] > 0.05
    print(f"24 V: q7 overshoot {qmax[plant.qpos['q7']] - q7_stop:.1e} rad, max loop residual "
          f"{res.max():.1e} m, max toe height {qmax[plant.qpos['z']]:.3f} m")


# --------------------------------------------------------------------------------------------
# Ankle spring
# --------------------------------------------------------------------------------------------


def test_ankle_force_is_minus_energy_gradient(plant, p, d_hold):
    """passive_forces (MJX point Jacobians) at 7 ankle angles, at rest, against -dE/dq5 by central
    differences of the spring energy, E = springs.energy(ankle, |P8 - P9|) with P8, P9 from
    MuJoCo C: 1e-6 relative (h = 1e-5 rad: truncation ~1e-10, round-off ~1e-11 relative). Every
    other entry is zero to 1e-9 N (P8 and P9 move relative to each other only through q5)."""
    mj = plant.mj
    mx = SP.plant_model(plant, p)
    j5 = plant.dof["q5"]

    @jax.jit
    @jax.vmap
    def qfrc(qpos):
        d = SP._positions(mx, mjx.make_data(mx).replace(qpos=qpos))
        return SP.passive_forces(plant, p, d)

    s8, s9 = (mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("P8", "P9"))
    c = mujoco.MjData(mj)
    spring = SP.ankle_spring(p)

    def energy(qpos):
        c.qpos[:] = qpos
        mujoco.mj_kinematics(mj, c)
        return float(S.energy(spring, np.linalg.norm(c.site_xpos[s8] - c.site_xpos[s9])))

    base = np.asarray(d_hold.qpos)
    q5s = np.linspace(-0.1, 0.35, 7)
    Q = np.stack([base] * 7)
    Q[:, j5] = q5s
    F = np.asarray(qfrc(jnp.asarray(Q)))
    h = 1e-5
    for k, qp in enumerate(Q):
        e = np.zeros(mj.nq)
        e[j5] = h
        fd = -(energy(qp + e) - energy(qp - e)) / (2 * h)
        assert abs(F[k, j5] - fd) <= 1e-6 * abs(fd), (q5s[k], F[k, j5], fd)
        others = np.delete(F[k], j5)
        assert np.abs(others).max() < 1e-9
    assert F[:, j5].max() > 10.0  # the spring really loads the ankle over this range (N m)


# --------------------------------------------------------------------------------------------
# Main springs
# --------------------------------------------------------------------------------------------


def test_main_springs_plant_loads_and_steps():
    """springs.main_enabled = true: the push-rod slide qs and the main-spring force law (4 in
    parallel) join the model; it compiles in MuJoCo C and MJX, starts in static equilibrium with
    the springs compressed by the linkage's load (qs < 0, thesis q10 = plant q10 + qs = 0.048 m)
    and holds 0.1 s with the loop residual below 1e-4 m and qs within 0.2 mm of its start."""
    p = _load(main=True)
    plant = SP.build_skippy_plant(p)
    assert plant.main_springs and plant.mj.nv == 10
    d0 = SP.skippy_init(plant, p, Q10)
    qs0 = float(d0.qpos[plant.qpos["qs"]])
    q = np.asarray(SP.thesis_q(plant, p, d0.qpos))
    assert qs0 < -1e-3 and abs(q[9] - Q10) < 1e-12
    dT, res, _ = _rollout(plant)(p, d0, d0.ctrl[0], 500)
    assert np.all(np.isfinite(np.asarray(dT.qpos)))
    assert float(np.max(res)) < 1e-4
    assert abs(float(dT.qpos[plant.qpos["qs"]]) - qs0) < 2e-4
    print(f"main springs: static compression qs = {qs0 * 1e3:.3f} mm, "
          f"max loop residual over 0.1 s {float(np.max(res)):.2e} m")
    # the planar step (skippy.planar) on the main-springs plant: 0.28 s at 24 V (the push rod
    # slides, the springs compress, the robot leaves the ground at ~0.23 s) equals the MJX step to
    # 1e-9 m and 1e-6 m/s (the same algorithm in another operation order; measured ~1e-14 m)
    planar = _rollout(SP.build_skippy_plant(p, step="planar"))
    dm, rm, qm = _rollout(plant)(p, d0, 24.0, 1400)
    dp_, rp, qp_ = planar(p, d0, 24.0, 1400)
    assert float(dm.qpos[plant.qpos["z"]]) > float(d0.qpos[plant.qpos["z"]]) + 0.02  # in flight
    np.testing.assert_allclose(np.asarray(dp_.qpos), np.asarray(dm.qpos), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(dp_.qvel), np.asarray(dm.qvel), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rp), np.asarray(rm), rtol=0, atol=1e-9)
    print(f"main springs, planar against MJX after 1400 steps at 24 V: "
          f"{np.max(np.abs(np.asarray(dp_.qpos - dm.qpos))):.1e} m, {np.max(np.abs(np.asarray(dp_.qvel - dm.qvel))):.1e} m/s")


# --------------------------------------------------------------------------------------------
# The planar step (build_skippy_plant(p, step="planar")): the same model in closed planar form
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def planar_rollout(p):
    return _rollout(SP.build_skippy_plant(p, step="planar"))


def test_planar_step_equals_the_mjx_step_through_a_hop(plant, p, d_hold, rollout, planar_rollout):
    """skippy.planar's step against skippy_step (mjx.step) on the same plant, through a crude
    open-loop hop: 24 V for 0.12 s (the nut runs out, the toe leaves the ground at ~0.22 s: the
    contact rows switch off), then 0 V (the shorted motor) for 0.52 s (the flight, the touchdown's
    impact at ~0.59 s, the landing: contact rows on again); and, apart, 24 V for 0.28 s from the
    start (the 4-bar slams into its stretch stop: the q7 limit row). Both compute MJX's algorithm
    (the same constraint rows, warm start, Newton iteration and line search) in float64 with
    different kinematics code (3-D quaternion chains and MJX's Jacobians against planar closed
    form, Jacobians and J-dot qd included), so they agree to round-off, amplified by the impacts:
    tolerance 1e-9 m in qpos, 1e-6 m/s in qvel (measured ~1e-14 m and ~1e-11 m/s). The loop
    residuals, the largest qpos seen and the motor force agree as well."""
    z = plant.qpos["z"]
    r = float(SP._design(p).r)
    runs = []
    for roll in (rollout, planar_rollout):
        a = roll(p, d_hold, 24.0, 600)
        b = roll(p, a[0], 0.0, 2600)
        c = roll(p, d_hold, 24.0, 1400)
        runs.append((a, b, c))
    (am, bm, cm), _ = runs
    assert float(bm[2][z]) > r + 0.05 and float(bm[0].qpos[z]) < r + 1e-3  # flew, and landed
    q7_stop = float(np.pi / 2 - p.kine.bar4_Bmin)
    assert float(cm[2][plant.qpos["q7"]]) > q7_stop - 1e-3  # on the stretch stop
    for (dm, rm, qm), (dp_, rp, qp_) in zip(*runs):
        np.testing.assert_allclose(np.asarray(dp_.qpos), np.asarray(dm.qpos), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(dp_.qvel), np.asarray(dm.qvel), rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(qp_), np.asarray(qm), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(rp), np.asarray(rm), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(dp_.actuator_force), np.asarray(dm.actuator_force), rtol=1e-6, atol=1e-6)
        print(f"planar against MJX: {np.max(np.abs(np.asarray(dp_.qpos - dm.qpos))):.1e} m, "
              f"{np.max(np.abs(np.asarray(dp_.qvel - dm.qvel))):.1e} m/s")


def test_planar_linesearch_unrolled_equals_reduce(p, d_hold, planar_rollout):
    """The solver's line search with its rows' quadratic summed one row at a time
    (``physics.mjx_planar.LINESEARCH = "unrolled"``, the GPU's form) against one reduction per
    point (MJX's form, the CPU's), through the same open-loop hop as above (the push, the flight,
    the touchdown, the landing) and the 4-bar's stretch stop: the same terms summed in another
    order, so round-off amplified by the impacts, tolerance 1e-9 m and 1e-6 m/s as against MJX
    (measured ~1e-15 m). The two forms trace to different programs (fewer reductions unrolled)."""
    from skippy_jax.physics import mjx_planar as MP

    pl = SP.build_skippy_plant(p, step="planar")

    @jax.jit
    def run(p, d, V, n):  # _rollout's loop on planar_step itself: skippy_step's jit would reuse its "reduce" trace
        def body(_, c):
            d, r, qmax = c
            d = PS.planar_step(pl, p, d, V)
            return d, jnp.maximum(r, SP.loop_residual(pl, d)), jnp.maximum(qmax, d.qpos)

        return jax.lax.fori_loop(0, n, body, (d, jnp.zeros(2, d.qpos.dtype), d.qpos))

    unrolled = lambda p, d, V, n: run(p, d, jnp.asarray(V, d.qpos.dtype), jnp.asarray(n))  # noqa: E731
    old = MP.LINESEARCH
    try:
        MP.LINESEARCH = "unrolled"
        a = unrolled(p, d_hold, 24.0, 600)
        runs_u = (a, unrolled(p, a[0], 0.0, 2600), unrolled(p, d_hold, 24.0, 1400))
    finally:
        MP.LINESEARCH = old
    a = planar_rollout(p, d_hold, 24.0, 600)
    runs_r = (a, planar_rollout(p, a[0], 0.0, 2600), planar_rollout(p, d_hold, 24.0, 1400))
    for (du, ru, qu), (dr, rr, qr) in zip(runs_u, runs_r):
        np.testing.assert_allclose(np.asarray(du.qpos), np.asarray(dr.qpos), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(du.qvel), np.asarray(dr.qvel), rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(qu), np.asarray(qr), rtol=0, atol=1e-9)
        print(f"line search unrolled against reduce: {np.max(np.abs(np.asarray(du.qpos - dr.qpos))):.1e} m")
    d1 = runs_r[0][0]
    MP.LINESEARCH = "unrolled"
    try:
        j_u = str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d1))
    finally:
        MP.LINESEARCH = old
    j_r = str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d1))
    assert j_u.count("reduce_sum") < j_r.count("reduce_sum")
    with pytest.raises(ValueError, match="LINESEARCH = 'fast'"):
        MP.LINESEARCH = "fast"
        try:
            MP.solve(None, *([None] * 4), np.zeros(1, bool), None, None, None)
        finally:
            MP.LINESEARCH = old


def test_planar_linesearch_loop_equals_written_out(p, d_hold, planar_rollout):
    """``physics.mjx_planar.LINESEARCH_LOOP = True`` (the line search's 8 iterations as one
    ``fori_loop`` copy, the GPU's form for the batched programs) against the written-out
    iterations (the CPU's, and the GPU's for one trajectory), through the
    600-step push of the test above: the same operations and gates in the same order, so equal to
    round-off (tolerances 1e-12 m, 1e-9 m/s; seen 0). The loop form's program holds one more scan
    (a fori_loop of static length) than the written-out one."""
    from skippy_jax.physics import mjx_planar as MP

    pl = SP.build_skippy_plant(p, step="planar")

    @jax.jit
    def run(p, d, V):  # planar_step itself in a fresh jit: skippy_step's jit keeps its first trace
        return jax.lax.fori_loop(0, 600, lambda _, d: PS.planar_step(pl, p, d, V), d)

    old = MP.LINESEARCH_LOOP
    try:
        MP.LINESEARCH_LOOP = True
        d_loop = run(p, d_hold, jnp.asarray(24.0, d_hold.qpos.dtype))
        j_loop = str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d_hold))
    finally:
        MP.LINESEARCH_LOOP = old
    d_ref = planar_rollout(p, d_hold, 24.0, 600)[0]
    j_ref = str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d_hold))
    np.testing.assert_allclose(np.asarray(d_loop.qpos), np.asarray(d_ref.qpos), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d_loop.qvel), np.asarray(d_ref.qvel), rtol=0, atol=1e-9)
    assert j_loop.count("scan[") > j_ref.count("scan[")  # a fori_loop of static length traces to a scan


def test_planar_step_forms_follow_the_target_platform(p, d_hold, monkeypatch):
    """The planar step's GPU forms (the Cholesky barriers, the unrolled line search) are chosen
    while tracing by ``physics.mjx_planar.target_platform``: with the default backend a GPU (faked
    here: only the traced program is inspected, nothing runs) the jaxpr holds the barriers and
    fewer reductions; inside ``jax.default_device(cpu)`` (the bench's host-CPU push) and on this
    CPU machine, the CPU forms: no barrier, MJX's reductions."""
    from skippy_jax.physics import mjx_planar as MP

    pl = SP.build_skippy_plant(p, step="planar")
    trace = lambda: str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d_hold))  # noqa: E731
    cpu = trace()
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert MP.target_platform() == "gpu"
    gpu = trace()
    with jax.default_device(jax.devices("cpu")[0]):
        assert MP.target_platform() == "cpu"
        cpu_ctx = trace()
    assert "optimization_barrier" in gpu and "optimization_barrier" not in cpu
    assert gpu.count("reduce_sum") < cpu.count("reduce_sum")
    assert cpu_ctx == cpu
    # the line search's bracket materialised every LINESEARCH_BARRIER_EVERY iterations of its 8,
    # not after the last: 3 barriers at 2 (the default), 7 at 1, none without "linesearch"
    nbar = gpu.count("optimization_barrier")
    monkeypatch.setattr(MP, "LINESEARCH_BARRIER_EVERY", 1)
    assert trace().count("optimization_barrier") == nbar + 4
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS - {"linesearch"})
    assert trace().count("optimization_barrier") == nbar - 3
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS | {"linesearch"})
    monkeypatch.setattr(MP, "LINESEARCH_BARRIER_EVERY", 2)
    # skippy_step picks the line search's form per program on a GPU: a loop (one scan more than
    # planar_step's written-out trace) unless latency_bound (one trajectory: the written-out GPU
    # form, the same jaxpr as planar_step's); on a CPU written out either way. Its Python function
    # is traced (its jit keeps the first trace of each static-argument set).
    inner = SP._skippy_step.__wrapped__
    monkeypatch.setattr(SP, "_skippy_step", lambda *a: inner(*a))
    traced = lambda **kw: str(jax.make_jaxpr(lambda d: SP.skippy_step(pl, p, d, 1.0, **kw))(d_hold))  # noqa: E731
    assert traced(latency_bound=True) == gpu
    assert traced().count("scan[") == gpu.count("scan[") + 1
    monkeypatch.setattr(MP, "LINESEARCH_LOOP", False)
    assert traced() == gpu
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert traced() == cpu and traced(latency_bound=True) == cpu


@pytest.mark.parametrize("main", [False, True])
def test_planar_kinematics_closed_form_equals_forward_mode(main):
    """skippy.planar._kinematics (the points' Jacobians and J-dot qd down the tree in closed form)
    against the forward-mode derivatives of the same points (``jax.jacfwd`` and the nested
    ``jax.jvp`` of ``_points``, what the planar step used before), at random states of both builds
    (rigid links; the main springs' rod, a slide on a slide). The positions and Jacobians are the
    same arithmetic (measured: equal bit for bit); the accelerations sum the same terms in another
    order: 1e-12 (measured ~4e-15 m/s^2 at rates of ~1 rad/s)."""
    p = _load(main)
    pl = SP.build_skippy_plant(p, step="planar")
    D = SP._design(p)
    pts = lambda qq: PS._points(pl, p, D, qq)  # noqa: E731
    rng = np.random.default_rng(7)
    nv = pl.mj.nv  # one dof per qpos entry (no free joint: the foot's x, z and angle are slides and a hinge)
    for _ in range(2):  # any configuration of the open tree (the loops are constraint rows, not kinematics)
        q = jnp.asarray(rng.uniform(-1.0, 1.0, nv))
        qd = jnp.asarray(rng.standard_normal(nv))
        com, th, sites = pts(q)
        acc_c, _, acc_s = jax.jvp(lambda qq: jax.jvp(pts, (qq,), (qd,))[1], (q,), (qd,))[1]
        Jc, Jt, Js = jax.jacfwd(pts)(q)
        new = PS._kinematics(pl, p, D, q, qd)
        for name, a, b in zip(("com", "th", "sites", "Jc", "Jt", "Js", "acc_c", "acc_s"),
                              (com, th, sites, Jc, Jt, Js, acc_c, acc_s), new):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-12, err_msg=name)


def test_planar_step_equals_one_mujoco_c_step(plant, p, d_hold, planar_rollout):
    """One planar step from a moving state (20 steps at 8 V from rest) against one MuJoCo C step
    with the spring forces computed by MuJoCo C (mj_jacSite): 1e-6 in qpos and qvel, as the MJX
    step's test above (measured ~1e-12), an independent check of the planar kinematics, Jacobians
    and velocity-product terms. Bad ``step`` / integrator combinations are refused by name."""
    mj = plant.mj
    d0, _, _ = planar_rollout(p, d_hold, 8.0, 20)
    d1, _, _ = planar_rollout(p, d0, 8.0, 1)
    c = _c_step(mj, p, d0, 8.0)
    assert np.max(np.abs(np.asarray(d0.qvel))) > 1e-3
    np.testing.assert_allclose(np.asarray(d1.qpos), c.qpos, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d1.qvel), c.qvel, rtol=0, atol=1e-6)
    print(f"planar against MuJoCo C, one step: {np.max(np.abs(np.asarray(d1.qvel) - c.qvel)):.1e} m/s")
    with pytest.raises(ValueError, match=r"step = 'fast' is not allowed: one of 'mjx', 'planar'"):
        SP.build_skippy_plant(p, step="fast")
    with pytest.raises(ValueError, match=r"integrator = 'implicitfast' is not allowed with step = 'planar'"):
        SP.build_skippy_plant(p, step="planar", integrator="implicitfast")


def test_xml_errors():
    """Structure errors are ValueErrors raised before compiling, naming the option."""
    p = _load()
    with pytest.raises(ValueError, match="iterations"):
        SP.skippy_plant_xml(p, iterations=0)
    with pytest.raises(ValueError, match="integrator"):
        SP.build_skippy_plant(p, integrator="RK4")


def test_battery_sag_and_friction_reach_skippys_motor(plant, p, d_hold):
    """Skippy's motor faults where skippy_loop applies them (skippy.control.motor_substeps, each
    control period's physics steps), against a closed form derived here. Battery sag r = 0.5 ohm,
    open loop with 30 V asked, from rest (no back-EMF): the driver can give only the sagged
    battery's V = V_nom - r I with I = V / R, i.e. V = V_nom R / (R + r) (DCX32L R = 0.35 ohm:
    9.882 V), against the 24 V clip without the fault. Tolerance 1e-3 V: faults.battery_at_full_duty
    clips the current smoothly (softplus corners w = 0.01 x 30 A = 0.3 A wide), which at
    d = 1.76 A below the limit lowers I by w exp(-d / w) = 8.4e-4 A, i.e. raises V by r x that =
    4.2e-4 V (measured: 4.18e-4). Friction (20 x the no-load profile, a nut force against the motion): from
    the state one step later (the nut moving), the same step at 24 V leaves the nut slower than
    without it, with the same applied voltage."""
    from skippy_jax.skippy import control as SC
    from skippy_jax.signals import faults as F

    step = jax.jit(lambda d, v, f: SC.motor_substeps(plant, p, d, 0.0, False, v, 1, faults=f))
    dt = d_hold.qpos.dtype
    none = F.Faults(battery_sag=jnp.asarray(0.0, dt), friction=jnp.asarray(0.0, dt))
    sag = none._replace(battery_sag=jnp.asarray(0.5, dt))
    v30 = jnp.asarray(30.0, dt)
    _, (v_none, vcmd, *_ ) = step(d_hold, v30, none)
    _, (v_sag, *_ ) = step(d_hold, v30, sag)
    R, V = float(np.asarray(p.motor.R)), float(np.asarray(p.motor.battery))
    assert float(vcmd) == 30.0
    assert float(v_none) == pytest.approx(V, abs=1e-9)
    assert float(v_sag) == pytest.approx(V * R / (R + 0.5), abs=1e-3), (float(v_sag), V * R / (R + 0.5))
    v24 = jnp.asarray(24.0, dt)
    d1, _ = step(d_hold, v24, none)
    j = plant.dof["q10"]
    assert float(d1.qvel[j]) != 0.0  # the nut moves: friction now acts
    d_f, (va_f, *_ ) = step(d1, v24, none._replace(friction=jnp.asarray(20.0, dt)))
    d_0, (va_0, *_ ) = step(d1, v24, none)
    assert float(va_f) == float(va_0)
    s = np.sign(float(d1.qvel[j]))
    assert s * float(d_f.qvel[j]) < s * float(d_0.qvel[j]), (float(d_f.qvel[j]), float(d_0.qvel[j]))
    print(f"\nsag 0.5 ohm: {float(v_sag):.4f} V (closed form {V * R / (R + 0.5):.4f}); nut speed after a step "
          f"{float(d_0.qvel[j]):.5f} -> {float(d_f.qvel[j]):.5f} m/s with friction x20")


def test_flight_brake_current_bounds_the_shorted_motor(plant, p, d_hold):
    """skippy.control.motor_substeps's ``brake_current`` (HopConfig.flight_brake_current: the
    driver bounding the braking current of the shorted motor in flight) against the DC motor's
    closed form I = (V - ke w) / R, w = G q10' (ke = kt). The nut set moving so fast that 0 V
    would draw ke w / R = 40 A (past the driver's 30 A clip): with the bound 10 A the voltage is
    moved to ke w - 10 R and the current read back is 10 A (1e-9 A: the same arithmetic, float64);
    without it the plant's clip gives 30 A; a slow nut (ke w / R = 4 A < 10 A) keeps the plain
    0 V (the bound does not act)."""
    from skippy_jax.physics import motor as M
    from skippy_jax.skippy import control as SC

    j = plant.dof["q10"]
    dt = d_hold.qpos.dtype
    kt, R = float(np.asarray(p.motor.kt)), float(np.asarray(p.motor.R))
    G = float(np.asarray(M.screw_gear(p.motor.lead)))
    step = jax.jit(lambda d, ib: SC.motor_substeps(plant, p, d, 0.0, False, jnp.asarray(0.0, dt), 1,
                                                   brake_current=ib))
    plain = jax.jit(lambda d: SC.motor_substeps(plant, p, d, 0.0, False, jnp.asarray(0.0, dt), 1))

    def moving(i_short):  # the nut speed (m/s) at which 0 V draws i_short A
        return d_hold.replace(qvel=d_hold.qvel.at[j].set(i_short * R / (kt * G)))

    _, (v_b, _, _, _, i_b) = step(moving(40.0), jnp.asarray(10.0, dt))
    _, (v_0, _, _, _, i_0) = plain(moving(40.0))
    _, (v_s, _, _, _, i_s) = step(moving(4.0), jnp.asarray(10.0, dt))
    print(f"\n0 V at 40 A of back-EMF: {float(i_0):.3f} A; bounded at 10 A: {float(i_b):.6f} A at "
          f"{float(v_b):.4f} V (closed form {40.0 * R - 10.0 * R:.4f} V); slow nut: {float(i_s):.4f} A at {float(v_s)} V")
    assert float(i_0) == pytest.approx(float(np.asarray(p.motor.current_limit)), abs=1e-6)
    assert float(i_b) == pytest.approx(10.0, abs=1e-9)
    assert float(v_b) == pytest.approx(40.0 * R - 10.0 * R, abs=1e-9)
    assert float(v_s) == 0.0 and float(i_s) == pytest.approx(4.0, abs=1e-9)
