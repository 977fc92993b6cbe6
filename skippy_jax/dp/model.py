"""MJCF builders for the double-pendulum family (rwp, idp, rolling_dp, rolling_dp_hw, wheel).

Two models per machine, both in MuJoCo's x-z plane (the thesis's 2D x-y plane: thesis y = MuJoCo z).
Every hinge has axis (0, -1, 0), so a positive angle is counter-clockwise seen with x right and z up,
the thesis's convention (Fig. 6.2: q_r = -r q1 for rolling without slip).

* **tree** (the controller model, no contacts, no loops): one body 1 carrying three joints in this
  order: ``q0`` slide along x (the fictitious joint 0 of eqs. 4.8/6.13), ``qr`` slide along the
  slope (x on flat ground), ``q1`` hinge at the circle's centre; body 2 hinges on body 1 (``q2``).
  The world origin is the contact point at q_r = q1 = 0 (Fig. 6.14b), so the circle's centre sits at
  r n with n = (-sin alpha, cos alpha) the slope's normal.
* **plant** (the ``mjx`` plant): body 1 is a planar free body (slide x, slide z, hinge y) with a sphere
  of radius r (at least ``R_MIN``) at its origin, the circle's centre, on an inclinable ground plane
  with friction: rolling, slip and lift-off emerge from contact. ``contact.pinned = true`` (the RWP,
  Fig. 4.3) replaces the free body by a hinge at the contact point.

Design parameters enter the MJX model traced, through ``Model.replace`` (:func:`apply_params`):
body positions, CoMs, masses, inertias, the foot radius, the slope (plane orientation and the q_r
axis), gravity. MJX does not recompute derived fields; see :func:`apply_params` for which ones a
design change touches and why that is harmless or handled.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from skippy_jax._compat import mjx

from skippy_jax.params import Params
from skippy_jax._mjcf import num as _f  # MJCF numbers without float32 noise

R_MIN = 1e-3  # m: the mjx plant's smallest foot sphere (a point foot is a 1 mm ball; Gv moves by
# about -0.207 * 1e-3 = -2e-4 m, 1 % of idp's 0.0218 m, Sec. 6.1.5)
EPS_MASS = 1e-9  # kg: not used by the double pendulum (no massless moving bodies)


class DPGeometry(NamedTuple):
    """Geometry of a double pendulum in the thesis's terms (all m, rad, kg, kg m^2; shape ())."""

    r: jax.Array  # contact radius
    alpha: jax.Array  # slope
    c1x: jax.Array  # body 1 CoM from the circle's centre
    c1y: jax.Array
    L1: jax.Array  # joint 2 above the circle's centre
    c2x: jax.Array  # body 2 CoM from joint 2
    c2y: jax.Array
    m1: jax.Array
    I1: jax.Array
    m2: jax.Array
    I2: jax.Array


def dp_geometry(p: Params, radius=None) -> DPGeometry:
    """Body-1 geometry from the circle's centre (Table 6.1's c1y = 0.25 - r when heights are given)."""
    b1, b2 = p.body1, p.body2
    r = p.contact.radius if radius is None else radius
    if "com_height" in b1:
        c1y = b1.com_height - r
        L1 = b1.joint_height - r
    else:
        c1y, L1 = b1.com_y, b1.length
    return DPGeometry(r=r, alpha=p.contact.slope, c1x=b1.com_x, c1y=c1y, L1=L1, c2x=b2.com_x,
                      c2y=b2.com_y, m1=b1.mass, I1=b1.inertia, m2=b2.mass, I2=b2.inertia)


ARM0 = 1e-6  # kg: armature on the fictitious joint 0 only. On flat ground q0 and q_r are parallel
# slides, so the tree's H is singular and MuJoCo's compiler warns; this diagonal term touches H_00
# alone, which no balance quantity reads (they use H_G01, H_G02, H_G11, H_G12, C_G).


