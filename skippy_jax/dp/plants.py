"""Two plants, each ``step(model, params, state, inputs) -> state``, scanned over time.

* ``ideal``: the kinematic tree driven through the explicit constraints (exact rolling, no slip, no
  lift-off), the thesis's own simulation setting. Forward dynamics in the RBDA form that spatial_v2
  uses: ydd = (G^T H G)^-1 G^T (tau - C - H g), qdd = G ydd + g (g = 0: G is constant). The 2 x 2
  H_G = G^T H G and C_G = G^T C are written in closed form (:func:`dp_reduced_H_C`, the Lagrangian
  of the two bodies in the independent coordinates [q1, q2]; equal to MJX's ``qM`` and
  ``qfrc_bias`` of the tree reduced by G to round-off, ``tests/test_plants.py``): one RK4 step is
  four evaluations of a few dozen flops instead of four MJX kinematics/CRB/RNE passes (the
  benchmark's ideal plant, ``skippy bench``). Fixed-step classical RK4: at 0.2 ms its local error
  is ~1e-14 of the state for these machines (energy drift < 1e-9 over 2 s, energy from MJX).
* ``mjx``: MJX stepping the plant MJCF (sphere foot on an inclinable plane, friction; rolling
  emerges from contact). The gradient path uses ``opt.iterations = 1`` (MJX's solver loop is a
  ``while_loop`` otherwise) and the pyramidal cone; ``tests/test_plants.py`` measures what one
  iteration costs against a converged solve.

Both are pure functions of (model, params, state, inputs): ``model`` is static (built once per
machine structure), ``params`` is the traced design pytree, ``state`` a pytree, ``inputs`` the
actuated joint's torque (N m) for this step.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from skippy_jax._compat import mjx

from skippy_jax.dp import dynamics as dyn
from skippy_jax.dp.model import R_MIN, DPModel, apply_params, build_plant, build_tree, dp_geometry
from skippy_jax.params import Params


class IdealState(NamedTuple):
    """Independent coordinates of the ideal double-pendulum plant."""

    y: jax.Array  # (2,) rad, [q1, q2]
    yd: jax.Array  # (2,) rad/s
    t: jax.Array  # () s


def _rot(t):
    """Rotation (2 x 2) in MuJoCo's x-z plane by ``t`` about the hinges' axis (0, -1, 0): CCW."""
    c, s = jnp.cos(t), jnp.sin(t)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


def dp_reduced_H_C(p: Params, y, yd, arm=None):
    """(H_G (2, 2), C_G (2,)) of the rolling double pendulum in [q1, q2], closed form.

    Body 1's circle centre moves along the slope u = (cos a, sin a) by q_r = -r q1 (6.2); its CoM
    sits at R(q1) c1 from the centre, joint 2 at R(q1) (0, L1), body 2's CoM at R(q1 + q2) c2
    from joint 2 (x-z plane, R the CCW rotation). With J_b the CoM Jacobians (2 x 2), the
    velocity-product accelerations a_b = -sum R' terms x rate^2 and gravity along -z:
    H_G = sum m_b J_b^T J_b + [[I1 + I2, I2], [I2, I2]] (+ armature), C_G = sum m_b J_b^T a_b +
    g sum m_b J_b[z]. This is G^T H G and G^T C of the MJX tree (joints q0, q_r, q1, q2) with
    G's q1, q2 columns; ``arm`` (4,) the tree's ``dof_armature`` (kg m^2 / kg) adds
    r^2 arm_r + arm_1 to H_G[0, 0] and arm_2 to H_G[1, 1].
    """
    g = dp_geometry(p)
    q1, q2 = y[0], y[1]
    w1, w12 = yd[0], yd[0] + yd[1]
    u = jnp.stack([jnp.cos(g.alpha), jnp.sin(g.alpha)])
    R1, R12 = _rot(q1), _rot(q1 + q2)
    P = jnp.array([[0.0, -1.0], [1.0, 0.0]], dtype=R1.dtype)  # R' = P R (d/dt: rate x P R v)
    c1 = jnp.stack([g.c1x, g.c1y])
    l1 = jnp.stack([jnp.zeros_like(g.L1), g.L1])
    c2 = jnp.stack([g.c2x, g.c2y])
    a1, a2, b2 = R1 @ c1, R1 @ l1, R12 @ c2  # body-1 CoM, joint 2, body-2 CoM offsets (world)
    roll = -g.r * u  # d(centre)/d q1
    z = jnp.zeros_like(roll)
    J1 = jnp.stack([roll + P @ a1, z], axis=1)
    J2 = jnp.stack([roll + P @ (a2 + b2), P @ b2], axis=1)
    acc1 = -a1 * w1**2
    acc2 = -a2 * w1**2 - b2 * w12**2
    Irot = jnp.stack([jnp.stack([g.I1 + g.I2, g.I2]), jnp.stack([g.I2, g.I2])])
    H = g.m1 * J1.T @ J1 + g.m2 * J2.T @ J2 + Irot
    C = g.m1 * J1.T @ acc1 + g.m2 * J2.T @ acc2 + p.sim.gravity * (g.m1 * J1[1] + g.m2 * J2[1])
    if arm is not None:
        H = H + jnp.diag(jnp.stack([g.r**2 * arm[1] + arm[2], arm[3]]))
    return H, C


def dp_ideal_accel(tree: DPModel, p: Params, y, yd, tau2, mx=None):
    """ydd (2,) of the rolling double pendulum: H_G^-1 (G^T tau - C_G) (g = 0 for rolling), with
    H_G, C_G in closed form (:func:`dp_reduced_H_C`). ``mx``: the tree's MJX model when it carries
    an armature (:func:`skippy_jax.dp.loop.with_armature`); its ``dof_armature`` is added to H_G.
    The 2 x 2 system is solved by Cramer's rule (H_G is symmetric positive definite)."""
    arm = None if mx is None else mx.dof_armature
    H, C = dp_reduced_H_C(p, y, yd, arm)
    r0, r1 = -C[0], tau2 - C[1]
    det = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
    return jnp.stack([H[1, 1] * r0 - H[0, 1] * r1, H[0, 0] * r1 - H[1, 0] * r0]) / det


