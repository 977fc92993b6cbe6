"""Skippy 2D as an MJX plant: contact, closed loops, springs and the main motor (thesis Ch.7, App. B).

The ``mjx`` plant of DESIGN.md ("Two plants, one controller model"): the same bodies, frames and
inertials as the controller's tree (:mod:`skippy_jax.skippy.model`), but standing on the ground
through a real contact, with the two loops closed by equality constraints, the leaf springs as
generalized forces and the DCX32L on its ball screw as a MuJoCo actuator. MuJoCo's x-z plane is the
thesis's 2D plane (thesis y = MuJoCo z); every hinge has axis (0, -1, 0), so positive angles are
counter-clockwise as in the thesis.

Bodies and joints (plant dof order; Table 7.1's bodies; frames exactly the tree's, so for the
same toe radius the two models place every point identically):

=====  ============  =============================  =========================================
dof    joint         body (thesis)                  meaning
=====  ============  =============================  =========================================
0, 1   ``x``, ``z``  foot (B4), planar free body    toe-sphere centre: x = q1 + q3, z = q2 + r
2      ``q4``        foot                           foot angle (the rolling q3 = -r q4 and
                                                    slip/lift-off now come from the contact)
3      ``q5``        leg (B5) at P2 on the foot     ankle
4      ``q6``        lever (B6) at P1 on the leg    leg-lever (old model, Fig. 7.12)
5      ``q7``        torso+ (B7) at P0 on the lever lever-torso, the 4-bar input B = pi/2 - q7
6      ``q8``        follower (B8) at P3            torso-follower
7      ``q9``        rocker (B9) at P6              torso-rocker (motor and screw)
8      ``q10``       nut (B10), slide along the     nut travel towards the motor (m)
                     rocker's screw axis
(9)    ``qs``        push rod (main springs only)   push-rod slide relative to the nut (m)
=====  ============  =============================  =========================================

:func:`plant_qpos` / :func:`thesis_q` map between these and the thesis's 10 joints (also on a
slope: contact point (q1, q2), rolling q3 along the plane, centre r along its normal).

Modelling choices
-----------------
* **Toe and ground.** The toe is a sphere of radius ``max(contact.radius, R_MIN)`` centred at the
  foot's frame (the tree's toe-circle centre). The knife edge of Table 7.3 (rtoe = 0) becomes a
  1 mm ball: the robot stands 1 mm higher and rolls on a 1 mm circle (the tree built with
  contact.radius = 1 mm is the exact counterpart; Gv moves by ~1e-3 m, Sec. 6.1.5). Only the
  toe collides (ground plane inclined by ``contact.slope``, friction ``contact.friction``,
  solref (``contact.timeconst``, ``contact.dampratio``), condim 3, pyramidal cone, Newton solver,
  ``iterations`` settable: 1 is the gradient path, DESIGN.md "Numerics").
* **Loops.** The tree is opened at the 4-bar (follower end P4 to P4 on the leg) and at the
  rocker/screw triangle (the nut's coupler point on the screw axis to P5 on the lever), each
  closed by a site-based ``connect`` (a point-on-point constraint is exactly a revolute joint in
  the plane; ``weld`` would over-constrain the rotation). Each connect gives 3 rows, the y row
  identically zero. Both use solref (2 dt = 0.4 ms, 1) and solimp 0.9999 (MuJoCo's maximum
  impedance): with the 1 g bodies in the loops the default impedance lets them sag by mm under
  the motor's load; at 0.9999 the residual is ~1e-6 m over a passive 0.5 s hold (tests) and
  ~2e-4 m at the instant the leg slams into the stretch stop at 24 V.
* **Jdot qvel.** MuJoCo C 4 subtracts the connects' velocity-product term J' qvel from their
  reference acceleration; MJX 3.17 does not. :func:`skippy_step` adds it (``_connect_jdotv``), so
  that MJX and MuJoCo C agree in motion (1e-12 per step) and the loops do not drift through the
  centripetal terms of fast hops.
* **Masses.** Table 7.4's four bodies (foot, leg, lever, torso+) with their CoMs and radii of
  gyration (m rog^2 about all three axes) in the tree's frames. Table 7.4 lumps the rocker (with
  the motor and screw) and the nut (with push rods, springs, coupler) into torso+ and gives the
  follower nothing; the plant gives each of follower, rocker, nut (and the push rod) ``AUX_MASS``
  = 1 g plus ``dyn.*_m`` (default 0), inertia m (0.03 m)^2, CoMs as the tree's (rocker at P6, nut
  at its centre d6nut from P6). Not split out of torso+: the thesis gives no split. 1 g (not the
  tree's 1e-9 kg) keeps the constrained problem well conditioned (float32 rollouts too); it adds
  3 g (4 g with main springs) to 5.472 kg and moves the balanced lean by 1e-4 rad.
* **Motor.** A ``general`` actuator on q10: gear = 2 pi/lead (1570.8 rad/m), ``gainprm[0] =
  eta kt/R``, ``biasprm[2] = -eta kt ke/R`` (ke = kt), so the nut force is
  G eta (kt/R)(V - ke G q10'), exactly ``motor.motor_outputs`` without friction. The screw's
  efficiency multiplies the motor torque (gain and bias) rather than the gear, so the back-EMF
  sees the true motor speed G q10'. ``ctrl`` is the voltage, ``ctrlrange`` +-battery; the
  driver's current limit is ``forcerange`` +-eta kt i_max (a hard clip: zero gradient while
  saturated). The rotor inertia reflected through the screw is ``dof_armature`` of q10:
  J G^2 = 7.28e-6 * 1570.8^2 = 17.96 kg. Motor friction/stiction is not modelled here.
* **Ankle spring.** Between P8 (leg) and P9 (foot): :func:`passive_forces` takes L = |P8 - P9|
  and w = dL/dq = (J_P8 - J_P9)^T u from MJX's point Jacobians (``mjx.jac``), and adds
  F(L, w . qvel) w to ``qfrc_applied`` (:func:`skippy_jax.physics.springs.force`, hysteresis through
  L'). With Table 7.3's P8/P9 and Table 7.2's L_R the spring is 1.6 % in tension at q5 = 0; the
  robot's weight turns the ankle to q5 = 0.189 rad at q10 = 0.048 m (209 N, 1.9 % compression).
  The thesis treats q5 as ~0 while balancing: a preload or ankle stop not in the tables would
  explain the difference.
* **Main springs** (``springs.main_enabled = true``, static): the push rods (with the coupler)
  become a body sliding on the nut along the screw axis (``qs``); the main-spring force law,
  ``springs.main_n`` in parallel, acts on qs with length L_R + qs (qs < 0 compresses: the nut
  pulls P5 towards the motor through the springs, Fig. B.2). The thesis's nut travel is then
  q10 + qs. Rigid links otherwise (no qs).
* **End stops.** The 4-bar's bar4_Bmin/Bmax as limits of the lever-torso hinge,
  q7 in [pi/2 - bar4_Bmax, pi/2 - bar4_Bmin] (q10 ~0 to 0.1424 m), same solref/solimp as the
  loops. The nut's own travel (kine.q10_min/max, an estimate) is not limited.
* **Step.** :func:`skippy_step` is ``mjx.step`` with one stage inserted: the spring forces,
  evaluated after ``fwd_position`` at the current configuration (no second kinematics pass), and
  the Jdot qvel term after ``fwd_velocity``. Integrators: Euler (default, eulerdamp disabled) or
  implicitfast; RK4 would re-run ``forward`` without the springs and is refused.
* **Start.** :func:`skippy_init` / :func:`static_equilibrium`: dependent joints from
  :func:`hopper_gq`, toe on the plane at the origin, and a true static equilibrium by Newton on the
  potential energy (gravity + springs; the rolling contact does no work): the lean puts the CoM
  above the contact point (balanced_q's condition), the ankle spring carries the weight, the main
  springs the linkage load; ``ctrl`` is the voltage that holds the nut (2.09 V at q10 = 0.048 m,
  231 N). Agrees with ``skippy.model.balanced_q`` at the same ankle angle to 1e-4 rad.

Design parameters and MJX's derived fields
------------------------------------------
:func:`plant_model` writes every number of the MJCF that comes from ``p`` into the MJX model
(traced: vmap and grad flow into them): body_pos/quat/ipos/mass/inertia, site_pos, jnt_range (q7),
toe geom_size/rbound, geom_friction/solref, ground geom_quat, dof_armature, the actuator's
gear/gainprm/biasprm/ctrlrange/forcerange, gravity, timestep. The springs need no model field
(:func:`passive_forces` reads ``p``). MJX never recomputes the derived fields; they stay those of
the nominal build (``build_skippy_plant(p)``), and a design change touches:

* masses, inertias, CoMs (``dyn.*``), geometry (``kine.*``) and the armature (``motor.rotor_inertia``,
  ``motor.lead``): ``body_invweight0`` (the connects' and the contact's regularisation R, i.e. their
  softness; with solimp 0.9999 the loops' R is 1e-4 of it, so a stale value changes the sag, not
  the rigid-body dynamics) and ``dof_invweight0`` (the q7 stop's softness). ``body_subtreemass``
  (only ``subtree_vel``, i.e. sensors: none here), ``dof_M0`` and ``actuator_acc0`` (muscles only)
  are not read by the stages this plant runs. Rebuild the plant for a design far from nominal.
* geometry (``kine.*``) also: the visual capsules' geom_pos/size/rbound (no collisions, no
  broadphase: harmless); ``eq_data`` is not used (the connects are site-based, sites are read
  directly); ``qpos0`` (open-loop zero, used only by resets).
* toe radius: geom_size and geom_rbound of the toe are written; nothing else depends on it.
* ``sim.dt``: the loops' solref time constant is fixed in the MJCF at build time (2 dt); MJX
  clamps it to >= 2 dt of a traced timestep (refsafe).
* structure is static: ``springs.main_enabled``, ``springs.*_n``, ``iterations``, ``cone``,
  ``integrator``.

Example::

    p = skippy_jax.load("models/skippy2d.toml")
    plant = build_skippy_plant(p)
    d = skippy_init(plant, p, 0.048)             # balanced, springs loaded, ctrl = holding volts
    step = jax.jit(skippy_step, static_argnums=0)
    d = step(plant, p, d, d.ctrl[0])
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
from mujoco.mjx._src import solver as _solver
from mujoco.mjx._src import support as _support
from skippy_jax.dp.model import R_MIN
from skippy_jax.physics import mjx_planar as MP
from skippy_jax.physics import springs as sp
from skippy_jax.physics.motor import screw_gear
from skippy_jax.skippy.kinematics import hopper_gq_checked
from skippy_jax.params import Params
from skippy_jax.physics.balance import mass_center
from skippy_jax.physics.planar import rotate
from skippy_jax.skippy.model import EPS_ROG, loop_points, tree_geometry
from skippy_jax._mjcf import num as _f, xz as _xyz  # MJCF numbers without float32 noise

__all__ = [
    "R_MIN", "AUX_MASS", "AUX_ROG", "LOOP_TIMECONST", "SkippyPlant", "skippy_plant_xml",
    "STEPS", "build_skippy_plant", "plant_model", "motor_constants", "ankle_spring", "main_spring",
    "ankle_length", "passive_forces", "skippy_step", "skippy_init", "static_equilibrium",
    "Equilibrium", "plant_qpos", "thesis_q", "loop_residual", "reflected_mass",
]

# R_MIN (m): smallest toe sphere; the knife edge (rtoe = 0) becomes a 1 mm ball, as the double
# pendulums' point foot (one number: skippy_jax.dp.model.R_MIN)
AUX_MASS = 1e-3  # kg: follower, rocker, nut (and push rod) on top of dyn.*_m (see module doc)
AUX_ROG = EPS_ROG  # m: their radius of gyration (0.03 m, as the tree's epsilon bodies)
LOOP_TIMECONST = None  # s: solref time constant of the loops and end stops; None = 2 sim.dt
LOOP_SOLIMP = "0.9999 0.9999 0.001"  # impedance of the loop closures and end stops (MuJoCo's max)

# plant bodies in MuJoCo body order (id = index + 1; 0 is the world); "rod" only with main springs
_BODIES = ("foot", "leg", "lever", "torso", "follower", "rocker", "nut", "rod")


def _quat_about_minus_y(angle):
    """Quaternion (w, x, y, z) of a rotation by ``angle`` (rad) about -y (CCW in the x-z view)."""
    h = 0.5 * jnp.asarray(angle)
    z = jnp.zeros_like(h)
    return jnp.stack([jnp.cos(h), z, -jnp.sin(h), z])


# --------------------------------------------------------------------------------------------
# Design numbers (traced when p is)
# --------------------------------------------------------------------------------------------


class MotorConstants(NamedTuple):
    """The main motor as MuJoCo actuator numbers (each shape ())."""

    gear: jax.Array  # rad/m: motor angle per nut travel, 2 pi / lead
    gain: jax.Array  # N m/V: gainprm[0] = eta kt / R (motor-shaft torque per volt)
    bias_v: jax.Array  # N m s/rad: biasprm[2] = -eta kt ke / R (back-EMF, per motor rad/s)
    force_limit: jax.Array  # N m: forcerange = eta kt i_max (the driver's current limit)
    armature: jax.Array  # kg: rotor inertia reflected to the nut, J (2 pi / lead)^2
    battery: jax.Array  # V: ctrlrange = +-battery


def motor_constants(p: Params) -> MotorConstants:
    """DCX32L + BSSC1004 ball screw (Sec. 7.1.8) as MuJoCo actuator numbers (see module doc)."""
    m = p.motor
    gear = screw_gear(m.lead)
    ke = m.kt  # SI units: back-EMF constant (V s/rad) = torque constant (N m/A)
    return MotorConstants(gear=gear, gain=m.efficiency * m.kt / m.R,
                          bias_v=-m.efficiency * m.kt * ke / m.R,
                          force_limit=m.efficiency * m.kt * m.current_limit,
                          armature=m.rotor_inertia * gear**2, battery=m.battery)


def reflected_mass(p: Params) -> jax.Array:
    """Rotor inertia reflected to the nut, kg: J (2 pi / lead)^2 (17.96 kg for the DCX32L)."""
    return motor_constants(p).armature


def ankle_spring(p: Params) -> sp.LeafSpring:
    """The ankle leaf spring of Table 7.2 (``springs.ankle_*``), between P8 (leg) and P9 (foot)."""
    s = p.springs
    return sp.LeafSpring(L_R=s.ankle_L_R, theta=s.ankle_theta, F25=s.ankle_F25, F_H=s.ankle_F_H,
                         n_parallel=int(s.ankle_n))


def main_spring(p: Params) -> sp.LeafSpring:
    """The main springs of Table 7.2 (``springs.main_*``, ``main_n`` in parallel)."""
    s = p.springs
    return sp.LeafSpring(L_R=s.main_L_R, theta=s.main_theta, F25=s.main_F25, F_H=s.main_F_H,
                         n_parallel=int(s.main_n))


class _Design(NamedTuple):
    """Every number of the MJCF that comes from ``p`` (thesis 2D (x, y), m, rad, kg)."""

    r: jax.Array  # m: toe sphere radius max(rtoe, R_MIN)
    pos: jax.Array  # (8, 2): body frames in their parents (foot: 0, rod: 0)
    rot: jax.Array  # (8,): body frame rotations (CCW)
    com: jax.Array  # (8, 2)
    mass: jax.Array  # (8,)
    inertia: jax.Array  # (8,)
    sites: dict  # name -> (body, (2,))
    q7_range: jax.Array  # (2,): lever-torso hinge limits from bar4_Bmax, bar4_Bmin


def _design(p: Params) -> _Design:
    g = tree_geometry(p)  # the controller tree's frames: the plant uses the same ones
    k, dyn = p.kine, p.dyn
    z = jnp.zeros_like(k.d01)
    r = jnp.maximum(p.contact.radius, R_MIN)
    # tree bodies B4..B10 -> plant foot..nut; the foot is the free body (its frame at the toe
    # circle's centre); the push rod (main springs) sits at the nut's origin
    pos = jnp.concatenate([jnp.zeros((1, 2)), g.pos[4:], jnp.zeros((1, 2))]).astype(z.dtype)
    rot = jnp.concatenate([z[None], g.rot[4:], z[None]])
    aux = jnp.asarray(AUX_MASS, z.dtype)
    mf, mr, mn = dyn.follower_m + aux, dyn.rocker_m + aux, dyn.nut_m + aux
    mass = jnp.stack([dyn.foot_m, dyn.leg_m, dyn.lever_m, dyn.torso_m, mf, mr, mn, aux])
    com = jnp.concatenate([g.com[3:], jnp.zeros((1, 2), z.dtype)])  # rod: CoM at its origin
    r2 = AUX_ROG**2
    inertia = jnp.stack([dyn.foot_m * dyn.foot_rog**2, dyn.leg_m * dyn.leg_rog**2,
                         dyn.lever_m * dyn.lever_rog**2, dyn.torso_m * dyn.torso_rog**2,
                         mf * r2, mr * r2, mn * r2, aux * r2])
    sites = dict(loop_points(p))
    q7_range = jnp.stack([jnp.pi / 2 - k.bar4_Bmax, jnp.pi / 2 - k.bar4_Bmin])
    return _Design(r=r, pos=pos, rot=rot, com=com, mass=mass, inertia=inertia, sites=sites,
                   q7_range=q7_range)


def plant_sites(D: _Design, main_springs: bool) -> dict:
    """The MJCF's sites: name -> (body, body-frame xy); the loop points of the tree, with the
    screw's coupler point P5_nut on the push rod when the main springs are in."""
    sites = dict(D.sites)
    if main_springs:
        sites["P5_nut"] = ("rod", sites["P5_nut"][1])
    return sites