def tree_xml(p: Params) -> str:
    """MJCF of the controller's kinematic tree (joints q0, qr, q1, q2), values from ``p``."""
    g = dp_geometry(p)
    a, r = _f(g.alpha), _f(g.r)
    ARM0_ = ARM0  # noqa: F841
    return f"""<mujoco model="{p.machine}_tree">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(p.sim.dt)}" gravity="0 0 {-_f(p.sim.gravity)}" integrator="RK4"/>
  <worldbody>
    <body name="body1" pos="{-r * np.sin(a)} 0 {r * np.cos(a)}">
      <joint name="q0" type="slide" axis="1 0 0" armature="{ARM0_}"/>
      <joint name="qr" type="slide" axis="{np.cos(a)} 0 {np.sin(a)}"/>
      <joint name="q1" type="hinge" axis="0 -1 0"/>
      <inertial pos="{_f(g.c1x)} 0 {_f(g.c1y)}" mass="{_f(g.m1)}" diaginertia="{_f(g.I1)} {_f(g.I1)} {_f(g.I1)}"/>
      <body name="body2" pos="0 0 {_f(g.L1)}">
        <joint name="q2" type="hinge" axis="0 -1 0"/>
        <inertial pos="{_f(g.c2x)} 0 {_f(g.c2y)}" mass="{_f(g.m2)}" diaginertia="{_f(g.I2)} {_f(g.I2)} {_f(g.I2)}"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def plant_xml(p: Params, *, iterations: int = 1, ls_iterations: int = 8, cone: str = "pyramidal") -> str:
    """MJCF of the ``mjx`` plant: sphere foot (or pin) on an inclinable plane, a motor at q2.

    ``iterations = 1`` is the gradient path (MJX's solver loop is a ``while_loop`` otherwise);
    the pyramidal cone avoids the elliptic cone's NaN gradients (DESIGN.md, Numerics).
    """
    g = dp_geometry(p)
    a, r = _f(g.alpha), max(_f(g.r), R_MIN)
    pinned = bool(p.contact.get("pinned", False))
    mu = _f(p.contact.friction)
    tc, dr = _f(p.contact.timeconst), _f(p.contact.dampratio)
    # heights above the ground are kept when the sphere is larger than r (point foot -> R_MIN)
    c1y = _f(g.c1y) - (r - _f(g.r)) * ("com_height" in p.body1)
    L1 = _f(g.L1) - (r - _f(g.r)) * ("com_height" in p.body1)
    if pinned:
        base = '<joint name="q1" type="hinge" axis="0 -1 0"/>'
        pos = "0 0 0"
        foot = ""
    else:
        base = ('<joint name="x" type="slide" axis="1 0 0"/>\n      <joint name="z" type="slide" axis="0 0 1"/>\n'
                '      <joint name="q1" type="hinge" axis="0 -1 0"/>')
        pos = "0 0 0"
        foot = (f'<geom name="foot" type="sphere" size="{r}" rgba="0.8 0.3 0.3 1" '
                f'friction="{mu} 0.005 0.0001" solref="{tc} {dr}" contype="1" conaffinity="1" mass="0"/>')
    L2 = _f(p.body2.length)
    return f"""<mujoco model="{p.machine}_plant">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(p.sim.dt)}" gravity="0 0 {-_f(p.sim.gravity)}" integrator="Euler"
          iterations="{iterations}" ls_iterations="{ls_iterations}" cone="{cone}" solver="Newton">
    <flag eulerdamp="disable"/>
  </option>
  <visual><global offwidth="800" offheight="600"/></visual>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <geom name="ground" type="plane" size="5 1 0.1" euler="0 {-a} 0" rgba="0.7 0.7 0.7 1"
          friction="{mu} 0.005 0.0001" solref="{tc} {dr}" contype="1" conaffinity="1"/>
    <body name="body1" pos="{pos}">
      {base}
      <inertial pos="{_f(g.c1x)} 0 {c1y}" mass="{_f(g.m1)}" diaginertia="{_f(g.I1)} {_f(g.I1)} {_f(g.I1)}"/>
      {foot}
      <geom name="link1" type="capsule" fromto="0 0 0 0 0 {max(L1, 1e-3)}" size="0.008" contype="0" conaffinity="0" mass="0" rgba="0.2 0.4 0.8 1"/>
      <body name="body2" pos="0 0 {L1}">
        <joint name="q2" type="hinge" axis="0 -1 0"/>
        <inertial pos="{_f(g.c2x)} 0 {_f(g.c2y)}" mass="{_f(g.m2)}" diaginertia="{_f(g.I2)} {_f(g.I2)} {_f(g.I2)}"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0 0 {L2}" size="0.008" contype="0" conaffinity="0" mass="0" rgba="0.2 0.8 0.4 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau2" joint="q2" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