def dp_ideal_accel_mjx(tree: DPModel, p: Params, y, yd, tau2, mx=None):
    """ydd (2,) as :func:`dp_ideal_accel` with H and C from MJX (``qM``, ``qfrc_bias`` of the
    tree, reduced by G): the reference the closed form is tested against."""
    if mx is None:
        mx = apply_params(tree, p)
    r = dp_geometry(p).r
    q, qd = dyn.dp_full_q(r, y, yd)
    H, C, _ = dyn.tree_H_C(mx, q, qd)
    G = dyn.dp_G(r)[:, 1:]  # the plant has no joint 0: q0 = 0 always
    tau = jnp.zeros_like(q).at[3].set(tau2)
    HG, rhs = G.T @ H @ G, G.T @ (tau - C)
    return jnp.linalg.solve(HG, rhs)


def rk4_step(accel, s: IdealState, dt) -> IdealState:
    """One classical RK4 step of ``dt`` of y'' = ``accel(y, yd)`` (the input held constant)."""

    def f(y, yd):
        return yd, accel(y, yd)

    k1y, k1v = f(s.y, s.yd)
    k2y, k2v = f(s.y + 0.5 * dt * k1y, s.yd + 0.5 * dt * k1v)
    k3y, k3v = f(s.y + 0.5 * dt * k2y, s.yd + 0.5 * dt * k2v)
    k4y, k4v = f(s.y + dt * k3y, s.yd + dt * k3v)
    y = s.y + dt / 6 * (k1y + 2 * k2y + 2 * k3y + k4y)
    yd = s.yd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return IdealState(y=y, yd=yd, t=s.t + dt)


def ideal_step(tree: DPModel, p: Params, s: IdealState, tau2) -> IdealState:
    """One classical RK4 step of ``p.sim.dt`` with the torque held constant (zero-order hold)."""
    return rk4_step(lambda y, yd: dp_ideal_accel(tree, p, y, yd, tau2), s, p.sim.dt)


def ideal_init(p: Params, q1=0.0, q2=0.0, q1d=0.0, q2d=0.0, dtype=None) -> IdealState:
    dtype = dtype or jnp.result_type(p.contact.radius)
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return IdealState(y=jnp.stack([a(q1), a(q2)]), yd=jnp.stack([a(q1d), a(q2d)]), t=a(0.0))


def dp_energy(tree: DPModel, p: Params, s: IdealState):
    """Total mechanical energy (J): 0.5 yd^T H_G yd + m g z_com, potential zero at the ground."""
    mx = apply_params(tree, p)
    r = dp_geometry(p).r
    q, qd = dyn.dp_full_q(r, s.y, s.yd)
    H, _, d = dyn.tree_H_C(mx, q, qd)
    G = dyn.dp_G(r)[:, 1:]
    kin = 0.5 * s.yd @ (G.T @ H @ G) @ s.yd
    cz = jnp.sum(mx.body_mass * d.xipos[:, 2])
    return kin + cz * p.sim.gravity


# --------------------------------------------------------------------------------------------
# mjx plant
# --------------------------------------------------------------------------------------------


def mjx_init(plant: DPModel, p: Params, q1=0.0, q2=0.0, q1d=0.0, q2d=0.0) -> mjx.Data:
    """Plant data with the foot in rolling contact: centre at q_r (cos a, sin a) + r n, q_r = -r q1.

    The sphere starts exactly touching the plane; the contact's static compression (a few
    micrometres for the default solref) settles in the first steps.
    """
    mx = apply_params(plant, p)
    dtype = mx.body_pos.dtype
    a = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    q1, q2, q1d, q2d = a(q1), a(q2), a(q1d), a(q2d)
    d = mjx.make_data(mx)
    if plant.pinned:
        qpos = jnp.stack([q1, q2])
        qvel = jnp.stack([q1d, q2d])
    else:
        geo = dp_geometry(p)
        r = jnp.maximum(geo.r, R_MIN)
        al = geo.alpha
        qr, qrd = -r * q1, -r * q1d
        x = qr * jnp.cos(al) - r * jnp.sin(al)
        z = qr * jnp.sin(al) + r * jnp.cos(al)
        qpos = jnp.stack([x, z, q1, q2])
        qvel = jnp.stack([qrd * jnp.cos(al), qrd * jnp.sin(al), q1d, q2d])
    d = d.replace(qpos=qpos.astype(dtype), qvel=qvel.astype(dtype))
    return mjx.forward(mx, d)


