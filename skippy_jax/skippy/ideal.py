"""Skippy 2D's ``ideal`` plant: the kinematic tree driven through the explicit constraints.

The thesis's simulation setting (spatial_v2 with the ``hopper6gq`` gamma_q function): the toe never
slips or lifts off (q1 = q2 = 0), the loops are closed exactly by ``hopper_gq``. Independent
coordinates y = (q4, q5, q10); forward dynamics in the RBDA form

    ydd = (G^T H G)^-1 G^T (tau - C - H g),   qdd = G ydd + g

with H, C from MJX (the tree of :mod:`skippy_model`, design values written in by
:func:`skippy.info.apply_tree_params`), G and g (velocity-product terms; the Baumgarte terms vanish
because the dependent joints are recomputed from y every evaluation) from ``hopper_gq``. Forces:
the nut force on q10 (the input, N) and the ankle leaf spring between P8 (leg) and P9 (foot),
Q = F(L) dL/dq (F positive in compression, :mod:`springs`). Classical RK4 at ``sim.dt``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.physics import planar
from skippy_jax.physics import springs as sp
from skippy_jax._compat import mjx
from skippy_jax.skippy.kinematics import hopper_gq
from skippy_jax.params import Params
from skippy_jax.skippy.info import apply_tree_params
from skippy_jax.skippy.model import loop_points, skippy_H_C, skippy_tree_model
from skippy_jax.skippy.plant import ankle_spring  # noqa: F401 (ideal.ankle_spring: the one construction)

IDX = jnp.array([3, 4, 9])  # thesis q4, q5, q10 (0-based)
GCOLS = np.array([2, 3, 4])  # their columns in hopper_gq's G (independents 1, 2, 4, 5, 10)
FOOT, LEG = 4, 5  # tree body ids (world 0, b1..b3 1..3)


class SkippyIdealState(NamedTuple):
    y: jax.Array  # (3,) [q4 rad, q5 rad, q10 m]
    yd: jax.Array  # (3,)
    t: jax.Array  # () s


def build(p: Params):
    """Static part: the tree's MJX model built from the file's values."""
    return mjx.put_model(skippy_tree_model(p))


def full_state(p: Params, y, yd):
    """(q, qd, G, g) of all ten joints from the independents (q1 = q2 = 0: toe fixed)."""
    dtype = jnp.result_type(y)
    q = jnp.zeros(10, dtype).at[IDX].set(y)
    qd = jnp.zeros(10, dtype).at[IDX].set(yd)
    q, qd, _, _ = hopper_gq(q, qd, p.kine, rtoe=p.contact.radius)
    # second call with consistent inputs: the Baumgarte terms of gs vanish, leaving the pure g
    q, qd, G, g = hopper_gq(q, qd, p.kine, rtoe=p.contact.radius)
    return q, qd, G[:, GCOLS], g


def _point(f: planar.Frames, body, xy):
    """The world (x, z) of the point ``xy`` (body frame x, z) of tree body id ``body``."""
    return f.origin[body - 1] + planar.rotate(f.angle[body - 1], jnp.stack([xy[0], xy[1]]))


def ankle_length(mx, p: Params, q):
    """|P8 - P9| (m) at configuration q (the tree's planar kinematics, physics.planar: MJX's
    ``mjx.kinematics`` in closed form)."""
    pts = loop_points(p)
    f = planar.frames(mx, q)
    delta = _point(f, LEG, pts["P8"][1]) - _point(f, FOOT, pts["P9"][1])
    return jnp.sqrt(jnp.maximum(delta @ delta, 1e-12))  # |P8-P9| ~ 0.2 m: floor only guards sqrt


def generalized_forces(mx, p: Params, q, qd, nut_force, hysteresis: bool = True):
    """tau (10,): the ankle spring's Q = F dL/dq plus the nut force on q10."""
    L, dLdq = jax.value_and_grad(lambda qq: ankle_length(mx, p, qq))(q)
    v = dLdq @ qd
    spring = ankle_spring(p)
    F = sp.force(spring, L, v if hysteresis else jnp.zeros_like(v))
    return F * dLdq + jnp.zeros(10, q.dtype).at[9].add(nut_force)


def accel(mx, p: Params, y, yd, nut_force, hysteresis: bool = True):
    q, qd, G, g = full_state(p, y, yd)
    H, C = skippy_H_C(mx, q, qd)
    tau = generalized_forces(mx, p, q, qd, nut_force, hysteresis)
    HG = G.T @ H @ G
    return jnp.linalg.solve(HG, G.T @ (tau - C - H @ g))


def step(mx0, p: Params, s: SkippyIdealState, nut_force, hysteresis: bool = True) -> SkippyIdealState:
    """One RK4 step of ``p.sim.dt`` with the nut force (N) held."""
    mx = apply_tree_params(mx0, p)
    dt = p.sim.dt
    f = lambda y, yd: (yd, accel(mx, p, y, yd, nut_force, hysteresis))  # noqa: E731
    k1 = f(s.y, s.yd)
    k2 = f(s.y + 0.5 * dt * k1[0], s.yd + 0.5 * dt * k1[1])
    k3 = f(s.y + 0.5 * dt * k2[0], s.yd + 0.5 * dt * k2[1])
    k4 = f(s.y + dt * k3[0], s.yd + dt * k3[1])
    y = s.y + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
    yd = s.yd + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return SkippyIdealState(y=y, yd=yd, t=s.t + dt)


def energy(mx0, p: Params, s: SkippyIdealState):
    """Kinetic + gravitational + ankle-spring energy (J)."""
    mx = apply_tree_params(mx0, p)
    q, qd, G, _ = full_state(p, s.y, s.yd)
    H, _ = skippy_H_C(mx, q, qd)
    com = planar.frames(mx, q).com
    pot = jnp.sum(mx.body_mass[1:] * com[:, 1]) * p.sim.gravity
    return 0.5 * qd @ H @ qd + pot + sp.energy(ankle_spring(p), ankle_length(mx, p, q))