# --------------------------------------------------------------------------------------------
# MJCF
# --------------------------------------------------------------------------------------------


def skippy_plant_xml(p: Params, *, iterations: int = 1, ls_iterations: int = 8,
                     cone: str = "pyramidal", integrator: str = "Euler",
                     tolerance: float = 1e-8, loop_timeconst: float | None = LOOP_TIMECONST) -> str:
    """MJCF (a string) of the Skippy 2D plant built from ``p`` (skippy2d); see the module doc.

    ``iterations = 1`` is the gradient path; ``cone`` must stay "pyramidal" there (DESIGN.md).
    ``springs.main_enabled`` (static) adds the push-rod slide ``qs`` with the main springs.
    """
    if p.kind != "skippy2d":
        raise ValueError(f"skippy_plant_xml needs a skippy2d model, got kind = {p.kind!r}")
    if iterations < 1:
        raise ValueError(f"iterations = {iterations} is out of range: must be an integer >= 1")
    if cone not in ("pyramidal", "elliptic"):
        raise ValueError(f"cone = {cone!r} is not allowed: one of 'pyramidal', 'elliptic'")
    main = bool(p.springs.main_enabled)
    for spring in (ankle_spring(p),) + ((main_spring(p),) if main else ()):
        sp.validate_spring(L_R=spring.L_R, theta=spring.theta, F25=spring.F25, F_H=spring.F_H,
                           n_parallel=spring.n_parallel)
    if loop_timeconst is None:
        loop_timeconst = 2.0 * _f(p.sim.dt)
    D = _design(p)
    pos, rot, com = np.asarray(D.pos), np.asarray(D.rot), np.asarray(D.com)
    mass, inertia = np.asarray(D.mass), np.asarray(D.inertia)
    r = _f(D.r)
    k = p.kine
    mu = _f(p.contact.friction)
    tc, dr = _f(p.contact.timeconst), _f(p.contact.dampratio)
    a = _f(p.contact.slope)
    mc = motor_constants(p)
    q7lo, q7hi = (_f(x) for x in np.asarray(D.q7_range))
    sites = plant_sites(D, main)
    by_body: dict[str, list[str]] = {}
    for name, (body, xy) in sites.items():
        by_body.setdefault(body, []).append(
            f'<site name="{name}" pos="{_xyz(xy)}" size="0.004" rgba="1 0.6 0 1"/>')
    seg = {
        "foot": [((0.0, 0.0), (0.0, _f(k.d2toe)))],
        "leg": [((0.0, 0.0), (-_f(k.p2x), -_f(k.p2y)))],
        "lever": [((0.0, 0.0), (0.0, _f(k.d01))),
                  ((0.0, _f(k.d01)), tuple(np.asarray(sites["P5_lever"][1])))],
        "torso": [((0.0, 0.0), (_f(k.p7x), _f(k.p7y))), ((0.0, 0.0), (_f(k.p3x), _f(k.p3y)))],
        "follower": [((0.0, 0.0), tuple(np.asarray(sites["P4_follower"][1])))],
        "rocker": [((0.0, 0.0), (_f(0.17 - k.d56), 0.0))],  # in the parameters' dtype (no float64 digits of a float32 sum)
    }
    hinge = 'type="hinge" axis="0 -1 0"'
    joint = {
        "leg": f'<joint name="q5" {hinge}/>',
        "lever": f'<joint name="q6" {hinge}/>',
        "torso": f'<joint name="q7" {hinge} limited="true" range="{q7lo!r} {q7hi!r}" '
                 f'solreflimit="{loop_timeconst!r} 1" solimplimit="{LOOP_SOLIMP}"/>',
        "follower": f'<joint name="q8" {hinge}/>',
        "rocker": f'<joint name="q9" {hinge}/>',
        "nut": f'<joint name="q10" type="slide" axis="1 0 0" armature="{_f(mc.armature)!r}"/>',
        "rod": '<joint name="qs" type="slide" axis="1 0 0"/>',
    }

    def body_open(i: int, ind: str) -> str:
        name = _BODIES[i]
        lines = [f'{ind}<body name="{name}" pos="{_xyz(pos[i])}" axisangle="0 -1 0 {_f(rot[i])!r}">']
        if name == "foot":
            lines += [f'{ind}  <joint name="x" type="slide" axis="1 0 0"/>',
                      f'{ind}  <joint name="z" type="slide" axis="0 0 1"/>',
                      f'{ind}  <joint name="q4" {hinge}/>',
                      f'{ind}  <geom name="toe" type="sphere" size="{r!r}" condim="3" '
                      f'friction="{mu!r} 0.005 0.0001" solref="{tc!r} {dr!r}" rgba="0.8 0.3 0.3 1"/>']
        else:
            lines.append(f"{ind}  {joint[name]}")
        lines.append(f'{ind}  <inertial pos="{_xyz(com[i])}" mass="{_f(mass[i])!r}" '
                     f'diaginertia="{_f(inertia[i])!r} {_f(inertia[i])!r} {_f(inertia[i])!r}"/>')
        for s0, s1 in seg.get(name, []):
            lines.append(f'{ind}  <geom type="capsule" fromto="{_xyz(s0)} {_xyz(s1)}" size="0.006" '
                         f'contype="0" conaffinity="0" group="1" rgba="0.2 0.4 0.8 1"/>')
        if name == "nut":
            lines.append(f'{ind}  <geom type="sphere" pos="{_xyz(sites["nut_centre"][1])}" size="0.012" '
                         f'contype="0" conaffinity="0" group="1"/>')
        lines += [f"{ind}  {s}" for s in by_body.get(name, [])]
        return "\n".join(lines)

    ind = "    "
    parts = [body_open(0, ind), body_open(1, ind + "  "), body_open(2, ind + "    "),
             body_open(3, ind + "      "),
             body_open(4, ind + "        ") + f"\n{ind}        </body>",
             body_open(5, ind + "        "), body_open(6, ind + "          ")]
    if main:
        parts.append(body_open(7, ind + "            ") + f"\n{ind}            </body>")
    parts += [f"{ind}          </body>", f"{ind}        </body>", f"{ind}      </body>",
              f"{ind}    </body>", f"{ind}  </body>", f"{ind}</body>"]
    bodies = "\n".join(parts)
    eq = f'solref="{loop_timeconst!r} 1" solimp="{LOOP_SOLIMP}"'
    return f"""<mujoco model="{p.machine}_plant">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(p.sim.dt)!r}" gravity="0 0 {-_f(p.sim.gravity)!r}" integrator="{integrator}"
          iterations="{int(iterations)}" ls_iterations="{int(ls_iterations)}" tolerance="{tolerance!r}"
          cone="{cone}" solver="Newton">
    <flag eulerdamp="disable"/>
  </option>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <geom name="ground" type="plane" size="5 1 0.1" euler="0 {-a!r} 0" rgba="0.7 0.7 0.7 1"
          condim="3" friction="{mu!r} 0.005 0.0001" solref="{tc!r} {dr!r}"/>
{bodies}
  </worldbody>
  <equality>
    <connect name="bar4" site1="P4_follower" site2="P4_leg" {eq}/>
    <connect name="screw" site1="P5_nut" site2="P5_lever" {eq}/>
  </equality>
  <contact>
    <exclude body1="foot" body2="leg"/>
  </contact>
  <actuator>
    <general name="main_motor" joint="q10" gear="{_f(mc.gear)!r}" gaintype="fixed"
             gainprm="{_f(mc.gain)!r}" biastype="affine" biasprm="0 0 {_f(mc.bias_v)!r}"
             ctrllimited="true" ctrlrange="{-_f(mc.battery)!r} {_f(mc.battery)!r}"
             forcelimited="true" forcerange="{-_f(mc.force_limit)!r} {_f(mc.force_limit)!r}"/>
  </actuator>
</mujoco>
"""