@functools.partial(jax.jit, static_argnums=0)
def mjx_step(plant: DPModel, p: Params, d: mjx.Data, tau2) -> mjx.Data:
    """One MJX step of the plant with the joint-2 torque ``tau2`` (N m)."""
    mx = apply_params(plant, p)
    d = d.replace(ctrl=jnp.reshape(tau2, (1,)).astype(d.ctrl.dtype))
    return mjx_or_planar_step(plant, p, mx, d)


def mjx_or_planar_step(plant: DPModel, p: Params, mx: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step(mx, d)``, or with ``sim.plant_step = "planar"`` the same step in closed planar
    form (:func:`skippy_jax.physics.mjx_planar.dp_step`: equal to round-off)."""
    if p.sim.plant_step == "planar":
        from skippy_jax.physics import mjx_planar

        foot = None if plant.pinned else plant.foot_id
        mjx_planar.check_dp_model(plant.mj, plant.ground_id, foot)
        return mjx_planar.dp_step(plant.mj, mx, d, plant.ground_id, foot)
    return mjx.step(mx, d)


def mjx_observe(plant: DPModel, d: mjx.Data):
    """(y, yd): [q1, q2] and rates from the plant's data (same meaning as the ideal plant's)."""
    if plant.pinned:
        return d.qpos[0:2], d.qvel[0:2]
    return d.qpos[2:4], d.qvel[2:4]


def ideal_observe(tree: DPModel, s: IdealState):
    return s.y, s.yd


def contact_gap(plant: "Plant", p: Params, s):
    """m: the foot's distance from the plane along its normal less the radius (positive: lifted
    off, negative: sunk in), the MJX plant's residual of the rolling contact the controller's model
    assumes (:func:`mjx_init` starts it at 0; the default solref's static compression is a few
    micrometres). The ideal plant (exact rolling) and a pinned machine: 0."""
    if plant.kind != "mjx" or plant.model.pinned:
        return jnp.zeros((), jnp.result_type(p.contact.radius))
    geo = dp_geometry(p)
    r = jnp.maximum(geo.r, R_MIN)
    return -jnp.sin(geo.alpha) * s.qpos[0] + jnp.cos(geo.alpha) * s.qpos[1] - r


# --------------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------------


class Plant(NamedTuple):
    """A plant: static model plus its pure functions."""

    kind: str  # "ideal" | "mjx"
    model: DPModel
    init: Callable
    step: Callable
    observe: Callable


def make_plant(p: Params, kind: str = "ideal", **kw) -> Plant:
    """Build the static model of plant ``kind`` for the machine of ``p`` (values: nominal)."""
    if kind == "ideal":
        return plant_from_model("ideal", build_tree(p))
    if kind == "mjx":
        return plant_from_model("mjx", build_plant(p, **kw))
    raise ValueError(f"plant = {kind!r} is unknown: must be 'ideal' or 'mjx'")


def plant_from_model(kind: str, model: DPModel) -> Plant:
    """The :class:`Plant` of a built model (``kind`` "ideal": the tree; "mjx": the contact plant)."""
    if kind == "ideal":
        return Plant("ideal", model, lambda pp, *a: ideal_init(pp, *a), ideal_step, ideal_observe)
    if kind == "mjx":
        return Plant("mjx", model, lambda pp, *a: mjx_init(model, pp, *a), mjx_step, mjx_observe)
    raise ValueError(f"plant = {kind!r} is unknown: must be 'ideal' or 'mjx'")


def open_loop_rollout(plant: Plant, p: Params, state0, torques, *, checkpoint: bool = True):
    """Scan the plant over a torque sequence (T,), returning (final state, (y, yd) of shape (T, 2)).

    ``jax.checkpoint`` on the step keeps reverse-mode memory at one state per step.
    """
    step = (lambda s, u: plant.step(plant.model, p, s, u))
    if checkpoint:
        step = jax.checkpoint(step)

    def body(s, u):
        s = step(s, u)
        y, yd = plant.observe(plant.model, s)
        return s, (y, yd)

    return jax.lax.scan(body, state0, torques)


__all__ = ["IdealState", "ideal_step", "ideal_init", "dp_energy", "mjx_init", "mjx_step",
           "mjx_observe", "mjx_or_planar_step", "make_plant", "plant_from_model", "Plant", "open_loop_rollout", "dp_ideal_accel",
           "dp_ideal_accel_mjx", "dp_reduced_H_C"]