"""


# --------------------------------------------------------------------------------------------
# Traced design parameters -> MJX model
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class DPModel:
    """Static part of a double-pendulum model: the MJX model built from nominal values.

    ``mx`` is the MJX model whose design fields are overwritten by :func:`apply_params` with
    (possibly traced) values; ``kind`` is "tree" or "plant". Equal and hashed by its MJCF text
    (``xml``), so two models built from the same file are one static argument of ``jax.jit``:
    a jitted function of it compiles once per structure, not once per object.
    """

    mj: mujoco.MjModel
    mx: mjx.Model
    kind: str
    pinned: bool
    ground_id: int = -1
    foot_id: int = -1
    xml: str = ""

    def _key(self):
        return (self.kind, self.pinned, self.ground_id, self.foot_id, self.xml)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, DPModel) and (self is other or (bool(self.xml) and self._key() == other._key()))


def _compiled(xml: str) -> tuple[mujoco.MjModel, mjx.Model]:
    """MuJoCo C and MJX models of ``xml``, built once per text and dtype setting (reused)."""
    return _compiled_cached(xml, bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=64)
def _compiled_cached(xml: str, x64: bool) -> tuple[mujoco.MjModel, mjx.Model]:
    mj = mujoco.MjModel.from_xml_string(xml)
    return mj, mjx.put_model(mj)


def build_tree(p: Params) -> DPModel:
    xml = tree_xml(p)
    mj, mx = _compiled(xml)
    return DPModel(mj=mj, mx=mx, kind="tree", pinned=False, xml=xml)


def build_plant(p: Params, **kw) -> DPModel:
    xml = plant_xml(p, **kw)
    mj, mx = _compiled(xml)
    pinned = bool(p.contact.get("pinned", False))
    gid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    fid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "foot")
    return DPModel(mj=mj, mx=mx, kind="plant", pinned=pinned, ground_id=gid, foot_id=fid, xml=xml)


def _quat_y(angle):
    """Quaternion (w, x, y, z) of a rotation by ``angle`` about +y."""
    h = 0.5 * angle
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, jnp.sin(h), z])


def apply_params(model: DPModel, p: Params) -> mjx.Model:
    """The MJX model with the design fields set from ``p`` (traced: vmap/grad flow through).

    Fields set: ``body_pos`` (circle centre, joint 2), ``body_ipos`` (CoMs), ``body_mass``,
    ``body_inertia``, gravity; tree: the q_r axis (slope); plant: the foot sphere's radius and the
    ground plane's orientation (slope). Derived fields MJX does not recompute:
    ``body_subtreemass`` and ``dof_M0`` are not read by the stages used here; the tree model has no
    constraints, so ``body_invweight0``/``dof_invweight0`` are unused there; in the plant they only
    scale the contact's constraint regularisation (solref/solimp softness), and they are taken from
    the model built with the nominal values (exact when the design is the file's, a change of a few
    per cent of softness for a swept radius, not of the rigid-body dynamics).
    """
    g = dp_geometry(p)
    mx = model.mx
    dt = mx.body_pos.dtype
    zero = jnp.zeros((), dt)
    if model.kind == "plant":
        r = jnp.maximum(g.r, R_MIN)
        lift = (g.r - r) if "com_height" in p.body1 else zero  # keep heights above the ground
    else:
        r, lift = g.r, zero
    c1 = jnp.stack([g.c1x, zero, g.c1y + lift])
    c2 = jnp.stack([g.c2x, zero, g.c2y])
    j2 = jnp.stack([zero, zero, g.L1 + lift])
    if model.kind == "tree":
        b1pos = jnp.stack([-r * jnp.sin(g.alpha), zero, r * jnp.cos(g.alpha)])
    else:
        b1pos = jnp.zeros(3, dt)
    body_pos = mx.body_pos.at[1].set(b1pos.astype(dt)).at[2].set(j2.astype(dt))
    body_ipos = mx.body_ipos.at[1].set(c1.astype(dt)).at[2].set(c2.astype(dt))
    body_mass = mx.body_mass.at[1].set(g.m1).at[2].set(g.m2)
    body_inertia = mx.body_inertia.at[1].set(jnp.full(3, g.I1)).at[2].set(jnp.full(3, g.I2))
    grav = jnp.stack([zero, zero, -p.sim.gravity]).astype(dt)
    opt = mx.opt.replace(gravity=grav)
    rep = dict(body_pos=body_pos, body_ipos=body_ipos, body_mass=body_mass, body_inertia=body_inertia,
               opt=opt)
    if model.kind == "tree":
        axis = jnp.stack([jnp.cos(g.alpha), zero, jnp.sin(g.alpha)]).astype(dt)
        rep["jnt_axis"] = mx.jnt_axis.at[1].set(axis)
    elif not model.pinned:
        rep["geom_size"] = mx.geom_size.at[model.foot_id, 0].set(r)
        rep["geom_rbound"] = mx.geom_rbound.at[model.foot_id].set(r)
        rep["geom_quat"] = mx.geom_quat.at[model.ground_id].set(_quat_y(-g.alpha).astype(dt))
    return mx.replace(**rep)