# --------------------------------------------------------------------------------------------
# The static model and the traced design fields
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class SkippyPlant:
    """Static part of the Skippy plant: the compiled model (nominal numbers) and its indices.

    ``mx`` holds the structure and the nominal values; :func:`plant_model` overwrites its design
    fields with (possibly traced) values from a :class:`Params`. Equal and hashed by its MJCF text, so
    it is a static argument of ``jax.jit`` that compiles once per structure.
    """

    mj: mujoco.MjModel
    mx: mjx.Model
    main_springs: bool  # springs.main_enabled: push-rod slide qs with the main springs
    qpos: dict  # joint name -> qpos address
    dof: dict  # joint name -> dof address
    body: dict  # body name -> body id
    site: dict  # site name -> site id
    toe: int  # toe geom id
    ground: int  # ground geom id
    eq: tuple  # (bar4, screw) equality ids
    integrator: str  # "Euler" or "implicitfast"
    xml: str = ""  # the MJCF it was compiled from: equality and hash (one jit per structure)
    step: str = "mjx"  # skippy_step's implementation: "mjx" (mjx.step) or "planar" (skippy.planar)

    def __hash__(self):
        return hash((self.xml, self.integrator, self.main_springs, self.step))

    def __eq__(self, other):
        return isinstance(other, SkippyPlant) and (self is other or (
            bool(self.xml) and (self.xml, self.integrator, self.main_springs, self.step)
            == (other.xml, other.integrator, other.main_springs, other.step)))


