"""Tests of skippy_jax.skippy.model: Skippy's 10-joint kinematic tree (the controller model).

* loop closure: the tree's forward kinematics (MuJoCo C and MJX) at hopper_gq's solution closes
  the hip 4-bar and the rocker/screw triangle: the proof that the tree and hopper_gq agree;
* H and C from MJX against Pinocchio models built by hand here (not from the MJCF), in two
  embeddings of the plane;
* total mass and CoM against Table 7.4's sums (independent planar forward kinematics).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from mujoco import mjx

import skippy_jax
from skippy_jax.skippy import kinematics as K
from skippy_jax.skippy import model as S

P = skippy_jax.load("models/skippy2d.toml")
KINE, DYN = P.kine, P.dyn
MJ = S.skippy_tree_model(P)
MX = mjx.put_model(MJ)
LO, HI = (float(x) for x in K.q10_valid_range(KINE))
gq = jax.jit(K.hopper_gq_checked)
H_C = jax.jit(S.skippy_H_C)


def f(x):
    return float(np.asarray(x))


def solved_q(q10, q4=0.0, q5=0.0, rtoe=0.0, q1=0.0, q2=0.0):
    q = jnp.array([q1, q2, 0.0, q4, q5, 0, 0, 0, 0, q10], dtype=float)
    return np.asarray(gq(q, jnp.zeros(10), KINE, rtoe)[0])


def site_xz(d, name):
    x = d.site(name).xpos
    return np.array([x[0], x[2]]), x[1]


# --------------------------------------------------------------------------------------------
# (1) loop closure
# --------------------------------------------------------------------------------------------


def test_loops_close_at_hopper_gq_solution():
    """At 20 q10 values spanning the valid range (1e-4 m inside each end), with random foot and
    ankle angles and contact offsets: P4 on the leg coincides with the follower's far end, and the
    nut's coupler point on the screw axis with P5 on the lever, to 1e-9 m (float64 round-off is
    ~1e-16 m; any geometric mismatch between the tree and hopper_gq would show at the mm level).
    All points stay in the plane (y = 0 exactly)."""
    d = mujoco.MjData(MJ)
    rng = np.random.default_rng(0)
    for q10 in np.linspace(LO + 1e-4, HI - 1e-4, 20):
        d.qpos[:] = solved_q(q10, q4=rng.uniform(-1, 1), q5=rng.uniform(-0.5, 0.5),
                             q1=rng.uniform(-1, 1), q2=rng.uniform(0, 1))
        mujoco.mj_kinematics(MJ, d)
        for a, b in (("P4_leg", "P4_follower"), ("P5_lever", "P5_nut")):
            (pa, ya), (pb, yb) = site_xz(d, a), site_xz(d, b)
            np.testing.assert_allclose(pa, pb, rtol=0, atol=1e-9, err_msg=f"{a} vs {b} at q10={q10}")
            assert ya == 0.0 and yb == 0.0


def test_loops_close_in_mjx():
    """The same closure through MJX's kinematics (vmapped over 8 q10 values), 1e-9 m."""
    sid = [mujoco.mj_name2id(MJ, mujoco.mjtObj.mjOBJ_SITE, n)
           for n in ("P4_leg", "P4_follower", "P5_lever", "P5_nut")]

    @jax.jit
    @jax.vmap
    def sites(q10):
        z = jnp.zeros(10)
        q = K.hopper_gq_checked(z.at[9].set(q10).at[3].set(-0.4), z, KINE, 0.0)[0]
        dd = mjx.kinematics(MX, mjx.make_data(MX).replace(qpos=q))
        return dd.site_xpos[jnp.array(sid)]

    s = np.asarray(sites(jnp.linspace(LO + 1e-3, HI - 1e-3, 8)))
    np.testing.assert_allclose(s[:, 0], s[:, 1], atol=1e-9)
    np.testing.assert_allclose(s[:, 2], s[:, 3], atol=1e-9)


def test_open_loop_zero_position_is_old_model():
    """At q = 0 (open loop) the old model of Fig. 7.12: foot vertical (P2 straight above the
    toe, d2toe), leg parallel to the torso, the lever's lower part P0-P1 and the follower at right
    angles to the torso's tilted part P0-P3 (hopper6gq's B = pi/2 - q7 = pi/2 and A = pi/2 - q8 =
    pi/2); exact geometry, 1e-12."""
    d = mujoco.MjData(MJ)
    mujoco.mj_kinematics(MJ, d)
    p = {n: site_xz(d, n)[0] for n in ("P0", "P1", "P2", "P3", "P4_follower", "P7")}
    np.testing.assert_allclose(p["P2"], [0.0, f(KINE.d2toe)], atol=1e-12)
    leg = p["P2"] - p["P1"]
    torso = p["P7"] - p["P0"]
    leg_dir = np.arctan2(leg[1], leg[0])
    np.testing.assert_allclose(leg_dir, np.arctan2(f(KINE.p2y), f(KINE.p2x)), atol=1e-12)
    np.testing.assert_allclose(np.arctan2(torso[1], torso[0]), np.arctan2(f(KINE.p7y), f(KINE.p7x)), atol=1e-12)
    u03 = p["P3"] - p["P0"]
    assert abs(np.dot(u03, p["P1"] - p["P0"])) < 1e-12
    assert abs(np.dot(u03, p["P4_follower"] - p["P3"])) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(p["P1"] - p["P0"]), f(KINE.d01), atol=1e-12)


