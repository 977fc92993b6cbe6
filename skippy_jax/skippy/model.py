"""Skippy's controller model: the 10-joint kinematic tree of skippy2d as MJCF, and H, C from MJX.

The tree of Table 7.1 (no contacts, no loops: DESIGN.md "Two plants, one controller model"), in
MuJoCo's x-z plane (thesis 2D (x, y) = MuJoCo (x, z)); every hinge has axis (0, -1, 0), so a
positive angle is counter-clockwise seen with x right and z up, the thesis's convention:

====  =========  ==========  ====================================  ===========================
body  name       joint       joint at (parent frame, thesis 2D)     rotation of the body frame
====  =========  ==========  ====================================  ===========================
B1    ``b1``     q1 slide x  world origin                           0
B2    ``b2``     q2 slide z  0                                      0
B3    ``b3``     q3 slide x  0 (rolling: q3 = -rtoe q4)             0
B4    foot       q4 hinge    (0, rtoe): the toe circle's centre     0 (foot vertical at q4 = 0)
B5    leg        q5 hinge    P2 = (0, d2toe) in the foot            0
B6    lever      q6 hinge    P1 = -(p2x, p2y) in the leg            -a3 (see below)
B7    torso      q7 hinge    P0 = (0, d01) in the lever             +a3
B8    follower   q8 hinge    P3 = (p3x, p3y) in the torso           0
B9    rocker     q9 hinge    P6 = (p6x, p6y) in the torso           0 (screw axis along -x)
B10   nut        q10 slide   (-d56, 0) in the rocker, axis +x       0
====  =========  ==========  ====================================  ===========================

Old model vs new model (Sec. 7.2, Fig. B.2 caption). ``hopper6gq`` works in the 'old model' of
Fig. 7.12, and so does this tree: its open-loop zero position (q = 0) has the foot vertical, the
leg and the torso parallel (q67 = 0) and, unlike the new model of Fig. B.2, the lower part of the
lever (P0-P1) and the follower (P3-P4) at right angles to the torso's tilted portion P0-P3 (whose
direction is pi - a3, a3 = atan(p3y / -p3x)): the 4-bar input B = pi/2 - q7 is then pi/2 (Fig.
B.1's angle P3-P0-P1) and the follower angle A = pi/2 - q8 is pi/2. The angle offsets of
hopper6gq (q7 = -A + pi/2 - a6 + a5 - a3, q9 = -B + a6, q6 = C - pi/2 + a3 + a4, q8 = pi/2 - A)
follow exactly from these zero positions with Table 7.3's p-coordinates (which are the new
model's, all relative to P0 in the torso frame, P1/P4 relative to P1 and P8/P9 relative to P2 in
the leg/foot frames, the leg parallel to the torso): :func:`loop_points` and the loop-closure test
prove it. P1 is taken directly below P0 in the lever (d01 = -p1y; p1x is not used, as in
hopper6gq; Table 7.3: p1x = 0).

Body frames and Table 7.4's CoMs. Bodies' frames sit at their parent joints (the old model):
F4 at the toe (the toe circle's centre; the knife edge when rtoe = 0), F5 at P2, F6 at P1, F7 at
P0 (the new model moves F4 to P2, F5 to P1 and F6 to P0). Table 7.4's (cx, cy) are read in these
frames: in the new-model frames the foot's CoM would lie above the ankle, the leg's behind the hip
and the lever's above its coupler P5, while in these they lie inside each part (foot: 0.138 m up
the 0.245 m foot; leg: 0.41 m from the ankle along the 0.52 m tube; lever: inside the triangle
P1-P0-P5). The one choice the thesis does not fix is the orientation of the lever's axes: here
they are the lever's own, P1 -> P0 along +y (P0 = (0, d01), P5 = P0 + (p5x, p5y)), which is the
lever's orientation in Fig. B.2's zero position; that is why the lever body carries a fixed
rotation of -a3 in the leg (and the torso +a3 in the lever), the old model's q6/q7 zero. With the
other reading (lever axes parallel to the torso at q7 = 0) Table 7.4's lever CoM would fall 5 cm
outside the part. Inertia: m rog^2 about the CoM for all three principal axes (only the y one
matters in the plane).

Massless bodies. Bodies 1-3 are fictitious and Table 7.4 lumps the rocker and the nut into the
torso (torso+) and gives the follower no mass: they get ``dyn.follower_m``/``rocker_m``/``nut_m``
(default 0) plus ``EPS_MASS`` (1e-9 kg), with inertia (m) * ``EPS_ROG``^2; the follower's CoM is its
midpoint, the rocker's at P6, the nut's at the nut centre (d6nut from P6 at q10 = 0). These keep
MuJoCo's compiler happy and H positive definite; they change the total mass by 6e-9 kg and move
the CoM by less than 1e-9 m.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from skippy_jax.params import Params
from skippy_jax.physics.balance import mass_center
from skippy_jax._mjcf import num as _f, xz as _xyz  # MJCF numbers without float32 noise

__all__ = [
    "EPS_MASS", "EPS_ROG", "JOINTS", "BODIES", "TreeGeometry", "tree_geometry", "loop_points",
    "skippy_tree_xml", "skippy_tree_model", "skippy_H_C", "tree_com", "balanced_q",
]

EPS_MASS = 1e-9  # kg: mass of the bodies the thesis treats as massless (1-3, follower, rocker, nut)
EPS_ROG = 0.03  # m: their radius of gyration (inertia = m EPS_ROG^2 = 9e-13 kg m^2 for EPS_MASS)
JOINTS = ("q1", "q2", "q3", "q4", "q5", "q6", "q7", "q8", "q9", "q10")
BODIES = ("b1", "b2", "b3", "foot", "leg", "lever", "torso", "follower", "rocker", "nut")


class TreeGeometry(NamedTuple):
    """Placements of the tree's bodies and inertials, thesis 2D (x, y) in m, angles in rad.

    ``pos[i]``, ``rot[i]``: body i's frame in its parent's (i = 0..9 for B1..B10); ``com[i]`` (m)
    in body i's frame, ``mass[i]`` (kg), ``inertia[i]`` (kg m^2, about the CoM).
    Every field is a jax array (traced when ``p`` is): shapes pos (10, 2), rot (10,), com (10, 2),
    mass (10,), inertia (10,).
    """

    pos: jax.Array
    rot: jax.Array
    com: jax.Array
    mass: jax.Array
    inertia: jax.Array


def _v(x, y):
    return jnp.stack([jnp.asarray(x, float), jnp.asarray(y, float)])


def tree_geometry(p: Params) -> TreeGeometry:
    """Body placements and inertials of the skippy2d tree from the parameters (see module doc)."""
    k, dyn = p.kine, p.dyn
    rtoe = p.contact.radius
    z = jnp.zeros_like(k.d01)
    foll_end = k.d34 * _v(-jnp.sin(k.a3), -jnp.cos(k.a3))  # P3 -> P4 at q8 = 0
    pos = jnp.stack([_v(z, z), _v(z, z), _v(z, z), _v(z, rtoe), _v(z, k.d2toe),
                     _v(-k.p2x, -k.p2y), _v(z, k.d01), _v(k.p3x, k.p3y), _v(k.p6x, k.p6y),
                     _v(-k.d56, z)])
    rot = jnp.stack([z, z, z, z, z, -k.a3, k.a3, z, z, z])
    mf = dyn.follower_m + EPS_MASS
    mr = dyn.rocker_m + EPS_MASS
    mn = dyn.nut_m + EPS_MASS
    eps = jnp.asarray(EPS_MASS, z.dtype)
    com = jnp.stack([_v(z, z), _v(z, z), _v(z, z), _v(dyn.foot_cx, dyn.foot_cy),
                     _v(dyn.leg_cx, dyn.leg_cy), _v(dyn.lever_cx, dyn.lever_cy),
                     _v(dyn.torso_cx, dyn.torso_cy), 0.5 * foll_end, _v(z, z),
                     _v(k.d56 - k.d6nut, z)])
    mass = jnp.stack([eps, eps, eps, dyn.foot_m, dyn.leg_m, dyn.lever_m, dyn.torso_m, mf, mr, mn])
    r2 = EPS_ROG**2
    inertia = jnp.stack([eps * r2, eps * r2, eps * r2, dyn.foot_m * dyn.foot_rog**2,
                         dyn.leg_m * dyn.leg_rog**2, dyn.lever_m * dyn.lever_rog**2,
                         dyn.torso_m * dyn.torso_rog**2, mf * r2, mr * r2, mn * r2])
    return TreeGeometry(pos=pos, rot=rot, com=com, mass=mass, inertia=inertia)


def loop_points(p: Params) -> dict[str, tuple[str, jax.Array]]:
    """Body-fixed points (body name, (x, y) m in its frame) of the two loops and other landmarks.

    Loop (i), the 4-bar: ``P4_leg`` (the follower joint in the leg) and ``P4_follower`` (the
    follower's far end). Loop (ii), the rocker/screw triangle: ``P5_lever`` (the coupler on the
    lever) and ``P5_nut`` (the nut body's coupler point on the screw axis).
    """
    k = p.kine
    return {
        "P2": ("leg", _v(0.0, 0.0)),
        "P1": ("lever", _v(0.0, 0.0)),
        "P0": ("torso", _v(0.0, 0.0)),
        "P3": ("torso", _v(k.p3x, k.p3y)),
        "P6": ("torso", _v(k.p6x, k.p6y)),
        "P7": ("torso", _v(k.p7x, k.p7y)),
        "P8": ("leg", _v(k.p8x, k.p8y)),
        "P9": ("foot", _v(k.p9x, k.d2toe + k.p9y)),
        "P4_leg": ("leg", _v(k.p4x - k.p2x, k.p4y - k.p2y)),
        "P4_follower": ("follower", k.d34 * _v(-jnp.sin(k.a3), -jnp.cos(k.a3))),
        "P5_lever": ("lever", _v(k.p5x, k.d01 + k.p5y)),
        "P5_nut": ("nut", _v(0.0, 0.0)),
        "nut_centre": ("nut", _v(k.d56 - k.d6nut, 0.0)),
    }


def skippy_tree_xml(params: Params) -> str:
    """MJCF (a string) of Skippy's 10-joint kinematic tree built from ``params`` (skippy2d)."""
    g = tree_geometry(params)
    pos, rot, com = np.asarray(g.pos), np.asarray(g.rot), np.asarray(g.com)
    mass, inertia = np.asarray(g.mass), np.asarray(g.inertia)
    pts = loop_points(params)
    joint = {0: 'type="slide" axis="1 0 0"', 1: 'type="slide" axis="0 0 1"',
             2: 'type="slide" axis="1 0 0"', 9: 'type="slide" axis="1 0 0"'}
    HINGE = 'type="hinge" axis="0 -1 0"'  # noqa: N806
    # visual segments (thesis 2D, body frame): no mass, no contacts
    k = params.kine
    seg = {
        "foot": [((0.0, 0.0), (0.0, _f(k.d2toe)))],
        "leg": [((0.0, 0.0), (-_f(k.p2x), -_f(k.p2y)))],
        "lever": [((0.0, 0.0), (0.0, _f(k.d01))), ((0.0, _f(k.d01)), tuple(np.asarray(pts["P5_lever"][1])))],
        "torso": [((0.0, 0.0), (_f(k.p7x), _f(k.p7y))), ((0.0, 0.0), (_f(k.p3x), _f(k.p3y)))],
        "follower": [((0.0, 0.0), tuple(np.asarray(pts["P4_follower"][1])))],
        "rocker": [((0.0, 0.0), (_f(0.17 - k.d56), 0.0))],  # in the parameters' dtype (no float64 digits of a float32 sum)
    }
    by_body: dict[str, list[str]] = {}
    for name, (body, xy) in pts.items():
        by_body.setdefault(body, []).append(f'<site name="{name}" pos="{_xyz(xy)}" size="0.005"/>')

    def body_xml(i: int, indent: str) -> str:
        name = BODIES[i]
        lines = [f'{indent}<body name="{name}" pos="{_xyz(pos[i])}" axisangle="0 -1 0 {_f(rot[i])!r}">',
                 f'{indent}  <joint name="{JOINTS[i]}" {joint.get(i, HINGE)}/>',
                 f'{indent}  <inertial pos="{_xyz(com[i])}" mass="{_f(mass[i])!r}" '
                 f'diaginertia="{_f(inertia[i])!r} {_f(inertia[i])!r} {_f(inertia[i])!r}"/>']
        for a, b in seg.get(name, []):
            lines.append(f'{indent}  <geom type="capsule" fromto="{_xyz(a)} {_xyz(b)}" size="0.006" '
                         f'contype="0" conaffinity="0" group="1" mass="0"/>')
        if name == "nut":
            lines.append(f'{indent}  <geom type="sphere" pos="{_xyz(pts["nut_centre"][1])}" size="0.012" '
                         f'contype="0" conaffinity="0" group="1" mass="0"/>')
        for s in by_body.get(name, []):
            lines.append(f"{indent}  {s}")
        return "\n".join(lines)

    # nesting: chain b1..torso, then follower and rocker (->nut) as children of the torso
    out = []
    ind = "  "
    for i in range(7):
        out.append(body_xml(i, ind * (i + 1)))
    t = ind * 8
    out.append(body_xml(7, t) + f"\n{t}</body>")
    out.append(body_xml(8, t))
    out.append(body_xml(9, t + ind) + f"\n{t + ind}</body>\n{t}</body>")
    for i in range(6, -1, -1):
        out.append(f"{ind * (i + 1)}</body>")
    body = "\n".join(out)
    return f"""<mujoco model="{params.machine}_tree">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(params.sim.dt)!r}" gravity="0 0 {-_f(params.sim.gravity)!r}" integrator="RK4"/>
  <worldbody>
{body}
  </worldbody>
</mujoco>
"""


def skippy_tree_model(params: Params) -> mujoco.MjModel:
    """The compiled :class:`mujoco.MjModel` of :func:`skippy_tree_xml`."""
    return mujoco.MjModel.from_xml_string(skippy_tree_xml(params))


def skippy_H_C(mx: mjx.Model, q: jax.Array, qd: jax.Array):
    """H (10, 10) and C (10,) of the tree (eq. 7.2: H_u qdd + C_u = tau_u).

    MJX's ``qM`` and ``qfrc_bias`` (Coriolis, centrifugal, gravity) in closed form: the tree is
    planar, and :func:`skippy_jax.physics.planar.tree_H_C` computes them in planar spatial
    vectors from the MJX model's (traced) arrays, equal to MJX's smooth pipeline
    (:func:`skippy_jax.dp.dynamics.tree_H_C`) to round-off (tests/test_planar.py) and ~5x less
    code to compile.
    """
    from skippy_jax.physics import planar  # imported here to keep this module light

    return planar.tree_H_C(mx, q, qd)


def tree_com(mx: mjx.Model, q: jax.Array) -> jax.Array:
    """Whole-robot CoM (x, y) in the thesis's 2D world frame (m) at configuration ``q`` (10,)
    (MJX's x-z plane; the planar kinematics of :mod:`skippy_jax.physics.planar`, equal to
    ``mjx.kinematics``' mass-weighted ``xipos`` to round-off)."""
    from skippy_jax.physics import planar

    return planar.tree_com(mx, q)


def balanced_q(mx: mjx.Model, kine, q10, q5=0.0, rtoe=0.0) -> jax.Array:
    """Balanced configuration (10,): joints from ``hopper_gq`` and the lean q4 (rad) that puts the
    CoM above the contact point, with q1 = q2 = 0 and the ankle at ``q5`` (rad).

    With the foot's frame at the toe circle's centre (the contact point lies below it), the CoM
    c0 relative to that centre at q4 = 0 is rotated by q4: balanced when q4 = atan2(c0x, c0y)
    (exact, no iteration; ``rtoe`` in m, ``mx`` built with the same radius).
    """
    from skippy_jax.skippy.kinematics import hopper_gq_checked

    dt = jnp.result_type(q10, kine.d56, float)
    z = jnp.zeros(10, dt)
    q = z.at[4].set(q5).at[9].set(q10)
    q = hopper_gq_checked(q, z, kine, rtoe)[0]
    c0 = tree_com(mx, q) - jnp.stack([jnp.zeros((), dt), jnp.asarray(rtoe, dt)])
    q4 = jnp.arctan2(c0[0], c0[1])
    return hopper_gq_checked(q.at[3].set(q4), z, kine, rtoe)[0]