STEPS = ("mjx", "planar")  # skippy_step's implementations (build_skippy_plant's ``step``)


def build_skippy_plant(p: Params, step: str | None = None, **kw) -> SkippyPlant:
    """Compile :func:`skippy_plant_xml` (``kw`` go there) and put it on the device with MJX.

    ``step`` chooses :func:`skippy_step`'s implementation: ``"mjx"`` (``mjx.step`` with the
    springs and the loops' J' qvel term) or ``"planar"`` (:func:`skippy_jax.skippy.planar.planar_step`:
    the same model, MJX's solver and integrator, the kinematics in closed planar form; the same
    result to round-off, fewer operations: README "GPU benchmarks"; Euler only). None: the model's
    ``sim.plant_step`` (default "mjx"; ``--set sim.plant_step=planar`` on the command line).
    """
    if step is None:
        step = p.sim.plant_step
    if step not in STEPS:
        raise ValueError(f"step = {step!r} is not allowed: one of {', '.join(map(repr, STEPS))}")
    integrator = kw.get("integrator", "Euler")
    if integrator not in ("Euler", "implicitfast"):
        raise ValueError(f"integrator = {integrator!r} is not allowed: one of 'Euler', 'implicitfast' "
                         "(RK4 would evaluate the spring forces at the first stage only)")
    if step == "planar" and integrator != "Euler":
        raise ValueError(f"integrator = {integrator!r} is not allowed with step = 'planar': 'Euler' only")
    xml = skippy_plant_xml(p, **kw)
    plant = _build_cached(xml, integrator, bool(p.springs.main_enabled), bool(jax.config.jax_enable_x64))
    return plant if step == "mjx" else dataclasses.replace(plant, step=step)