# --------------------------------------------------------------------------------------------
# (2) H and C against Pinocchio, built by hand
# --------------------------------------------------------------------------------------------


def _pin_model(embedding: str):
    """Pinocchio model of the tree, written here from Table 7.3/7.4 (not from the MJCF).

    ``xz``: the MJCF's embedding (thesis y = z), joints PX, PZ, PX, RY...; pinocchio's RY turns
    about +y, the thesis's CCW angle about -y, so its angles are -q (sign matrix returned).
    ``xy``: the thesis's own plane, joints PX, PY, PX, RZ (CCW = +q, no sign), gravity along -y.
    """
    k, dyn = KINE, DYN
    a3 = np.arctan(f(k.p3y) / -f(k.p3x))
    d01 = -f(k.p1y)
    d34 = np.hypot(f(k.p4x) - f(k.p3x), -f(k.p1y) + f(k.p3y) - f(k.p4y))
    d56 = np.hypot(f(k.p6x) - f(k.p5x), f(k.p6y) - f(k.p5y))
    rtoe = f(P.contact.radius)
    eps, r2 = S.EPS_MASS, S.EPS_ROG**2
    foll = d34 * np.array([-np.sin(a3), -np.cos(a3)])
    # (name, parent index, joint kind, joint at (x, y), body rotation, mass, com (x, y), inertia)
    bodies = [
        ("q1", -1, "px", (0, 0), 0, eps, (0, 0), eps * r2),
        ("q2", 0, "py", (0, 0), 0, eps, (0, 0), eps * r2),
        ("q3", 1, "px", (0, 0), 0, eps, (0, 0), eps * r2),
        ("q4", 2, "r", (0, rtoe), 0, f(dyn.foot_m), (f(dyn.foot_cx), f(dyn.foot_cy)),
         f(dyn.foot_m) * f(dyn.foot_rog) ** 2),
        ("q5", 3, "r", (0, f(k.d2toe)), 0, f(dyn.leg_m), (f(dyn.leg_cx), f(dyn.leg_cy)),
         f(dyn.leg_m) * f(dyn.leg_rog) ** 2),
        ("q6", 4, "r", (-f(k.p2x), -f(k.p2y)), -a3, f(dyn.lever_m), (f(dyn.lever_cx), f(dyn.lever_cy)),
         f(dyn.lever_m) * f(dyn.lever_rog) ** 2),
        ("q7", 5, "r", (0, d01), a3, f(dyn.torso_m), (f(dyn.torso_cx), f(dyn.torso_cy)),
         f(dyn.torso_m) * f(dyn.torso_rog) ** 2),
        ("q8", 6, "r", (f(k.p3x), f(k.p3y)), 0, eps, tuple(0.5 * foll), eps * r2),
        ("q9", 6, "r", (f(k.p6x), f(k.p6y)), 0, eps, (0, 0), eps * r2),
        ("q10", 8, "px", (-d56, 0), 0, eps, (d56 - f(k.d6nut), 0), eps * r2),
    ]
    if embedding == "xz":
        def vec(x, y):
            return np.array([x, 0.0, y], dtype=float)

        def rot(t):  # CCW by t in the (x right, z up) view = rotation about -y
            c, s = np.cos(t), np.sin(t)
            return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])

        kinds = {"px": pin.JointModelPX, "py": pin.JointModelPZ, "r": pin.JointModelRY}
        sign = np.array([1, 1, 1, -1, -1, -1, -1, -1, -1, 1.0])
        gravity = np.array([0, 0, -f(P.sim.gravity)])
    else:
        def vec(x, y):
            return np.array([x, y, 0.0], dtype=float)

        def rot(t):
            c, s = np.cos(t), np.sin(t)
            return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

        kinds = {"px": pin.JointModelPX, "py": pin.JointModelPY, "r": pin.JointModelRZ}
        sign = np.ones(10)
        gravity = np.array([0, -f(P.sim.gravity), 0])
    model = pin.Model()
    ids = []
    for name, parent, kind, pos, th, m, c, inertia in bodies:
        parent_id = 0 if parent < 0 else ids[parent]
        jid = model.addJoint(parent_id, kinds[kind](), pin.SE3(rot(th), vec(*pos)), name)
        model.appendBodyToJoint(jid, pin.Inertia(m, vec(*c), inertia * np.eye(3)), pin.SE3.Identity())
        ids.append(jid)
    model.gravity.linear = gravity
    return model, sign


@pytest.mark.parametrize("embedding", ["xz", "xy"])
def test_H_C_match_pinocchio(embedding):
    """MJX's H (qM) and C (qfrc_bias) against Pinocchio's crba (upper triangle symmetrised) and
    rnea(q, v, 0) at 5 random configurations and velocities (not constrained: H and C belong to
    the tree), float64, to 1e-9 relative to the largest entry (both are exact recursive algorithms;
    entries span 5 kg down to the 1e-12 kg m^2 of the epsilon bodies, so the scale is the matrix's,
    not each entry's)."""
    model, sign = _pin_model(embedding)
    data = model.createData()
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 10)
        q[[0, 1, 2, 9]] = rng.uniform(-0.3, 0.3, 4)
        v = rng.uniform(-2.0, 2.0, 10)
        H, C = (np.asarray(x) for x in H_C(MX, jnp.asarray(q), jnp.asarray(v)))
        M = pin.crba(model, data, sign * q)
        M = np.triu(M) + np.triu(M, 1).T
        Cp = pin.rnea(model, data, sign * q, sign * v, np.zeros(10))
        Hp = sign[:, None] * M * sign[None, :]
        Cp = sign * Cp
        np.testing.assert_allclose(H, Hp, rtol=0, atol=1e-9 * np.abs(Hp).max())
        np.testing.assert_allclose(C, Cp, rtol=0, atol=1e-9 * np.abs(Cp).max())
        np.testing.assert_allclose(H, H.T, atol=0)


# --------------------------------------------------------------------------------------------
# (3) mass and CoM at the balanced reference configuration
# --------------------------------------------------------------------------------------------


def _table_com(q):
    """Whole-robot CoM (x, y) from Table 7.4's four bodies by planar forward kinematics (numpy)."""
    k, dyn = KINE, DYN
    a3 = f(k.a3)

    def R(t):
        return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])

    o4 = np.array([q[0] + q[2], q[1] + f(P.contact.radius)])
    t4 = q[3]
    o5 = o4 + R(t4) @ [0.0, f(k.d2toe)]
    t5 = t4 + q[4]
    o6 = o5 + R(t5) @ [-f(k.p2x), -f(k.p2y)]
    t6 = t5 - a3 + q[5]
    o7 = o6 + R(t6) @ [0.0, f(k.d01)]
    t7 = t6 + a3 + q[6]
    parts = [(dyn.foot_m, o4, t4, (dyn.foot_cx, dyn.foot_cy)), (dyn.leg_m, o5, t5, (dyn.leg_cx, dyn.leg_cy)),
             (dyn.lever_m, o6, t6, (dyn.lever_cx, dyn.lever_cy)),
             (dyn.torso_m, o7, t7, (dyn.torso_cx, dyn.torso_cy))]
    m = sum(f(p[0]) for p in parts)
    c = sum(f(mi) * (o + R(t) @ np.array([f(x) for x in cc])) for mi, o, t, cc in parts) / m
    return m, c


def test_mass_and_com_at_balanced_reference():
    """Total mass: Table 7.4's 0.520 + 0.615 + 0.367 + 3.970 = 5.472 kg plus the six epsilon
    bodies (6e-9 kg), to 1e-12 kg. CoM at the balanced reference configuration (q10 = 0.048 m,
    q5 = 0, q4 from balanced_q): against Table 7.4's CoMs placed by independent planar forward
    kinematics, to 1e-8 m (the epsilon bodies shift it by < 6e-9 kg x 1 m / 5.47 kg ~ 1e-9 m), and
    above the toe (x = 0 to 1e-12 m, the balance condition)."""
    m_table = 0.520 + 0.615 + 0.367 + 3.970
    np.testing.assert_allclose(MJ.body_mass.sum(), m_table + 6 * S.EPS_MASS, rtol=0, atol=1e-12)
    q = np.asarray(jax.jit(S.balanced_q)(MX, KINE, 0.048))
    m, c = _table_com(q)
    np.testing.assert_allclose(m, m_table, atol=1e-15)
    c_mjx = np.asarray(jax.jit(S.tree_com)(MX, jnp.asarray(q)))
    np.testing.assert_allclose(c_mjx, c, rtol=0, atol=1e-8)
    assert abs(c_mjx[0]) < 1e-12
    d = mujoco.MjData(MJ)
    d.qpos[:] = q
    mujoco.mj_forward(MJ, d)
    np.testing.assert_allclose(d.subtree_com[0][[0, 2]], c_mjx, atol=1e-12)  # MuJoCo C agrees
    # the balanced lean and CoM height of the report (regression guard, 1e-6)
    np.testing.assert_allclose(q[3], -0.566009508, atol=1e-6)
    np.testing.assert_allclose(c_mjx[1], 0.613052269, atol=1e-6)