@functools.lru_cache(maxsize=16)
def _build_cached(xml: str, integrator: str, main_springs: bool, x64: bool) -> SkippyPlant:
    """One compiled plant per MJCF text and dtype setting (reused across runs)."""
    mj = mujoco.MjModel.from_xml_string(xml)
    name = lambda t, i: mujoco.mj_id2name(mj, t, i)  # noqa: E731
    J, B, S, G = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE,
                  mujoco.mjtObj.mjOBJ_GEOM)
    qpos = {name(J, j): int(mj.jnt_qposadr[j]) for j in range(mj.njnt)}
    dof = {name(J, j): int(mj.jnt_dofadr[j]) for j in range(mj.njnt)}
    body = {name(B, b): b for b in range(mj.nbody)}
    site = {name(S, s): s for s in range(mj.nsite)}
    toe, ground = (mujoco.mj_name2id(mj, G, n) for n in ("toe", "ground"))
    eq = tuple(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_EQUALITY, n) for n in ("bar4", "screw"))
    # _connect_jdotv relies on MJX putting these two connects' rows first, in this order
    assert eq == (0, 1) and all(mj.eq_type == mujoco.mjtEq.mjEQ_CONNECT), (eq, mj.eq_type)
    return SkippyPlant(mj=mj, mx=mjx.put_model(mj), main_springs=main_springs,
                       qpos=qpos, dof=dof, body=body, site=site, toe=toe, ground=ground, eq=eq,
                       integrator=integrator, xml=xml)


def plant_model(plant: SkippyPlant, p: Params) -> mjx.Model:
    """The MJX model with every design field set from ``p`` (traced: vmap/grad flow through).

    Fields written (see the module doc for the derived fields MJX does not recompute):
    ``body_pos``, ``body_quat``, ``body_ipos``, ``body_mass``, ``body_inertia``, ``site_pos``,
    ``jnt_range`` (q7 end stops), ``geom_size``/``geom_rbound`` (toe), ``geom_friction``,
    ``geom_solref`` and ``geom_quat`` (ground slope), ``dof_armature`` (q10), the actuator's
    ``gear``, ``gainprm``, ``biasprm``, ``ctrlrange``, ``forcerange``, ``opt.gravity``,
    ``opt.timestep``. With the file's own values it reproduces the compiled model exactly.
    """
    mx = plant.mx
    dt = mx.body_pos.dtype
    D = _design(p)
    nb = mx.nbody - 1  # bodies after the world: 7 (rigid links) or 8 (main springs)
    zero = jnp.zeros((), dt)

    def v3(xy):
        xy = jnp.asarray(xy, dt)
        return jnp.stack([xy[..., 0], jnp.zeros_like(xy[..., 0]), xy[..., 1]], axis=-1)

    body_pos = mx.body_pos.at[1:].set(v3(D.pos[:nb]))
    body_quat = mx.body_quat.at[1:].set(jax.vmap(_quat_about_minus_y)(D.rot[:nb].astype(dt)))
    body_ipos = mx.body_ipos.at[1:].set(v3(D.com[:nb]))
    body_mass = mx.body_mass.at[1:].set(D.mass[:nb].astype(dt))
    body_inertia = mx.body_inertia.at[1:].set(jnp.repeat(D.inertia[:nb, None], 3, 1).astype(dt))
    site_pos = mx.site_pos
    for nm, (_, xy) in D.sites.items():
        site_pos = site_pos.at[plant.site[nm]].set(v3(xy))
    j7 = mujoco.mj_name2id(plant.mj, mujoco.mjtObj.mjOBJ_JOINT, "q7")
    jnt_range = mx.jnt_range.at[j7].set(D.q7_range.astype(dt))
    mu = jnp.asarray(p.contact.friction, dt)
    fr = jnp.stack([mu, jnp.asarray(0.005, dt), jnp.asarray(0.0001, dt)])
    sr = jnp.stack([p.contact.timeconst, p.contact.dampratio]).astype(dt)
    geom_friction = mx.geom_friction.at[plant.toe].set(fr).at[plant.ground].set(fr)
    geom_solref = mx.geom_solref.at[plant.toe].set(sr).at[plant.ground].set(sr)
    r = D.r.astype(dt)
    geom_size = mx.geom_size.at[plant.toe, 0].set(r)
    geom_rbound = mx.geom_rbound.at[plant.toe].set(r)
    # ground plane: euler="0 -a 0" = rotation by -a about +y = rotation by a about -y
    geom_quat = mx.geom_quat.at[plant.ground].set(_quat_about_minus_y(p.contact.slope).astype(dt))
    mc = motor_constants(p)
    dof_armature = mx.dof_armature.at[plant.dof["q10"]].set(mc.armature.astype(dt))
    vb, fl = mc.battery.astype(dt), mc.force_limit.astype(dt)
    rep = dict(
        body_pos=body_pos, body_quat=body_quat, body_ipos=body_ipos, body_mass=body_mass,
        body_inertia=body_inertia, site_pos=site_pos, jnt_range=jnt_range,
        geom_friction=geom_friction, geom_solref=geom_solref, geom_size=geom_size,
        geom_rbound=geom_rbound, geom_quat=geom_quat, dof_armature=dof_armature,
        actuator_gear=mx.actuator_gear.at[0, 0].set(mc.gear.astype(dt)),
        actuator_gainprm=mx.actuator_gainprm.at[0, 0].set(mc.gain.astype(dt)),
        actuator_biasprm=mx.actuator_biasprm.at[0, 2].set(mc.bias_v.astype(dt)),
        actuator_ctrlrange=mx.actuator_ctrlrange.at[0].set(jnp.stack([-vb, vb])),
        actuator_forcerange=mx.actuator_forcerange.at[0].set(jnp.stack([-fl, fl])),
        opt=mx.opt.replace(gravity=jnp.stack([zero, zero, -jnp.asarray(p.sim.gravity, dt)]),
                           timestep=jnp.asarray(p.sim.dt, dt)),
    )
    return mx.replace(**rep)


# --------------------------------------------------------------------------------------------
# Springs as generalized forces
# --------------------------------------------------------------------------------------------


def ankle_length(plant: SkippyPlant, d: mjx.Data):
    """Ankle-spring length L = |P8 - P9| (m) and w = dL/dq (nv,) from the point Jacobians.

    ``d`` must hold the kinematics of its ``qpos`` (``site_xpos``, ``cdof``, ``subtree_com``:
    :func:`mujoco.mjx.kinematics` then :func:`mujoco.mjx.com_pos`). L'(t) = w . qvel.
    """
    m = plant.mx
    p8, p9 = d.site_xpos[plant.site["P8"]], d.site_xpos[plant.site["P9"]]
    j8, _ = mjx.jac(m, d, p8, plant.body["leg"])
    j9, _ = mjx.jac(m, d, p9, plant.body["foot"])
    delta = p8 - p9
    # gradient safety: |P8 - P9| is ~0.2 m for any reachable ankle angle; the floor only keeps
    # sqrt and the division finite (and their gradients) for a degenerate geometry
    L = jnp.sqrt(jnp.maximum(delta @ delta, 1e-12))
    w = (j8 - j9) @ (delta / L)
    return L, w


def passive_forces(plant: SkippyPlant, p: Params, d: mjx.Data) -> jax.Array:
    """Generalized spring forces (nv,) for ``qfrc_applied``: the ankle spring and the main springs.

    Ankle (Table 7.2 "Ankle", ``springs.ankle_n`` in parallel) between P8 (leg) and P9 (foot):
    qfrc = F(L, L') w with F = :func:`skippy_jax.physics.springs.force` (> 0 in compression, hysteresis
    through L'), L = |P8 - P9| and w = dL/dq = (J_P8 - J_P9)^T u (point Jacobians, u the unit
    vector P9 -> P8): the generalized force of a pair of equal and opposite forces F u, -F u.
    Main springs (``springs.main_enabled``): F(L_R + qs, qs') on the push-rod slide qs.
    ``d`` must hold the kinematics of its qpos (see :func:`ankle_length`).
    """
    L, w = ankle_length(plant, d)
    Ld = w @ d.qvel
    qfrc = sp.force(ankle_spring(p), L, Ld) * w
    if plant.main_springs:
        ms = main_spring(p)
        i, j = plant.qpos["qs"], plant.dof["qs"]
        qfrc = qfrc.at[j].add(sp.force(ms, ms.L_R + d.qpos[i], d.qvel[j]))
    return qfrc.astype(d.qvel.dtype)


def _positions(mx: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Kinematics and CoM stages at d.qpos (what point Jacobians need)."""
    return mjx.com_pos(mx, mjx.kinematics(mx, d))


def _connect_jdotv(plant: SkippyPlant, mx: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Subtract Jdot qvel from the connect rows' reference acceleration (``efc_aref``).

    A connect holds p1 - p2 = 0, whose second derivative is J qacc + Jdot qvel; MuJoCo C (4.0.1
    here; ``mj_Jdotv`` in ``mj_referenceConstraint``) asks J qacc = aref - Jdot qvel, MJX 3.17
    only J qacc = aref, which lets the loops drift by the velocity-product (centripetal) terms in
    fast motion and makes MJX and C differ whenever the mechanism moves. The connects' rows are
    the first 3 * 2 of MJX's constraint rows (``make_constraint`` puts connects first). Needs
    ``cvel``/``cdof_dot`` (after ``fwd_velocity``).
    """
    aref = d._impl.efc_aref  # MJX 3.17 keeps the constraint rows in the JAX implementation data
    for k, (s1, s2) in enumerate((("P4_follower", "P4_leg"), ("P5_nut", "P5_lever"))):
        i1, i2 = plant.site[s1], plant.site[s2]
        b1, b2 = int(plant.mj.site_bodyid[i1]), int(plant.mj.site_bodyid[i2])
        jd1, _ = _support.jac_dot(mx, d, d.site_xpos[i1], b1)
        jd2, _ = _support.jac_dot(mx, d, d.site_xpos[i2], b2)
        aref = aref.at[3 * k:3 * k + 3].add(-(d.qvel @ jd1 - d.qvel @ jd2))
    return d.tree_replace({"_impl.efc_aref": aref})


def skippy_step(plant: SkippyPlant, p: Params, d: mjx.Data, voltage, nut_force=None, *,
                latency_bound: bool = False) -> mjx.Data:
    """One physics step of ``p.sim.dt``: main-motor voltage (V) to ``ctrl``, springs to
    ``qfrc_applied``, forward dynamics, integration. MJX's ``step`` with one stage inserted.

    The spring forces need the kinematics of the current qpos, which ``fwd_position`` computes
    anyway (the data a step returns holds the previous configuration's), so they are evaluated
    between ``fwd_position`` and ``fwd_velocity``; everything else is ``mjx.forward`` and the
    model's integrator (Euler or implicitfast; RK4 would re-run ``forward`` without the springs).
    ``nut_force`` (N, traced; None: none) is added on the nut's dof q10 (the motor's extra
    friction of :func:`skippy_jax.signals.faults.friction_profile` through the screw).
    With a plant built with ``step="planar"`` the step is :func:`skippy_jax.skippy.planar.planar_step`
    (the same result to round-off). ``latency_bound`` (static) says the step is traced into a
    program of one trajectory (the pushes of the gradient path): on a GPU its solver's line search
    is then written out, otherwise a loop (:func:`skippy_jax.physics.mjx_planar.linesearch_loop`,
    the same values); on a CPU both are written out.
    """
    loop = plant.step == "planar" and not latency_bound and MP.target_platform() != "cpu"
    return _skippy_step(plant, p, d, voltage, nut_force, loop)


@functools.partial(jax.jit, static_argnums=(0, 5))
def _skippy_step(plant: SkippyPlant, p: Params, d: mjx.Data, voltage, nut_force, loop: bool) -> mjx.Data:
    """:func:`skippy_step`, jitted with the line search's form (``loop``) static: one trace per
    form actually used (on a CPU one, whatever ``latency_bound`` says)."""
    if plant.step == "planar":
        from skippy_jax.skippy.planar import planar_step

        with MP.linesearch_loop(loop):
            return planar_step(plant, p, d, voltage, nut_force)
    mx = plant_model(plant, p)
    d = d.replace(ctrl=jnp.reshape(voltage, (1,)).astype(d.ctrl.dtype))
    d = mjx.fwd_position(mx, d)  # kinematics, CoM, inertia, contact, constraint rows
    qf = passive_forces(plant, p, d)  # ankle (and main) springs
    if nut_force is not None:
        qf = qf.at[plant.dof["q10"]].add(jnp.asarray(nut_force, qf.dtype))
    d = d.replace(qfrc_applied=qf)
    d = mjx.fwd_velocity(mx, d)
    d = _connect_jdotv(plant, mx, d)  # the loops' velocity-product term, as MuJoCo C 4
    d = mjx.fwd_actuation(mx, d)  # DC motor: gain * V + bias * (gear * q10')
    d = mjx.fwd_acceleration(mx, d)
    d = _solver.solve(mx, d)  # contact, loop closures, end stops
    if plant.integrator == "implicitfast":
        return mjx.implicit(mx, d)
    return mjx.euler(mx, d)


# --------------------------------------------------------------------------------------------
# Configurations: thesis joints <-> plant joints, static equilibrium, initial state
# --------------------------------------------------------------------------------------------


def plant_qpos(plant: SkippyPlant, p: Params, q, qs=0.0) -> jax.Array:
    """Plant qpos (nq,) from the thesis's 10 joints ``q`` (0-based, as :func:`hopper_gq`).

    The foot's frame is the toe sphere's centre: x = q1 + q3 cos(a) - r sin(a),
    z = q2 + q3 sin(a) + r cos(a) (contact point (q1, q2) on the plane of slope a, rolling
    displacement q3 along it, the centre r above it along the normal); q4..q9 are the plant's
    hinges; with main springs the thesis's nut travel q10 is the plant's q10 + qs (the push rod's
    slide), so the plant gets q10 - qs and ``qs``.
    """
    q = jnp.asarray(q)
    dt = q.dtype
    r = jnp.maximum(p.contact.radius, R_MIN).astype(dt)
    a = jnp.asarray(p.contact.slope, dt)
    x = q[0] + q[2] * jnp.cos(a) - r * jnp.sin(a)
    z = q[1] + q[2] * jnp.sin(a) + r * jnp.cos(a)
    out = [x, z, q[3], q[4], q[5], q[6], q[7], q[8]]
    if plant.main_springs:
        qs = jnp.asarray(qs, dt)
        out += [q[9] - qs, qs]
    else:
        out += [q[9]]
    return jnp.stack(out)


def thesis_q(plant: SkippyPlant, p: Params, qpos) -> jax.Array:
    """The thesis's 10 joints from the plant's qpos (inverse of :func:`plant_qpos`; q3 = -r q4)."""
    qpos = jnp.asarray(qpos)
    dt = qpos.dtype
    r = jnp.maximum(p.contact.radius, R_MIN).astype(dt)
    a = jnp.asarray(p.contact.slope, dt)
    q3 = -r * qpos[2]
    q1 = qpos[0] - q3 * jnp.cos(a) + r * jnp.sin(a)
    q2 = qpos[1] - q3 * jnp.sin(a) - r * jnp.cos(a)
    q10 = qpos[8] + (qpos[9] if plant.main_springs else 0.0)
    return jnp.stack([q1, q2, q3, qpos[2], qpos[3], qpos[4], qpos[5], qpos[6], qpos[7], q10])


class Equilibrium(NamedTuple):
    """A static equilibrium of the plant on its toe (shapes: qpos (nq,), others ())."""

    qpos: jax.Array  # plant joints (m, rad)
    force: jax.Array  # N: nut force the motor must supply (along +q10)
    voltage: jax.Array  # V: the voltage that supplies it at rest (|V| > battery: cannot hold)
    residual: jax.Array  # J/rad or J/m: largest remaining gradient of the potential (free coords)
    valid: jax.Array  # bool: q10 inside the range where both loops close


# the plant's planar tree (bodies in _BODIES' order; body 0, the foot, is free: qpos 0, 1 its
# origin's x, z and 2 its angle): each body's parent, and the qpos address of its hinge or slide
FRAME_PARENT = {1: 0, 2: 1, 3: 2, 4: 3, 5: 3, 6: 5, 7: 6}
FRAME_HINGE = {1: 3, 2: 4, 3: 5, 4: 6, 5: 7}  # body -> qpos address of its hinge
FRAME_SLIDE = {6: 8, 7: 9}  # body -> qpos address of its slide along its own x (nut q10, rod qs)


def planar_frames(plant: SkippyPlant, p: Params, qpos):
    """World origins (nb, 2) and angles (nb,) of the plant's bodies (foot, leg, ..., [rod]) at
    ``qpos``: plain planar forward kinematics of the same numbers as the MJCF (cheap to compile,
    independent of MJX; the tests check it against MuJoCo's ``xpos``)."""
    D = _design(p)
    qpos = jnp.asarray(qpos)
    dt = qpos.dtype
    pos, rot = D.pos.astype(dt), D.rot.astype(dt)
    o = [qpos[0:2]]
    th = [qpos[2]]
    nb = 8 if plant.main_springs else 7
    for i in range(1, nb):
        j = FRAME_PARENT[i]
        oi = o[j] + rotate(th[j], pos[i])
        ti = th[j] + rot[i]
        if i in FRAME_HINGE:
            ti = ti + qpos[FRAME_HINGE[i]]
        else:  # slides along the body's own x: nut (q10) on the rocker, rod (qs) on the nut
            oi = oi + qpos[FRAME_SLIDE[i]] * jnp.stack([jnp.cos(ti), jnp.sin(ti)])  # along the body's x
        o.append(oi)
        th.append(ti)
    return jnp.stack(o), jnp.stack(th)


def body_coms(plant: SkippyPlant, p: Params, qpos):
    """(c (nb, 2) m, th (nb,) rad, m (nb,) kg, I (nb,) kg m^2): each body's CoM in the world and
    its angle, mass and inertia at ``qpos`` (:func:`planar_frames` and the design's CoMs: the
    same numbers as the MJCF). The CoM sum, momentum and equilibrium all start from these."""
    D = _design(p)
    o, th = planar_frames(plant, p, qpos)
    nb = o.shape[0]
    dt = qpos.dtype
    c = o + rotate(th, D.com[:nb].astype(dt))
    return c, th, D.mass[:nb].astype(dt), D.inertia[:nb].astype(dt)


def potential_energy(plant: SkippyPlant, p: Params, qpos) -> jax.Array:
    """Gravity plus spring potential energy (J) at ``qpos``; gravity zero at z = 0 (world)."""
    D = _design(p)
    qpos = jnp.asarray(qpos)
    dt = qpos.dtype
    o, th = planar_frames(plant, p, qpos)
    nb = o.shape[0]
    com = o + rotate(th, D.com[:nb].astype(dt))
    U = jnp.asarray(p.sim.gravity, dt) * jnp.sum(D.mass[:nb].astype(dt) * com[:, 1])
    (b8, x8), (b9, x9) = D.sites["P8"], D.sites["P9"]
    i8, i9 = _BODIES.index(b8), _BODIES.index(b9)
    P8 = o[i8] + rotate(th[i8], x8.astype(dt))
    P9 = o[i9] + rotate(th[i9], x9.astype(dt))
    dl = P8 - P9
    U = U + sp.energy(ankle_spring(p), jnp.sqrt(dl @ dl))
    if plant.main_springs:
        ms = main_spring(p)
        U = U + sp.energy(ms, ms.L_R + qpos[9])
    return U


def static_equilibrium(plant: SkippyPlant, p: Params, q10, q5=None, iters: int = 10) -> Equilibrium:
    """The plant at rest on its toe with the thesis's nut travel ``q10`` (m): see
    :func:`_static_equilibrium` (jitted here: the Newton solve is costly to run op by op)."""
    free_q5 = q5 is None
    q5v = jnp.zeros((), jnp.result_type(p.kine.d56, float)) if free_q5 else q5
    return _static_equilibrium_jit(plant, p, q10, q5v, free_q5, iters)


def _static_equilibrium(plant: SkippyPlant, p: Params, q10, q5, free_q5: bool,
                        iters: int) -> Equilibrium:
    """The plant at rest on its toe with the thesis's nut travel ``q10`` (m): the linkage's state.

    Free coordinates: the lean q4 (the CoM above the contact point), the ankle angle q5 (the ankle
    spring carrying the robot's weight; held at ``q5`` (rad) instead when given) and, with main
    springs, the push rod's slide qs (the springs carrying the linkage's load, the nut at
    q10 - qs); dependent joints from :func:`hopper_gq` (rtoe = the toe sphere's radius, rolling
    along the slope). At rest the contact (rolling without slip) does no work, so equilibrium is
    a stationary point of the potential energy (:func:`potential_energy`) over the free
    coordinates at a fixed nut position n: dU/du = 0 (with main springs also n + qs = q10).
    Newton with the exact Jacobian and a fixed number of iterations (jit/vmap/grad safe), from
    q5 = qs = 0 and the closed-form lean. The motor must supply the nut force dU/dn.
    """
    dt = jnp.result_type(p.kine.d56, float)
    q10 = jnp.asarray(q10, dt)
    r = jnp.maximum(p.contact.radius, R_MIN).astype(dt)
    a = jnp.asarray(p.contact.slope, dt)
    main = plant.main_springs
    q5_fixed = jnp.asarray(q5, dt)
    z10 = jnp.zeros(10, dt)
    nu = 1 + free_q5 + main  # free coordinates u = (q4, [q5], [qs])

    def config(u, n):
        q4 = u[0]
        q5_ = u[1] if free_q5 else q5_fixed
        qs = u[nu - 1] if main else jnp.zeros((), dt)
        qt = z10.at[3].set(q4).at[4].set(q5_).at[9].set(n + qs)
        qn, _, _, _, valid = hopper_gq_checked(qt, z10, p.kine, r)
        return plant_qpos(plant, p, qn, qs), valid

    def U(u, n):
        return potential_energy(plant, p, config(u, n)[0])

    dU = jax.grad(U, argnums=(0, 1))

    def split(v):  # v = (u, [n]); rigid links: n = q10
        return (v[:nu], v[nu]) if main else (v, q10)

    def residual(v):
        u, n = split(v)
        g = dU(u, n)[0]
        return jnp.concatenate([g, (u[nu - 1] + n - q10)[None]]) if main else g

    # start: q5 = qs = 0, n = q10, lean with the CoM above the contact point (rotation about the
    # toe centre; the contact point is r (sin a, -cos a) from it: x_com(q4) = rho sin(beta - q4))
    u0 = jnp.zeros(nu, dt)
    qpos0, _ = config(u0, q10)
    com, _, m, _ = body_coms(plant, p, qpos0)
    c = mass_center(m, com) - qpos0[:2]
    rho = jnp.sqrt(c @ c)
    u0 = u0.at[0].set(jnp.arctan2(c[0], c[1]) - jnp.arcsin(r * jnp.sin(a) / rho))
    v0 = jnp.concatenate([u0, q10[None]]) if main else u0

    def newton(_, v):
        return v - jnp.linalg.solve(jax.jacfwd(residual)(v), residual(v))

    v = jax.lax.fori_loop(0, iters, newton, v0)
    u, n = split(v)
    qpos, valid = config(u, n)
    force = dU(u, n)[1]
    mc = motor_constants(p)
    return Equilibrium(qpos=qpos, force=force, voltage=force / (mc.gear * mc.gain),
                       residual=jnp.max(jnp.abs(residual(v))), valid=valid)


_static_equilibrium_jit = jax.jit(_static_equilibrium, static_argnums=(0, 4, 5))


def skippy_init(plant: SkippyPlant, p: Params, q10, q5=None, qvel=None) -> mjx.Data:
    """Plant data at rest in static equilibrium with the nut at ``q10`` (m): a consistent start.

    All dependent joints from :func:`hopper_gq`, the toe sphere touching the plane at the world
    origin, the CoM above the contact point, the ankle (and main) springs carrying their loads
    (:func:`static_equilibrium`; ``q5`` (rad) pins the ankle instead). ``ctrl`` holds the voltage
    that holds the nut there (pass ``d.ctrl[0]`` to :func:`skippy_step` to stay put). ``qvel``
    (nv,) optionally sets velocities (they should satisfy the loops). Only the state is set: the
    derived fields are ``make_data``'s until the first step (``mjx.forward(plant_model(plant, p),
    d)`` fills them; skipping it here saves a forward compile on every eager call).
    """
    mx = plant_model(plant, p)
    eq = static_equilibrium(plant, p, q10, q5)
    d = mjx.make_data(mx)
    d = d.replace(qpos=eq.qpos.astype(d.qpos.dtype),
                  ctrl=jnp.reshape(eq.voltage, (1,)).astype(d.ctrl.dtype))
    if qvel is not None:
        d = d.replace(qvel=jnp.asarray(qvel, d.qvel.dtype))
    return d


def loop_residual(plant: SkippyPlant, d: mjx.Data) -> jax.Array:
    """Loop-closure errors (2,), m: |P4_follower - P4_leg| (4-bar), |P5_nut - P5_lever| (screw),
    from ``d.site_xpos`` (after :func:`skippy_step`: the configuration the step started from)."""
    s = d.site_xpos
    e1 = s[plant.site["P4_follower"]] - s[plant.site["P4_leg"]]
    e2 = s[plant.site["P5_nut"]] - s[plant.site["P5_lever"]]
    return jnp.stack([jnp.linalg.norm(e1), jnp.linalg.norm(e2)])
