"""Skippy's objectives for ``skippy optimise`` (kind skippy2d): ``hop``, ``hop_height``,
``balance_margin`` and the ``robust`` modifier; :func:`pareto` for the runner's ``--pareto``.

The gradient path is the push alone (:func:`push_features`): open loop from the static
equilibrium at ``hop.q10_ref``, the profile for ``hop.t_push``, then ``t_after`` s of 0 V into the
flight, on the MJX plant (``iterations = 1``, float64). Through it every quantity is a smooth
function of the profile and of the traced design (``springs.*``, ``kine.*``, ``dyn.*``) as long as
the toe stays in contact during the push (no contact switches: DESIGN.md "Numerics"); the
objectives read

* the take-off: the CoM's vertical velocity at the push's end (``v_takeoff``, what
  ``skippy simulate`` reports; the lift-off follows within the window, checked by
  ``toe_lift``: 10 ms after it, with the main springs 60 ms, :data:`T_LIFT`), or, the default
  with the main springs, where the toe first leaves the ground (``v_liftoff``,
  :func:`soft_liftoff`: with the springs in series the CoM keeps rising after the push and the
  toe leaves 20-80 ms later; :func:`hop_target`);
* the landing's start: the CoM's horizontal velocity and the angular momentum about the CoM
  after the push (both conserved in flight), and the CoM's offset from the toe at the predicted
  touchdown (:class:`PushFeatures` ``cx_td``: ballistic flight of the CoM, the robot turning as a
  rigid body at L / I_c);
* the limits, as constraints (reported, and penalised quadratically in the objective): every
  sample within the battery (a bound of the varied samples, ``motor.battery`` 24 V), the motor
  current the driver would have to supply below ``motor.current_limit`` (30 A; the plant's
  actuator clips the force there, a hard clip with no gradient beyond it), the hip within its
  stops (``kine.q10_min``/``q10_max``) with a margin, the toe on the ground through the push and
  off it 10 ms later.

The landing itself is not on the gradient path (it is event-driven: the touchdown test, the
landing phase, the controller's restart): ``verify`` reruns the whole hop at full fidelity
(:func:`skippy_jax.app.skippy_run.run_hop`, 6 s, 5 ms IMU latency, the model's landing gains) and
says whether it landed and re-balanced within the limits. Where the take-off met its target but
the hop did not re-balance, the runner's repair (:attr:`core.Problem.repair`) searches the landing
on whole hops (:func:`search_landing`: the landing phase's duration and gains and the foot
placement's aim, one vmapped call) and writes the chosen landing into the design beside the
profile: the landings are tuned on the 1 m/s hop, and another take-off lands harder or softer.

Measured (README "Co-design"): with the foot placement, the settled start and the landing search,
the rigid hop takes off within 1 % of its target and re-balances from 0.6 to 1.2 m/s; at 1.4 m/s
the driver's 30 A binds in the push (1.04 % short) and no landing of the grid re-balances (from
crouched starts, 35 and 30 mm, 1.3 and 1.4 m/s re-balance). With the main springs (the lift-off
checked at 60 ms, the landing's start held at the model's hop: :data:`HOLD_WEIGHTS`) 1.0 and
0.8 m/s re-balance with their own landings, 1.2 m/s after the landing search, 0.6 m/s falls;
their ``v_takeoff`` is the CoM's vz at the push's end, and at 0.6-0.8 m/s the toe stays down
after it and lifts off at 0.40-0.45 m/s. With the lift-off as the target (``v_liftoff``, the
default with the main springs since 2026-12-21): 1.0 m/s lifts off at 1.0012 and re-balances,
1.2 at 1.2031 and re-balances after the landing search, 0.8 falls short (0.73 m/s) and falls.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.optimise import core
from skippy_jax.params import Params, check_option
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import hop as H
from skippy_jax.skippy import plant as SP
from skippy_jax.physics import motor as M

__all__ = ["PushFeatures", "push_features", "hop_terms", "build_hop", "profile_key", "make_variables",
           "HOP_CONSTRAINTS"]

_MM = 1e3


class PushFeatures(NamedTuple):
    """What the objectives read from one push (shapes (); smooth while the toe stays down)."""

    v_takeoff: jax.Array  # m/s: CoM vz at the push's end
    vx_after: jax.Array  # m/s: CoM vx t_after into the flight (conserved in flight)
    L_after: jax.Array  # kg m^2/s: angular momentum about the CoM then (conserved in flight)
    cx_td: jax.Array  # m: predicted CoM x minus toe x at the touchdown (see push_features)
    t_flight: jax.Array  # s: predicted time from the window's end to the touchdown
    apex: jax.Array  # m: ballistic apex of the CoM above its standing height (from the window's end)
    toe_max_push: jax.Array  # m: highest toe point over the push (< 0: in contact throughout)
    toe_pen: jax.Array  # m^2 s: integral of max(0, toe + margin)^2 over the push
    toe_lift: jax.Array  # m: toe height t_lift after the push's end (10 ms; main springs 60 ms)
    v_liftoff: jax.Array  # m/s: CoM vz where the toe first leaves the ground after the push (smooth: see push_features)
    recontact_pen: jax.Array  # m^2 s: the toe back in the ground after that lift (push_features)
    toe_after_lift: jax.Array  # m: the lowest toe after the lift (sigma's running max past 1/2; the last toe if none)
    i_max: jax.Array  # A: largest |current| the driver must supply over the push
    i_pen: jax.Array  # A^2 s: integral of max(0, |i| - current_limit)^2 over the push
    q10_lo: jax.Array  # m: lowest hip q10 over the push and the window
    q10_hi: jax.Array  # m: highest
    energy: jax.Array  # J: electrical energy drawn from the battery over the push (V i dt)
    work: jax.Array  # J: mechanical work on the nut over the push


# m: the soft lift-off test of push_features' v_liftoff: the toe crossing this height, over this
# width. The event test's 0 (the toe leaves the ground); under load the toe is 0.2 mm in the
# ground (MJX's soft contact) and it leaves at 0.06-0.08 mm per ms (the 1.0 m/s main-springs
# design), so the crossing spans about one 1 ms sample. Measured against the whole hop's event
# vz_liftoff (run_hop, which starts from the balanced robot, not the static equilibrium): a
# crossing at 0.1 +- 0.05 mm read 2.5 % low (vz falls 1 % a ms in flight); at 0 +- 0.02 mm,
# 1.0019 against 1.0059 m/s (the 1.0 m/s main-springs design) and 1.1675 against 1.1658 (1.2).
LIFTOFF_H = 0.0
LIFTOFF_S = 2e-5


def soft_liftoff(toe, vz, dt: float = 1e-3):
    """(v_liftoff m/s, recontact_pen m^2 s, toe_after_lift m) from samples ``dt`` apart of the toe's
    height (m) and the CoM's vz (m/s), the first one in contact: :func:`push_features`'s
    docstring. Smooth in the samples (a sigmoid, its running maximum, sums)."""
    lifted = jax.lax.cummax(jax.nn.sigmoid((toe - LIFTOFF_H) / LIFTOFF_S))
    rise = jnp.diff(lifted)
    v_lo = jnp.sum(rise * 0.5 * (vz[:-1] + vz[1:])) / jnp.maximum(jnp.sum(rise), 1e-3)
    recontact = jnp.sum(lifted * jnp.maximum(0.0, -toe) ** 2) * dt
    toe_after = jnp.min(jnp.where(lifted > 0.5, toe, toe[-1]))
    return v_lo, recontact, toe_after


def push_features(plant: SP.SkippyPlant, p: Params, profile, d0, t_push: float, t_after: float = 0.03,
                  toe_margin: float = 1.5e-4, t_lift: float = 0.01) -> PushFeatures:
    """The push from ``d0``: ``profile`` (K,) V over ``t_push`` s then 0 V for ``t_after`` s
    (both static, whole ms), at the plant's step, each 1 ms checkpointed (``jax.checkpoint``).
    ``toe_lift`` is the toe's height ``t_lift`` s (static, whole ms, within the window) after the
    push's end.

    The predicted touchdown: from the state at the window's end (in flight), the CoM flies
    ballistically and the robot turns as a rigid body at omega = L / I_c (I_c its inertia about
    the CoM then); the toe meets the ground after T with z_toe + vz T - g T^2 / 2 = 0, and
    ``cx_td`` is then -(R(omega T) (toe - CoM))_x. An approximation (the legs move in flight: the
    motor is at 0 V, the springs ring): a guide for the landing, which ``verify`` checks.
    The current: i = (V - kt G q10'_nut) / R with V the applied (clipped) voltage.

    ``v_liftoff``: the CoM's vz where the toe first leaves the ground, smooth in the profile:
    over the 1 ms samples from the push's last on, sigma_k = sigmoid((toe_k - LIFTOFF_H) /
    LIFTOFF_S) and its running maximum M_k (the first lift: a toe that comes down again does not
    lift off twice); each interval's mean vz is weighed by its rise of M, normalised by the whole
    rise (floored at 1e-3: a toe that never leaves gives a small number the ``toe_lift``
    constraint penalises). ``recontact_pen`` = sum_k M_k max(0, -toe_k)^2 1 ms: the toe back in
    the ground after that lift (a stumble: the CoM's momentum goes back into the ground).
    The event-based ``vz_liftoff`` of :func:`skippy_jax.skippy.hop.hop_metrics` is vz at the first
    control period with the toe above 0 after the last one in contact before the toe is 2 mm up
    (the same as this when the lift-off is clean). With the main springs the toe leaves 20-80 ms
    after the push while the CoM still rises on the released springs (measured on the 1.0 m/s
    design: vz 0.9985 at the push's end, 1.061 at 20 ms, 1.006 at the lift-off, 38 ms), so the
    lift-off, not the push's end, is the take-off that sets the hop."""
    dt = float(np.asarray(p.sim.dt))
    n_chunk = int(round(1e-3 / dt))
    n_push = int(round(t_push / 1e-3))
    n_all = n_push + int(round(t_after / 1e-3))
    dtype = d0.qpos.dtype
    ts = (jnp.arange(n_all * n_chunk) * dt).reshape(n_all, n_chunk)
    m = p.motor
    G = M.screw_gear(m.lead)
    batt = jnp.asarray(m.battery, dtype)
    j10 = plant.dof["q10"]

    def chunk(c, tc):
        def one(c, t):
            d, ipen, imax, energy, work = c
            V = jnp.clip(H.profile_voltage(profile, t_push, t).astype(dtype), -batt, batt)
            i = (V - m.kt * G * d.qvel[j10]) / m.R
            on = t < t_push - 1e-12
            # gradient safety: max(0, .)^2 is C1, so the penalty's gradient is continuous at the limit
            ipen = ipen + jnp.where(on, jnp.maximum(0.0, jnp.abs(i) - m.current_limit) ** 2 * dt, 0.0)
            imax = jnp.maximum(imax, jnp.where(on, jnp.abs(i), 0.0))
            energy = energy + jnp.where(on, V * i * dt, 0.0)
            d2 = SP.skippy_step(plant, p, d, V, latency_bound=True)
            work = work + jnp.where(on, d2.qfrc_actuator[j10] * d2.qvel[j10] * dt, 0.0)
            return (d2, ipen, imax, energy, work), None

        (d, ipen, imax, energy, work), _ = jax.lax.scan(one, c[:5], tc)
        meas = SC.measure(plant, p, d)
        on = tc[-1] < t_push
        tpen = c[5] + jnp.where(on, jnp.maximum(0.0, meas.toe_z + toe_margin) ** 2 * 1e-3, 0.0)
        tmax = jnp.maximum(c[6], jnp.where(on, meas.toe_z, -jnp.inf))
        _, vc = SC.plant_com(plant, p, d.qpos, d.qvel)
        return (d, ipen, imax, energy, work, tpen, tmax), (meas.toe_z, meas.q10_hip, vc[1])

    z = jnp.zeros((), dtype)
    c0 = SC.batched_with((d0, z, z, z, z, z, jnp.asarray(-jnp.inf, dtype)), profile, d0.qpos, d0.qvel, p)
    (d, ipen, imax, energy, work, tpen, tmax), (toe, q10, vzs) = jax.lax.scan(jax.checkpoint(chunk), c0, ts)
    com, vcom, L = H.plant_momentum(plant, p, d.qpos, d.qvel)
    vz_end = vzs[n_push - 1]
    # the predicted touchdown (docstring)
    c, _, mb, Ib = SP.body_coms(plant, p, d.qpos)
    r = c - com
    I_c = jnp.sum(mb * jnp.sum(r * r, axis=1) + Ib)
    omega = L / I_c
    x_toe = d.qpos[plant.qpos["x"]]
    toe_z = SC.measure(plant, p, d).toe_z
    g = p.sim.gravity
    # gradient safety: the root's argument is > 0 in flight (toe_z > 0); the floor keeps it so
    vz = vcom[1]
    T = (vz + jnp.sqrt(jnp.maximum(vz**2 + 2 * g * toe_z, 1e-12))) / g
    rt = jnp.stack([x_toe - com[0], toe_z - com[1]])
    ang = omega * T
    rx = jnp.cos(ang) * rt[0] - jnp.sin(ang) * rt[1]
    cx_td = -rx
    z0 = SC.plant_com(plant, p, d0.qpos, d0.qvel)[0][1]
    apex = com[1] + jnp.maximum(vz, 0.0) ** 2 / (2 * g) - z0
    # the smooth lift-off velocity (docstring)
    v_lo, recontact, toe_after = soft_liftoff(toe[n_push - 1:], vzs[n_push - 1:])
    return PushFeatures(v_takeoff=vz_end, vx_after=vcom[0], L_after=L, cx_td=cx_td, t_flight=T, apex=apex,
                        toe_max_push=tmax, toe_pen=tpen,
                        toe_lift=toe[min(n_push + int(round(t_lift / 1e-3)) - 1, n_all - 1)], v_liftoff=v_lo,
                        recontact_pen=recontact, toe_after_lift=toe_after,
                        i_max=imax, i_pen=ipen, q10_lo=jnp.min(q10), q10_hi=jnp.max(q10),
                        energy=energy, work=work)


# --------------------------------------------------------------------------------------------
# The hop objective
# --------------------------------------------------------------------------------------------

# the scales of the objective's terms: a term is 1 when its quantity is this far from its aim
SCALES = {"v": 0.005,  # relative take-off velocity error (0.5 %: the goal is 1 %)
          "vx": 0.2,  # m/s horizontal CoM velocity in flight
          "L": 0.1,  # kg m^2/s angular momentum about the CoM (~0.5 rad/s of the whole robot)
          "cx": 0.01,  # m: the CoM's offset from the toe at the predicted touchdown
          "capture": 0.005,  # m: that offset plus vx T_CAPTURE (where the CoM heads after the touchdown)
          "toe": 1e-4,  # m: the toe above -margin during the push (rms)
          "lift": 1e-3,  # m: the toe below 2 mm 10 ms after the push
          "i": 1.0,  # A: rms current over the limit
          "q10": 1e-3,  # m: the hip inside its stops less the margin
          "smooth": 20.0,  # V: neighbouring samples' differences (a weak regulariser)
          "prox": 1.0}  # V: rms distance of the profile from its anchor (the start: a profile that lands)
W_PENALTY = 10.0  # weight of the constraints' penalties
# the hop objective's default term weights (hop_terms): the take-off, the limits and a proximity
# to the start (the model's profile, a hop that lands); the landing's-start terms (vx, L, cx,
# capture) off. Measured (README, rigid links): with these the take-off came within 1 % of every
# target from 0.6 to 1.4 m/s; with the landing terms on it came within 0.3 % at 1 m/s; neither
# optimum re-balanced after the landing.
DEFAULT_WEIGHTS = {"vx": 0.0, "L": 0.0, "cx": 0.0, "capture": 0.0, "prox": 1.0}
LANDING_WEIGHTS = {"vx": 1.0, "L": 1.0, "cx": 1.0, "capture": 1.0, "prox": 0.0}
# s: the time scale of the capture offset cx_td + vx T (the CoM's drift after the touchdown over
# about one toppling time constant: Skippy's Tc is 0.2-0.3 s at the reference, `skippy info`)
T_CAPTURE = 0.2
Q10_MARGIN = 2e-3  # m: the hip kept this far inside its stops through the push
LIFT_HEIGHT = 2e-3  # m: the toe this high T_LIFT after the push (lift-off right after it)
# s: when the toe must be LIFT_HEIGHT up after the push's end, and the window after it (the
# push_features ``t_lift``, ``t_after``). With rigid links the toe leaves within 10 ms. With the
# main springs in series the robot's CoM keeps rising on the released springs with the toe down:
# the shipped main-springs hop (it lands and re-balances) has its toe 0.2 mm *in* the ground 10 ms
# after the push and lifts 38 ms after it (2.5 mm up at 55 ms; measured, skippy simulate's hop).
# A 10 ms check then penalised that hop by 48 (W_PENALTY (2.2 mm / 1 mm)^2), far above the
# proximity to it, so the optimiser moved the push to kick the toe off early.
T_LIFT = 0.01
T_LIFT_MAIN_SPRINGS = 0.06
T_AFTER = 0.03
T_AFTER_MAIN_SPRINGS = 0.1
# s: the recontact penalty's time scale (hop_terms with target v_liftoff): a toe 0.1 mm in the
# ground for this long after the lift weighs as much as the toe 0.1 mm up through the push
RECONTACT_T = 0.1
# the hop's take-off velocities a --target may name, and the default by the springs: with rigid
# links the toe leaves within 10 ms of the push's end and the two agree within 1 %; with the main
# springs the CoM keeps rising on the released springs and the toe leaves 20-80 ms later
# (push_features' docstring), so the lift-off is the take-off
HOP_TARGETS = ("v_takeoff", "v_liftoff")


def hop_target(p: Params, targets) -> tuple[str, float]:
    """(metric, m/s) of the hop's take-off target: the one of :data:`HOP_TARGETS` in ``targets``
    (ParamError for both), default ``v_liftoff`` 1.0 with the main springs, ``v_takeoff`` 1.0
    without."""
    from skippy_jax.params import ParamError

    given = [k for k in HOP_TARGETS if k in targets]
    if len(given) > 1:
        raise ParamError(f"--target: give one of {', '.join(HOP_TARGETS)}, not both "
                         f"({', '.join(f'{k}={targets[k]:g}' for k in given)})")
    name = given[0] if given else ("v_liftoff" if bool(np.asarray(p.springs.main_enabled)) else "v_takeoff")
    v = float(targets.get(name, 1.0))
    if not (0.05 <= v <= 3.0):
        raise ParamError(f"--target {name}={v!r} m/s is out of range: must be >= 0.05 and <= 3 m/s")
    return name, v


def _hop_constraints(p: Params, target: str = "v_takeoff") -> tuple[core.Constraint, ...]:
    m, k = p.motor, p.kine
    # with the lift-off as the target, the toe must stay up after it (hop_terms' recontact)
    after = (core.Constraint("toe_height_after_lift", 0.0, "m", ">="),) if target == "v_liftoff" else ()
    return after + (core.Constraint("max_abs_voltage", float(np.asarray(m.battery)), "V"),
            core.Constraint("max_current", float(np.asarray(m.current_limit)), "A"),
            core.Constraint("toe_height_push", 0.0, "m"),
            core.Constraint("toe_height_lift", LIFT_HEIGHT, "m", ">="),
            core.Constraint("q10_low", float(np.asarray(k.q10_min)) + Q10_MARGIN, "m", ">="),
            core.Constraint("q10_high", float(np.asarray(k.q10_max)) - Q10_MARGIN, "m"))


HOP_CONSTRAINTS = ("max_abs_voltage", "max_current", "toe_height_push", "toe_height_lift", "q10_low", "q10_high")
# and with --target v_liftoff: "toe_height_after_lift"


def hop_terms(f: PushFeatures, p: Params, profile, t_push: float, v_target=None, weights=None, anchor=None,
              aims=None, target: str = "v_takeoff"):
    """(objective, metrics, constraints) of one push's features (:data:`SCALES`): the squared
    scaled misses of the take-off velocity (when ``v_target`` is given), of vx, L and the predicted
    touchdown offset, the constraints' quadratic penalties (``W_PENALTY``) and a weak smoothness
    term on the profile. ``weights``: multipliers of the terms by name (``v``, ``vx``, ``L``,
    ``cx``, ``capture``, ``pen``, ``smooth``; traced values allowed). ``aims``: the values the
    landing's-start terms aim at, ``{"vx", "L", "cx"}`` (m/s, kg m^2/s, m; default 0 each; the
    capture's aim follows as cx + vx T_CAPTURE): :func:`build_hop` holds them at a hop that
    lands (:data:`HOLD_WEIGHTS`). ``target``: which velocity ``v_target`` is for,
    ``"v_takeoff"`` (the CoM's vz at the push's end) or ``"v_liftoff"`` (where the toe first
    leaves the ground, :func:`push_features`; then the toe back in the ground after that lift is
    penalised too, over :data:`RECONTACT_T`, and reported as the constraint ``toe_height_after_lift``).

    Measured on the shipped rigid profile (it lands and re-balances): vx 0.165 m/s, L 0.25 kg
    m^2/s, predicted cx_td -1.9 cm (capture +1.4 cm); an optimum of vx, L and cx_td alone (scales
    0.05, 0.02, 0.01) took off at 0.997 m/s with L 0.024 but cx_td +3.1 cm (measured at the
    touchdown +2.6 cm) and fell after the landing: the capture term (where the CoM heads after
    the touchdown) is what the landing needs most."""
    w = {"v": 1.0, "vx": 1.0, "L": 1.0, "cx": 1.0, "capture": 1.0, "pen": 1.0, "smooth": 1.0, "prox": 0.0,
         **(weights or {})}
    S = SCALES
    k = p.kine
    relu = lambda x: jnp.maximum(0.0, x)  # noqa: E731
    pen = (f.toe_pen / t_push / S["toe"] ** 2
           + (relu(LIFT_HEIGHT - f.toe_lift) / S["lift"]) ** 2
           + f.i_pen / t_push / S["i"] ** 2
           + (relu(k.q10_min + Q10_MARGIN - f.q10_lo) / S["q10"]) ** 2
           + (relu(f.q10_hi - (k.q10_max - Q10_MARGIN)) / S["q10"]) ** 2
           + jnp.sum((relu(jnp.abs(profile) - p.motor.battery) / 0.1) ** 2))
    if target == "v_liftoff":
        pen = pen + f.recontact_pen / RECONTACT_T / S["toe"] ** 2
    a = {"vx": 0.0, "L": 0.0, "cx": 0.0, **(aims or {})}
    cap_aim = a["cx"] + a["vx"] * T_CAPTURE
    J = (w["vx"] * ((f.vx_after - a["vx"]) / S["vx"]) ** 2 + w["L"] * ((f.L_after - a["L"]) / S["L"]) ** 2
         + w["cx"] * ((f.cx_td - a["cx"]) / S["cx"]) ** 2 + w["pen"] * W_PENALTY * pen
         + w["capture"] * ((f.cx_td + f.vx_after * T_CAPTURE - cap_aim) / S["capture"]) ** 2
         + (0.0 if anchor is None else w["prox"] * jnp.mean(((profile - anchor) / S["prox"]) ** 2))
         + w["smooth"] * jnp.mean((jnp.diff(profile) / S["smooth"]) ** 2))
    metrics = {"v_takeoff": f.v_takeoff, "vx_after": f.vx_after, "L_after": f.L_after, "cx_touchdown_pred": f.cx_td,
               "capture_pred": f.cx_td + f.vx_after * T_CAPTURE, "apex_pred": f.apex, "energy_push": f.energy, "work_push": f.work, "penalty": pen,
               "v_liftoff": f.v_liftoff}
    if v_target is not None:
        e = ((f.v_liftoff if target == "v_liftoff" else f.v_takeoff) - v_target) / v_target
        J = J + w["v"] * (e / S["v"]) ** 2
        metrics[f"{target}_rel_error"] = jnp.abs(e)
    cons = {**({"toe_height_after_lift": f.toe_after_lift} if target == "v_liftoff" else {}),"max_abs_voltage": jnp.max(jnp.abs(profile)), "max_current": f.i_max,
            "toe_height_push": f.toe_max_push, "toe_height_lift": f.toe_lift, "q10_low": f.q10_lo,
            "q10_high": f.q10_hi}
    return J, metrics, cons


def profile_key(p: Params) -> str:
    """The model's push-profile key: ``hop.profile_main_springs`` with the main springs, else ``hop.profile``."""
    return "hop.profile_main_springs" if bool(np.asarray(p.springs.main_enabled)) else "hop.profile"


def make_variables(p: Params, keys, bounds=None) -> tuple[core.Variable, ...]:
    """:class:`core.Variable` s for ``keys`` (``key[i]`` or a whole array key, expanded), bounds
    from ``bounds`` {key: (lo, hi)} or the schema's range, the start the model's value. For
    scripts and tests; the runner parses ``--vary`` itself."""
    from skippy_jax.params import SCHEMAS

    out = []
    for key in keys:
        base, i = core.split_key(key)
        sec, name = base.split(".", 1)
        val = np.asarray(getattr(getattr(p, sec), name), float)
        spec = SCHEMAS[p.kind].get(base)
        idx = [i] if i is not None else (list(range(val.size)) if val.ndim else [None])
        for j in idx:
            k = base if j is None else f"{base}[{j}]"
            v = float(val if j is None else val[j])
            lo, hi = (bounds or {}).get(k, (bounds or {}).get(base, (spec.lo, spec.hi) if spec else (-np.inf, np.inf)))
            out.append(core.Variable(key=k, lo=float(lo), hi=float(hi), unit=spec.unit if spec else "", init=v))
    return tuple(out)


def _remap_profile(p: Params, variables):
    """``hop.profile[i]`` -> ``hop.profile_main_springs[i]`` (and back) to match the model's
    springs (the natural ``--vary`` names the rigid profile), start values from the model, the
    samples' bounds within 98 % of the battery."""
    key = profile_key(p)
    other = "hop.profile" if key != "hop.profile" else "hop.profile_main_springs"
    b = 0.98 * float(np.asarray(p.motor.battery))
    prof = np.asarray(getattr(p.hop, key.split(".")[1]), float)
    out = []
    for v in variables:
        base, i = core.split_key(v.key)
        if base in (key, other) and i is not None:
            v = dataclasses.replace(v, key=f"{key}[{i}]", lo=max(v.lo, -b), hi=min(v.hi, b),
                                    init=float(np.clip(prof[i], -b, b)) if base == other else v.init)
        out.append(v)
    return tuple(out)


def _landing_keys(p: Params):
    """The landing gains' model keys of ``p``'s hop (:func:`landing_keys` less the placement's aim)."""
    k = landing_keys(p)
    return {k["t_land"], k["yield_gain"], k["yield_damping"]}


def _floats(m) -> dict:
    out = {}
    for k, v in m.items():
        a = np.asarray(v)
        out[k] = bool(a) if a.dtype == bool else (float(a) if np.isfinite(a) else None)
    return out


def hop_failures(out: dict, v_target: float | None = None, tol: float = 0.01, target: str = "v_takeoff") -> list[str]:
    """What failed in a whole hop's metrics (:func:`verify_hop`'s ``out``), in words, for the
    terminal's warning and ``verified.failed``: "fell" or "not re-balanced", "limits broken: ..."
    (the driver's current, the battery voltage, the hip stops, or "diverged"), and the take-off's
    miss of ``v_target`` beyond ``tol``. Empty for a hop that passes."""
    failed = []
    if out.get("fell"):
        failed.append("fell")
    elif not out.get("rebalanced"):
        failed.append("not re-balanced")
    broke = [name for name, flag in (("the driver's current", "current_within_limit"),
                                     ("the battery voltage", "voltage_within_battery"),
                                     ("the hip stops", "q10_within_stops")) if not out.get(flag, True)]
    if not out.get("within_limits", True) and not broke:
        broke = ["diverged" if out.get("diverged") else "the hip stops"]
    if broke:
        failed.append("limits broken: " + ", ".join(broke))
    e = out.get(f"{target}_rel_error")
    if v_target is not None and e is not None and not e <= tol:
        what = "vz_liftoff" if target == "v_liftoff" else "v_takeoff"
        got = out.get(what)
        failed.append(f"{what} " + (f"{got:.4g} m/s, " if got is not None and np.isfinite(got) else "none, ")
                      + (f"{e:.1%} from {v_target:g} m/s" if np.isfinite(e) else f"the target {v_target:g} m/s"))
    return failed


def verify_hop(p: Params, v_target: float | None = None, tol: float = 0.01, target: str = "v_takeoff") -> dict:
    """The whole hop of design ``p`` at full fidelity (:func:`skippy_jax.app.skippy_run.run_hop`:
    its profile and landing gains, 6 s, 5 ms IMU latency, the CoM observer): ``skippy simulate``'s
    metrics plus ``q10_min``/``q10_max`` (m, the hip over the run), ``v_takeoff_rel_error``
    (with ``v_target``), ``within_limits`` (the loop's: not diverged, the commanded voltage within
    the battery, the driver's current limit, the hip stops) and ``ok``: re-balanced, no fall,
    within the limits, and (with ``v_target``) the take-off within ``tol`` of it (``target``
    ``v_takeoff``: the CoM's vz at the push's end; ``v_liftoff``: the event ``vz_liftoff``,
    where the toe left the ground; then ``v_liftoff_rel_error``). (Until
    2026-12-18 ``within_limits`` here was the hip stops alone, which reported a hop that
    commanded 26.9 kV after a fall as within its limits.)"""
    from skippy_jax.app import skippy_run as K

    tr, m, _ = K.run_hop(p)
    out = _floats(m._asdict())
    q10 = np.asarray(tr.q10)
    out["q10_min"], out["q10_max"] = float(q10.min()), float(q10.max())
    k = p.kine
    within = (out["q10_min"] >= float(np.asarray(k.q10_min)) - 1e-4
              and out["q10_max"] <= float(np.asarray(k.q10_max)) + 1e-4)
    # the loop's own flags (not diverged, the voltage commanded within the battery, the driver's
    # current limit, the hip stops) and the stops over the whole run
    within = within and bool(m.within_limits)
    ok = bool(m.rebalanced) and not bool(m.fell) and within
    v_got = float(m.vz_liftoff if target == "v_liftoff" else m.v_takeoff)
    if v_target is not None:
        e = abs(v_got - v_target) / v_target
        e = e if np.isfinite(e) else float("inf")  # no lift-off: a miss, never a NaN
        out[f"{target}_rel_error"] = e
        ok = ok and e <= tol
    out["within_limits"] = bool(within)
    out["ok"] = bool(ok)
    what = "vz_liftoff" if target == "v_liftoff" else "v_takeoff"
    out["failed"] = hop_failures(out, v_target, tol, target)
    out["ok_means"] = ("re-balanced, did not fall, within the limits (battery, driver current, hip stops)"
                       + (f", {what} within {tol:.0%} of {v_target:g} m/s" if v_target is not None else "")
                       + (f" ({what} {v_got:.4g} m/s)" if v_target is not None else ""))
    return out


# The landing grid of :func:`search_landing` (t_land s, yield_gain (m/s)/rad, yield_damping
# (m/s)/(rad/s), flight_cx m offsets from the model's aim): around the shipped rigid landing
# (0.2 s, 0.1, 0.01, -12.5 mm), the ranges of the grids that found it (models/skippy2d.toml [hop]).
# (0.1 s added on 2026-12-20 with the shipped rigid landing, 0.1 s at gain 0.2: 180 landings; the
# README's "of 144" rows are the grid before)
LANDING_GRID = {"t_land": (0.1, 0.15, 0.2, 0.25, 0.3), "yield_gain": (0.05, 0.1, 0.2, 0.3),
                "yield_damping": (0.0, 0.01, 0.02), "flight_cx": (-0.0035, 0.0, 0.0035)}


@functools.partial(jax.jit, static_argnames=("plant", "tree", "config"))
def _landing_hops(plant, tree, config, p, prof, ref, q_ref, vals):
    """(ok, bounce) of the whole hop for each landing ``vals`` (C, 4): (t_land, yield_gain,
    yield_damping, flight_cx). ``ok``: re-balanced (not fallen, not diverged) within the loop's limits."""
    def one(v):
        _, m = H.hop_rollout(plant, tree.obj, p, prof, q_ref=q_ref, config=config, ref=ref, yield_gain=v[1],
                             yield_damping=v[2], flight=(config.flight_gain, v[3]), t_land=v[0])
        return m.rebalanced & m.within_limits, m.max_toe_after_landing
    return jax.vmap(one)(vals)


def landing_keys(p: Params) -> dict[str, str]:
    """{landing parameter: the model key the hop of ``p`` reads it from} (the ``_main_springs``
    twins with ``springs.main_enabled``)."""
    sfx = "_main_springs" if bool(np.asarray(p.springs.main_enabled)) else ""
    return {n: f"hop.{n}{sfx}" for n in ("t_land", "yield_gain", "yield_damping", "flight_cx")}


def choose_landing(ok, bounce, shape) -> tuple[int | None, np.ndarray]:
    """(the chosen candidate's flat index or None, each candidate's count of succeeding
    neighbours) on a grid of ``shape`` (C order; ``ok`` and ``bounce`` flat): of the candidates
    that succeeded, the one with the most succeeding neighbours (one step along one axis, no
    wrap-around), then the smallest bounce (a non-finite bounce counts as the largest)."""
    ok = np.asarray(ok, bool).reshape(-1)
    okg = ok.reshape(shape)
    nb = np.zeros(shape, int)
    for ax in range(len(shape)):
        n = shape[ax]
        if n < 2:
            continue
        lo = [slice(None)] * len(shape)
        hi = [slice(None)] * len(shape)
        lo[ax], hi[ax] = slice(0, n - 1), slice(1, n)
        nb[tuple(lo)] += okg[tuple(hi)]  # the neighbour above along ax
        nb[tuple(hi)] += okg[tuple(lo)]  # the neighbour below
    nb = nb.reshape(-1)
    if not ok.any():
        return None, nb
    b = np.asarray(bounce, float).reshape(-1)
    b = np.where(np.isfinite(b), b, np.inf)
    order = np.lexsort((b, -nb, ~ok))  # ok first, then the most neighbours, then the smallest bounce
    return int(order[0]), nb


def search_landing(p: Params, grid: dict | None = None, log=None) -> dict:
    """A landing for design ``p``'s hop that re-balances, found on a grid (one vmapped call of
    whole hops: ``run_hop``'s 6 s at full fidelity, 5 ms IMU latency, the CoM observer, the
    design's profile; only the landing changes).

    The landing is event-driven and off the push objective's gradient path, and it is tuned on one
    take-off (models/skippy2d.toml: the 1 m/s hop): another take-off lands harder or softer. The
    grid (:data:`LANDING_GRID`, or ``grid``) spans the landing phase's duration and yield gains and
    the foot placement's aim (offsets from the model's ``flight_cx``; only where the placement is on,
    ``flight_gain`` > 0). A candidate succeeds if the hop re-balanced, did not fall and stayed within
    the loop's limits (battery, driver current, hip stops, not diverged). Of those, the one with the
    most succeeding neighbours on the grid (one step along one axis: a landing that does not hinge on
    its exact gains), then the smallest bounce after the touchdown.

    Returns {"found": bool, "values": {model key: value} (the best; {} if none), "succeeded": n of
    "candidates", "neighbours": of the best, "bounce_m", "seconds", "grid": the axes, and per
    candidate (C order over the axes) "ok", "bounce_per_candidate_m", "neighbours_per_candidate"}."""
    import time

    import jax
    import jax.numpy as jnp

    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import control as SC

    t0 = time.time()
    g = dict(LANDING_GRID if grid is None else grid)
    bc = SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=float(np.asarray(p.hop.observer_delay)))
    cfg = H.HopConfig.from_params(p, balance=bc)
    if cfg.flight_gain <= 0:
        g["flight_cx"] = (0.0,)  # the placement is off: its aim does nothing
    axes = [np.asarray(g[n], float) for n in ("t_land", "yield_gain", "yield_damping", "flight_cx")]
    for n, a in zip(("t_land", "yield_gain", "yield_damping"), axes):
        check_option(f"landing grid {n}", landing_keys(p)[n], float(a.min()))
        check_option(f"landing grid {n}", landing_keys(p)[n], float(a.max()))
    idx = np.stack(np.meshgrid(*[np.arange(a.size) for a in axes], indexing="ij"), -1).reshape(-1, 4)
    vals = np.stack([axes[j][idx[:, j]] for j in range(4)], -1)
    vals[:, 3] += cfg.flight_cx
    plant, tree = K._models(p)
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    ref = SC.reference_state(plant, p, q_ref)
    prof = jnp.asarray(K.default_profile(p))
    ok, bounce = (np.asarray(x) for x in _landing_hops(plant, tree, cfg, p, prof, ref, q_ref, jnp.asarray(vals)))
    i, nb = choose_landing(ok, bounce, tuple(a.size for a in axes))
    out = {"candidates": int(ok.size), "succeeded": int(ok.sum()), "grid": {k: list(map(float, v)) for k, v in g.items()},
           "seconds": None, "found": i is not None, "values": {},
           # per candidate, C order over the grid's axes (t_land, yield_gain, yield_damping, flight_cx)
           "ok": ok.astype(bool).tolist(), "bounce_per_candidate_m": [float(b) if np.isfinite(b) else None for b in bounce],
           "neighbours_per_candidate": nb.tolist()}
    if i is not None:
        names = landing_keys(p)
        out["values"] = {names["t_land"]: round(float(vals[i, 0]), 3), names["yield_gain"]: float(vals[i, 1]),
                         names["yield_damping"]: float(vals[i, 2])}
        if cfg.flight_gain > 0:
            out["values"][names["flight_cx"]] = round(float(vals[i, 3]), 6)
        out["neighbours"] = int(nb[i])
        out["bounce_m"] = float(bounce[i])
    out["seconds"] = time.time() - t0
    if log is not None:
        log(f"landing search: {out['succeeded']} of {out['candidates']} landings re-balance"
            + (f"; chosen {out['values']} ({out['neighbours']} succeeding neighbours)" if i is not None else "")
            + f" ({out['seconds']:.0f} s)")
    return out


def _landing_repair(v_target, tol: float = 0.01, target: str = "v_takeoff"):
    """The hop's repair (:attr:`core.Problem.repair`): when the take-off met its target (within
    ``tol``) but the whole hop did not land and re-balance, :func:`search_landing` for this design."""
    def repair(pd: Params, verified: dict):
        e = verified.get(f"{target}_rel_error")
        if verified.get("ok") or (v_target is not None and (e is None or e > tol)):
            return None
        return search_landing(pd, log=print)
    return repair


def _push_setup(p: Params, options):
    """(plant, t_push, t_after, t_lift): the window and the lift check by the springs (T_LIFT's
    comment), ``options`` ``t_after`` / ``t_lift`` (s) override them."""
    t_push = round(float(np.asarray(p.hop.t_push)), 6)
    ms = bool(np.asarray(p.springs.main_enabled))
    t_lift = float(options.get("t_lift", T_LIFT_MAIN_SPRINGS if ms else T_LIFT))
    t_after = float(options.get("t_after", max(T_AFTER_MAIN_SPRINGS if ms else T_AFTER, t_lift)))
    if not 1e-3 <= t_lift <= t_after:
        from skippy_jax.params import ParamError
        raise ParamError(f"t_lift = {t_lift!r} s is out of range: must be >= 0.001 s and <= the window "
                         f"t_after = {t_after!r} s")
    return SP.build_skippy_plant(p), t_push, t_after, t_lift


def hop_evaluate(p: Params, variables, options):
    """``evaluate(x, v_target, weights=None, anchor=None, aims=None) -> Evaluation`` of the ``hop``
    objective with the target, the terms' weights and aims (:func:`hop_terms`) and the proximity
    term's anchor profile (V, (K,); default the model's) traced
    (``variables`` already mapped: :func:`build_hop`): one compile serves every target (a sweep
    of targets, or targets batched by ``jax.vmap``)."""
    plant, t_push, t_after, t_lift = _push_setup(p, options)
    key = profile_key(p).split(".")[1]

    target = options.get("target_metric", "v_takeoff")

    def evaluate(x, v_target, weights=None, anchor=None, aims=None):
        px = core.with_values(p, variables, x)
        prof = getattr(px.hop, key)
        if anchor is None:  # the model's profile
            anchor = jnp.asarray(getattr(p.hop, key))
        ref = SC.reference_state(plant, px, px.hop.q10_ref)
        f = push_features(plant, px, prof, ref.d, t_push, t_after, t_lift=t_lift)
        J, met, cons = hop_terms(f, px, prof, t_push, v_target, weights, anchor, aims, target)
        return core.Evaluation(objective=J, metrics=met, constraints=cons)

    return evaluate


def build_hop(p: Params, variables, targets, options) -> core.Problem:
    """The ``hop`` problem (module doc): the push's take-off at ``targets["v_takeoff"]`` (m/s)
    with the landing's start and the limits; ``verify`` the full hop (:func:`verify_hop`).

    ``variables``: the profile samples (``hop.profile[i]``; with ``springs.main_enabled`` they are
    ``hop.profile_main_springs[i]``: either name is accepted and mapped to the model's) and any
    other traced model key the push depends on (``springs.*``, ``kine.*``, ``dyn.*``). The landing
    gains (``hop.yield_gain``, ``hop.yield_damping``, their ``_main_springs`` twins) do not act
    during the push: varied, they are refused here (their search is the CEM's,
    :func:`skippy_jax.optimise.cem.search_profile` with ``landing_gains=True``).
    ``options``: ``t_after`` (s, the window after the push, default 0.03), ``weights`` (the
    terms' multipliers over :data:`DEFAULT_WEIGHTS`, :func:`hop_terms`; :data:`LANDING_WEIGHTS`
    turns the landing's-start terms on), ``hold_landing`` (default: with the main springs) the
    landing's-start terms held at the model's own hop (:data:`HOLD_WEIGHTS`, :func:`landing_aims`),
    ``aims`` ({"vx", "L", "cx"}: m/s, kg m^2/s, m) replacing some of those held values (e.g. the
    touchdown moved inside the landing's window: ``experiments.robust_window``), ``t_lift`` (:data:`T_LIFT`), ``robust``/``seed`` (:func:`_maybe_robust`)."""
    from skippy_jax.params import ParamError

    bad_aims = sorted(set(options.get("aims") or {}) - {"vx", "L", "cx"})
    if bad_aims:
        raise ParamError(f"options aims {bad_aims[0]!r} is unknown: must be among 'vx' (m/s), 'L' (kg m^2/s), 'cx' (m)")
    hold = bool(options.get("hold_landing", bool(np.asarray(p.springs.main_enabled))))
    if options.get("aims") and not hold:
        raise ParamError("options aims need the landing's start held (hold_landing = True; the default with the main springs)")
    variables = _remap_profile(p, variables)
    bad = [v.key for v in variables if core.split_key(v.key)[0] in _landing_keys(p) | {
        "hop.yield_gain", "hop.yield_damping", "hop.t_land"}]
    if bad:
        raise ParamError(f"--vary {bad[0]}: the landing gains do not act during the push, the hop "
                         f"objective's gradient path (when the whole hop does not land, skippy optimise searches them on "
                         f"whole hops: optimise.hop.search_landing; or the CEM: optimise.cem)")
    target, v_target = hop_target(p, targets)
    options = {**options, "target_metric": target}
    ev = hop_evaluate(p, variables, options)
    _, t_push, t_after, t_lift = _push_setup(p, options)
    aims = {**landing_aims(p, options), **(options.get("aims") or {})} if hold else None
    weights = {**(HOLD_WEIGHTS if hold else DEFAULT_WEIGHTS), **(options.get("weights") or {})}
    prob = core.Problem(name="hop", variables=variables, evaluate=lambda x: ev(x, v_target, weights, None, aims),
                        constraints=_hop_constraints(p, target),
                        verify=lambda pd: verify_hop(pd, v_target, target=target), grad_mode="forward",
                        repair=_landing_repair(v_target, target=target) if options.get("landing_search", True) else None,
                        notes=f"{target} {v_target} m/s through the push (t_push {t_push} s, window {t_after} s, "
                              f"the toe up {LIFT_HEIGHT * 1e3:g} mm {t_lift * 1e3:g} ms after it)"
                              + ("" if aims is None else ", the landing's start held at the model's hop ("
                                 + ", ".join(f"{k} {v:.4g}" for k, v in aims.items()) + ")"),
                        lr=HOP_ADAM_LR)
    return _maybe_robust(prob, p, options)


# With the main springs the hop has no foot placement (``hop.flight_gain_main_springs`` = 0: the
# series springs take the nut's motion in flight), so where the toe lands is the push's alone, and
# the re-balance window is narrow: the first main-springs optimum (15 L-BFGS steps at 1.0 m/s, the
# proximity term only, 2026-12-21) moved no sample by more than 0.6 V from the shipped profile,
# took off at 0.998 m/s, and fell (L after the push 0.15 -> 0.37 kg m^2/s, the CoM 36 mm behind
# the toe at the touchdown against the shipped hop's 12.6 mm), and none of 60 searched landings
# re-balanced. The hop objective with the main springs therefore holds the landing's start (vx,
# L, the predicted touchdown offset and the capture) at the model's own hop, the one that lands:
HOLD_WEIGHTS = {**LANDING_WEIGHTS, "prox": 1.0}


def landing_aims(p: Params, options=None) -> dict:
    """``{"vx", "L", "cx"}`` (m/s, kg m^2/s, m) of the model's own push (its profile from its
    equilibrium, :func:`push_features`, one forward compile): the aims of the held landing's-start
    terms (:data:`HOLD_WEIGHTS`)."""
    plant, t_push, t_after, t_lift = _push_setup(p, options or {})
    prof = jnp.asarray(getattr(p.hop, profile_key(p).split(".")[1]))

    @jax.jit
    def run(prof):
        ref = SC.reference_state(plant, p, p.hop.q10_ref)
        f = push_features(plant, p, prof, ref.d, t_push, t_after, t_lift=t_lift)
        return f.vx_after, f.L_after, f.cx_td

    vx, L, cx = (float(v) for v in run(prof))
    return {"vx": vx, "L": L, "cx": cx}


# Adam's learning rate on the hop objective: the runner's 0.05 (5 % of a sample's range a step) overshoots
# the take-off (measured, shortened push, target 0.6 m/s, 40 steps: v swings 0.43..0.72 m/s, the
# objective 168 -> 57 with rises to 3169); 0.02 swings less (best 71.9 in 30 steps), 0.01 falls
# steadily (168 -> 67.2 in 30 steps, v within 1 % from step 3: tests/test_optimise_hop.py)
HOP_ADAM_LR = 0.01


# the robust modifier's perturbations (options override: robust_dv, robust_latency, robust_offset, robust_gain)
ROBUST = {"dv": 0.2,  # V: std of the noise on every profile sample
          "latency": (4e-3, 5.6e-3),  # s: IMU latency, uniform (Ch. 3's measured range)
          "offset": 5e-3,  # m: CoM-estimate offset, uniform within +-
          "gain": 0.2}  # landing gains scaled by U(1 -+ gain)


def _maybe_robust(prob: core.Problem, p: Params, options) -> core.Problem:
    """``options["robust"]`` = N > 0: the objective averaged over N perturbed copies of the design
    (one vmapped call; common random numbers from ``options["seed"]``: the same N draws at every
    step, so the averaged objective stays smooth and deterministic), the metrics averaged, the
    constraints at their worst copy; ``verify`` the re-balance rate of :func:`verify_robust`.

    What the copies perturb: the profile samples (N(0, ``robust_dv`` V)). The IMU latency, the
    CoM-estimate offset and the landing gains act only on the closed loop, which the push (the
    gradient path, open loop from the static equilibrium) does not contain: they are drawn in
    ``verify`` (:func:`verify_robust`), not in the averaged objective."""
    n = int(options.get("robust", 0) or 0)
    if n <= 0:
        return prob
    seed = int(options.get("seed", 0))
    dv = float(options.get("robust_dv", ROBUST["dv"]))
    key = profile_key(p)
    is_prof = np.array([core.split_key(v.key)[0] == key for v in prob.variables])
    rng = np.random.default_rng(seed)
    noise = jnp.asarray(rng.standard_normal((n, len(prob.variables))) * dv * is_prof)
    sense = {c.name: c.sense for c in prob.constraints}
    base = prob.evaluate

    def evaluate(x):
        E = jax.vmap(base)(x[None, :] + noise)
        cons = {k: (jnp.max(v) if sense.get(k, "<=") == "<=" else jnp.min(v)) for k, v in E.constraints.items()}
        met = {k: jnp.mean(v) for k, v in E.metrics.items()}
        return core.Evaluation(objective=jnp.mean(E.objective), metrics=met, constraints=cons)

    n_verify = int(options.get("robust_verify", 200))

    def verify(pd):
        out = verify_robust(pd, n=n_verify, seed=seed, options=options)
        if prob.verify is not None:
            out["nominal"] = prob.verify(pd)
        return out

    return dataclasses.replace(prob, name=prob.name + "+robust", evaluate=evaluate, verify=verify,
                               notes=prob.notes + f"; robust: mean over {n} copies (profile noise {dv} V, seed {seed})")


def robust_draws(p: Params, n: int, seed: int = 0, options=None) -> dict:
    """The perturbations of :func:`verify_robust` (numpy, (n,) each; copy 0 unperturbed):
    ``latency`` (s, rounded to whole controller periods: the latency is a static option),
    ``offset`` (m), ``dv`` ((n, K) V added to the profile), ``gain`` (n,) the landing gains' factor."""
    o = {**{"robust_" + k: v for k, v in ROBUST.items()}, **(options or {})}
    rng = np.random.default_rng(seed + 1000)
    K = np.asarray(getattr(p.hop, profile_key(p).split(".")[1])).size
    h = float(np.asarray(p.sim.control_dt))
    lo, hi = o["robust_latency"]
    lat = np.round(rng.uniform(lo, hi, n) / h) * h
    off = rng.uniform(-1.0, 1.0, n) * o["robust_offset"]
    dv = rng.standard_normal((n, K)) * o["robust_dv"]
    gain = 1.0 + o["robust_gain"] * rng.uniform(-1.0, 1.0, n)
    lat[0], off[0], dv[0], gain[0] = 5e-3, 0.0, 0.0, 1.0
    return {"latency": lat, "offset": off, "dv": dv, "gain": gain}


def verify_robust(p: Params, n: int = 200, seed: int = 0, options=None, trials: bool = False) -> dict:
    """The re-balance rate of ``n`` perturbed whole hops of design ``p`` (:func:`robust_draws`:
    IMU latency U(4, 5.6) ms rounded to the 1 ms controller period, the CoM-estimate offset
    U(-5, 5) mm, N(0, 0.2 V) on every profile sample, the landing gains scaled by U(0.8, 1.2)):
    one vmapped :func:`skippy.hop.hop_rollout` per distinct latency (the latency is static: one
    compile each). Returns ``rebalance_rate``, ``n``, ``rebalanced`` (count), ``fell``, the rate per
    latency, and ``ok`` (rate >= 0.95); with ``trials`` also ``trials``: per hop (numpy, (n,)
    each) its draws (``latency`` s, ``offset`` m, ``gain``, ``dv`` (n, K) V) and the whole hop's
    ``rebalanced``, ``fell``, ``cx_touchdown`` (m), ``vx_liftoff``, ``vz_liftoff`` (m/s) and
    ``max_toe_after_landing`` (m), for finding what the failures have in common
    (``experiments.robust_window``)."""
    from skippy_jax.app import skippy_run as K

    dr = robust_draws(p, n, seed, options)
    prof = np.asarray(K.default_profile(p))
    ky, kd, _ = K.default_landing(p)
    plant, tree = K._models(p)
    b = float(np.asarray(p.motor.battery))
    q_ref = jnp.asarray(float(np.asarray(p.hop.q10_ref)))
    reb = np.zeros(n, bool)
    fell = np.zeros(n, bool)
    per = {}
    keep = ("cx_touchdown", "vx_liftoff", "vz_liftoff", "max_toe_after_landing")
    rows = {k: np.full(n, np.nan) for k in keep}
    ref = SC.reference_state(plant, p, q_ref)  # the start, compiled on its own (no derivative)
    for lat in np.unique(dr["latency"]):
        sel = np.flatnonzero(dr["latency"] == lat)
        bc = SC.BalanceConfig.from_params(p, imu_latency=float(lat), observer_delay=float(np.asarray(p.hop.observer_delay)))
        cfg = H.HopConfig.from_params(p, balance=bc)
        run = jax.jit(jax.vmap(lambda pr, off, g, ref: H.hop_rollout(
            plant, tree.obj, p, pr, q_ref=q_ref, cx_offset=off, config=cfg, yield_gain=ky * g,
            yield_damping=kd * g, ref=ref)[1], in_axes=(0, 0, 0, None)))
        m = run(jnp.asarray(np.clip(prof + dr["dv"][sel], -b, b)), jnp.asarray(dr["offset"][sel]),
                jnp.asarray(dr["gain"][sel]), ref)
        reb[sel] = np.asarray(m.rebalanced)
        fell[sel] = np.asarray(m.fell)
        for k in keep:
            rows[k][sel] = np.asarray(getattr(m, k))
        per[f"{lat * 1e3:.0f}ms"] = {"n": int(sel.size), "rebalanced": int(reb[sel].sum())}
    rate = float(reb.mean())
    out = {"rebalance_rate": rate, "n": int(n), "rebalanced": int(reb.sum()), "fell": int(fell.sum()),
           "nominal_rebalanced": bool(reb[0]), "per_latency": per, "ok": bool(rate >= 0.95)}
    if trials:
        out["trials"] = {**dr, "rebalanced": reb, "fell": fell, **rows}
    return out


# --------------------------------------------------------------------------------------------
# A small bounded L-BFGS (optax) for pareto() and the scripts; the runner (optimise/run.py) has
# the full one (schedules, --starts, history)
# --------------------------------------------------------------------------------------------


def _bounds(variables):
    lo = np.array([v.lo for v in variables], float)
    hi = np.array([v.hi for v in variables], float)
    return lo, hi


def to_unbounded(variables, x):
    """z with x = lo + (hi - lo) sigmoid(z) (bounds by reparameterisation)."""
    lo, hi = _bounds(variables)
    u = np.clip((np.asarray(x, float) - lo) / (hi - lo), 1e-9, 1 - 1e-9)
    return np.log(u) - np.log1p(-u)


def to_bounded(variables, z):
    lo, hi = _bounds(variables)
    return jnp.asarray(lo) + jnp.asarray(hi - lo) * jax.nn.sigmoid(z)


def lbfgs_step(problem: core.Problem, scalar=None, evaluate=None):
    """A jitted ``step(z, state, a) -> (z, state, value, grad_z)`` of ``optax.lbfgs`` (zoom line
    search) on ``scalar(evaluate(to_bounded(z), a))`` (default ``problem.evaluate(x)``, ``a``
    unused, and the objective), the gradient by forward mode where ``problem.grad_mode`` says so
    (:func:`core.reverse_via_forward`). ``a``: a traced argument (a target, weights), so that one
    compile serves many. Returns (step, init(z) -> state). The init state is strongly typed
    (:func:`core.strong_types`), so the step compiles once, not again at its second call (as it
    did before: 143 s more on the 2-core CPU, the test's shortened push); a backtracking
    (Armijo) line search compiles faster but stalled on the hop objective (an objective that rose
    and stayed at 66 where zoom reached 15 in 25 steps)."""
    import optax

    scalar = scalar or (lambda e: e.objective)
    evaluate = evaluate or (lambda x, a: problem.evaluate(x))
    ev = core.reverse_via_forward(evaluate) if problem.grad_mode == "forward" else evaluate
    opt = optax.lbfgs()

    @jax.jit
    def step(z, state, a):
        f = lambda z: scalar(ev(to_bounded(problem.variables, z), a))  # noqa: E731
        v, g = optax.value_and_grad_from_state(f)(z, state=state)
        u, state = opt.update(g, state, z, value=v, grad=g, value_fn=f)
        return optax.apply_updates(z, u), state, v, g

    return step, lambda z: core.strong_types(opt.init(z))


def minimise(problem: core.Problem, x0=None, steps: int = 30, rtol: float = 1e-6, step=None, log=None,
             arg=0.0):
    """L-BFGS from ``x0`` (default the variables' starts) for at most ``steps``, stopping when the
    objective changes by less than ``rtol`` relative in a step. Returns (x, history of
    objective values, each at the step's start); ``step``: a :func:`lbfgs_step` to reuse (one
    compile), ``arg`` its traced argument."""
    x0 = np.array([v.init for v in problem.variables]) if x0 is None else np.asarray(x0, float)
    step, init = step or lbfgs_step(problem)
    z = jnp.asarray(to_unbounded(problem.variables, x0))
    state = init(z)
    a = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), arg)
    hist = []
    for k in range(steps):
        z_new, state, v, g = step(z, state, a)
        hist.append(float(v))
        if log is not None:
            log(k, float(v), np.asarray(to_bounded(problem.variables, z)))
        if not np.isfinite(float(v)):
            break
        z = z_new
        if k > 0 and abs(hist[-2] - hist[-1]) <= rtol * max(abs(hist[-1]), 1e-12):
            break
    return np.asarray(to_bounded(problem.variables, z)), hist


# --------------------------------------------------------------------------------------------
# hop_height and balance_margin
# --------------------------------------------------------------------------------------------

# hop_height's natural variables beyond the profile (the model must have springs.main_enabled
# for the main springs' to act): the main springs, the ankle spring and its mounts
HEIGHT_KEYS = ("springs.main_L_R", "springs.main_theta", "springs.main_F25", "springs.ankle_F25",
               "springs.ankle_theta", "kine.p8x", "kine.p8y", "kine.p9x", "kine.p9y")
# default bounds (relative to the shipped value, or absolute in m for the mounts): a design
# neighbourhood where the leaf-spring model (Table 7.2) and the loops stay valid
HEIGHT_REL = {"springs.main_L_R": 0.15, "springs.main_theta": 0.15, "springs.main_F25": 0.4,
              "springs.ankle_F25": 0.4, "springs.ankle_theta": 0.15}
MOUNT_RANGE = 0.015  # m: the ankle spring's mounts moved at most this far (adjustable, Table 7.3)


def height_bounds(p: Params) -> dict:
    """Default bounds {key: (lo, hi)} of :data:`HEIGHT_KEYS` around ``p``'s values."""
    out = {}
    for k in HEIGHT_KEYS:
        sec, name = k.split(".")
        v = float(np.asarray(getattr(getattr(p, sec), name)))
        d = HEIGHT_REL[k] * abs(v) if k in HEIGHT_REL else MOUNT_RANGE
        out[k] = (v - d, v + d)
    return out


def balance_margin(plant: SP.SkippyPlant, mx_tree, p: Params):
    """|Gv| (m/m) at the static equilibrium at ``hop.q10_ref`` (the ankle at its loaded angle):
    the thesis's measure of the physical ability to balance (Sec. 6.1.5, 6.28: "proportional
    to |Gv|", impossible at Gv = 0), from the controller's model of the design ``p`` (traced:
    :func:`skippy.control.apply_controller_params`). Returns (|Gv|, Tc s)."""
    from skippy_jax.skippy import info as SI
    from skippy_jax.skippy import model as SM

    ref = SC.reference_state(plant, p, p.hop.q10_ref)
    q5 = SC.measure(plant, p, ref.d).q5
    pc = SC.controller_params(p)
    mx = SC.apply_controller_params(mx_tree, p)
    q = SM.balanced_q(mx, pc.kine, jnp.asarray(p.hop.q10_ref), q5, pc.contact.radius)
    cm = SI.skippy_controller_model(mx_tree, pc, q, jnp.zeros(10, q.dtype), mx=mx)
    return jnp.abs(cm.bal.Gv), cm.bal.Tc


def build_hop_height(p: Params, variables, targets, options) -> core.Problem:
    """``hop_height``: the highest hop (the CoM's ballistic rise above its standing height,
    predicted from the push's end) with the landing's start held (vx, L, the predicted touchdown
    offset: the ``hop`` objective's terms) and the same limits; the design's springs and mounts
    traced through the equilibrium, the push and (``verify``) the controller. ``options``:
    ``weights`` (terms' multipliers; ``height`` scales the rise term, default 1 per cm),
    ``t_after``."""
    hb = height_bounds(p)  # unbounded ranges (the schema's) closed to the default neighbourhood
    variables = tuple(dataclasses.replace(v, lo=v.lo if np.isfinite(v.lo) else hb[v.key][0],
                                          hi=v.hi if np.isfinite(v.hi) else hb[v.key][1])
                      if v.key in hb else v for v in _remap_profile(p, variables))
    plant, t_push, t_after, t_lift = _push_setup(p, options)
    key = profile_key(p).split(".")[1]
    weights = dict(options.get("weights") or {})
    w_h = float(weights.pop("height", 1.0))

    def evaluate(x):
        px = core.with_values(p, variables, x)
        prof = getattr(px.hop, key)
        ref = SC.reference_state(plant, px, px.hop.q10_ref)
        f = push_features(plant, px, prof, ref.d, t_push, t_after, t_lift=t_lift)
        J, met, cons = hop_terms(f, px, prof, t_push, None, weights)
        met["hop_height"] = f.apex
        met["landing_and_limits"] = J  # the objective less its height reward (pareto() keeps it whole)
        return core.Evaluation(objective=J - w_h * f.apex / 0.01, metrics=met, constraints=cons)

    prob = core.Problem(name="hop_height", variables=variables, evaluate=evaluate,
                        constraints=_hop_constraints(p), verify=lambda pd: verify_hop(pd, None),
                        repair=_landing_repair(None) if options.get("landing_search", True) else None,
                        grad_mode="forward", notes="maximise the predicted CoM rise; verify: the whole hop")
    return _maybe_robust(prob, p, options)


def build_balance_margin(p: Params, variables, targets, options) -> core.Problem:
    """``balance_margin``: maximise |Gv| at the reference (:func:`balance_margin`); no rollout."""
    plant = SP.build_skippy_plant(p)
    tree = SC.build_controller_tree(p)

    def evaluate(x):
        px = core.with_values(p, variables, x)
        gv, tc = balance_margin(plant, tree, px)
        return core.Evaluation(objective=-gv / 0.01, metrics={"balance_margin": gv, "Tc": tc}, constraints={})

    return core.Problem(name="balance_margin", variables=tuple(variables), evaluate=evaluate,
                        verify=None, grad_mode="forward", notes="|Gv| at the static equilibrium at hop.q10_ref")


# --------------------------------------------------------------------------------------------
# A Pareto front from weighted objectives, run batched
# --------------------------------------------------------------------------------------------


def pareto(p: Params, objectives=("hop_height", "balance_margin"), weights=None, options=None,
           variables=None, steps: int = 15, along=None):
    """Points of the front between ``objectives`` by weighted sums, all weights in one vmapped
    optax L-BFGS (each weight vector its own start and state): minimise sum_i w_i J_i(x) / |J_i(x0)|
    (each objective normalised by its value at the start, so that the weights compare like
    with like) plus, at full weight for every point, the landing and limit terms of any objective
    that reports them (metric ``landing_and_limits``: ``hop_height``'s objective less its height
    reward), so that no weighting trades the limits or the landing's start for the other objective
    (without it the pure balance-margin point left the valid region: a 36.9 m/s push, measured).
    ``weights``: (W, len(objectives)) (default 5 points from (1, 0) to (0, 1));
    ``variables``: default the profile samples and :data:`HEIGHT_KEYS` within :func:`height_bounds`
    (the model should have ``springs.main_enabled``). Returns a list of (weights, x, metrics)
    with metrics every objective's metrics at x (``hop_height``, ``balance_margin``, ...) and
    ``objective_<name>``. Writing the front (CSV, PNG, one design.toml per point) is the runner's
    (``--pareto``), with :func:`core.with_values`.

    ``along = (key, values)``: the epsilon-constraint method instead of weighted sums. ``key`` is
    one of ``variables`` (a scalar key); point k holds it at ``values[k]`` and minimises the first
    objective alone over the other variables (its landing and limit terms included), all points
    one vmapped L-BFGS; the other objectives are evaluated at each point's optimum. Why (measured,
    README "Co-design"): the weighted sums of hop height and |Gv| over the profile and the springs
    found one point, every weighting pinned by the push's limit terms; |Gv| depends on the standing
    posture ``hop.q10_ref`` (0.93 at 40 mm, 0.86 at 48 mm, 0.77 at 70 mm), which also sets the
    push's stroke, so holding the posture and asking for the highest hop from it traces the
    trade-off point by point, non-convex parts included (which weighted sums cannot reach). The
    returned weights are then ``[1, 0, ...]`` and each point's metrics carry ``along_value``."""
    if along is not None:
        return _pareto_along(p, objectives, along, options, variables, steps)

    options = dict(options or {})
    if variables is None:
        variables = make_variables(p, [profile_key(p)] + list(HEIGHT_KEYS), height_bounds(p))
    probs = [core.OBJECTIVES[o].build(p, variables, dict(core.OBJECTIVES[o].default_targets), options)
             for o in objectives]
    variables = probs[0].variables

    def all_eval(x):
        es = [pr.evaluate(x) for pr in probs]
        return jnp.stack([e.objective for e in es]), [e.metrics for e in es]

    def rest_of(mets, ws):
        """The landing and limit terms every point keeps whole: each objective's own share already
        counts them ``w_i`` times, so add them ``1 - w_i`` times (``w_i`` normalised)."""
        r = 0.0
        for i, m in enumerate(mets):
            if "landing_and_limits" in m:
                r = r + (1.0 - ws[i]) * m["landing_and_limits"] / scale[i]
        return r

    x0 = np.array([v.init for v in variables])
    J0 = np.abs(np.asarray(jax.jit(lambda x: all_eval(x)[0])(jnp.asarray(x0))))
    scale = jnp.asarray(np.maximum(J0, 1e-6))
    W = np.asarray(weights if weights is not None else
                   [(1 - a, a) for a in np.linspace(0.0, 1.0, 5)], float).reshape(-1, len(objectives))
    def f(z, w):
        J, mets = all_eval(to_bounded(variables, z))
        return jnp.sum(w * J / scale) + rest_of(mets, w / jnp.sum(w))

    z = _batched_lbfgs(f, np.tile(to_unbounded(variables, x0), (W.shape[0], 1)), jnp.asarray(W), steps)
    X = np.asarray(jax.vmap(lambda z: to_bounded(variables, z))(z))
    return [(W[i].tolist(), X[i], m) for i, m in enumerate(_point_metrics(all_eval, X, objectives))]


def _batched_lbfgs(f, z0, args, steps: int):
    """``steps`` optax L-BFGS steps on ``f(z, a)`` for every row of ``z0`` with its row of ``args``,
    one vmapped, jitted step (forward-mode gradient: few variables through the push). Returns z."""
    import optax

    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=20))

    def vg(z, a):
        g, v = jax.jacfwd(lambda z: (lambda o: (o, o))(f(z, a)), has_aux=True)(z)
        return v, g

    def upd(z, state, a, v, g):
        u, state = opt.update(g, state, z, value=v, grad=g, value_fn=lambda z: f(z, a))
        return optax.apply_updates(z, u), state

    vg_b, upd_b = jax.jit(jax.vmap(vg)), jax.jit(jax.vmap(upd))
    z = jnp.asarray(z0)
    state = core.strong_types(jax.vmap(opt.init)(z))
    for _ in range(steps):
        v, g = vg_b(z, args)
        z, state = upd_b(z, state, args, v, g)
    return z


def _point_metrics(all_eval, X, objectives) -> list[dict]:
    """Every objective's metrics and ``objective_<name>`` at each row of ``X`` (one vmapped call)."""
    Js, mets = jax.jit(jax.vmap(all_eval))(jnp.asarray(X))
    out = []
    for i in range(np.shape(X)[0]):
        m = {}
        for mi in mets:
            m.update({k: float(np.asarray(v)[i]) for k, v in mi.items()})
        m.update({f"objective_{o}": float(np.asarray(Js)[i, j]) for j, o in enumerate(objectives)})
        out.append(m)
    return out


def _pareto_along(p: Params, objectives, along, options, variables, steps):
    """:func:`pareto`'s epsilon-constraint method (``along = (key, values)``)."""
    options = dict(options or {})
    key, values = along
    values = np.asarray(values, float).reshape(-1)
    if variables is None:
        variables = make_variables(p, [profile_key(p), key], {key: (float(values.min()), float(values.max()))})
    probs = [core.OBJECTIVES[o].build(p, variables, dict(core.OBJECTIVES[o].default_targets), options)
             for o in objectives]
    variables = probs[0].variables
    names = [v.key for v in variables]
    if key not in names:
        raise ValueError(f"pareto(along=({key!r}, ...)): {key!r} is not one of the varied keys {names}")
    j = names.index(key)
    free = [i for i in range(len(variables)) if i != j]
    fvars = [variables[i] for i in free]
    x0 = np.array([v.init for v in variables])

    def full_x(zf, a):
        xf = to_bounded(fvars, zf)
        return jnp.concatenate([xf[:j], jnp.reshape(a, (1,)).astype(xf.dtype), xf[j:]])

    scale = float(max(abs(float(jax.jit(lambda x: probs[0].evaluate(x).objective)(jnp.asarray(x0)))), 1e-6))

    def f(zf, a):
        return probs[0].evaluate(full_x(zf, a)).objective / scale

    A = jnp.asarray(values)
    z = _batched_lbfgs(f, np.tile(to_unbounded(fvars, x0[free]), (len(values), 1)), A, steps)
    X = np.asarray(jax.vmap(full_x)(z, A))

    def all_eval(x):
        es = [pr.evaluate(x) for pr in probs]
        return jnp.stack([e.objective for e in es]), [e.metrics for e in es]

    w = [1.0] + [0.0] * (len(objectives) - 1)
    return [(w, X[i], {"along_value": float(values[i]), **m})
            for i, m in enumerate(_point_metrics(all_eval, X, objectives))]


# --------------------------------------------------------------------------------------------
# Registration
# --------------------------------------------------------------------------------------------

core.register(core.ObjectiveSpec(
    name="hop", kinds=("skippy2d",), natural_vary=("hop.profile",), default_targets={"v_takeoff": 1.0},
    default_targets_for=lambda p: dict([hop_target(p, {})]), one_target=True,
    target_ranges={k: (0.0, 3.0, "m/s") for k in HOP_TARGETS},
    build=build_hop, map_variables=_remap_profile,
    doc="take-off at --target v_takeoff=V (m/s, the CoM's vz at the push's end) or v_liftoff=V (where the toe "
        "leaves the ground; the default with the main springs) through the push, landing-ready, within the "
        "battery, the 30 A driver limit, the hip stops and toe contact; verify: the whole hop"))
core.register(core.ObjectiveSpec(
    name="hop_height", kinds=("skippy2d",), natural_vary=("hop.profile",) + HEIGHT_KEYS, default_targets={},
    build=build_hop_height, map_variables=_remap_profile, doc="the highest hop within the same limits, with the springs and the ankle mounts "
                                "(use a model with springs.main_enabled = true for the main springs to act)"))
core.register(core.ObjectiveSpec(
    name="balance_margin", kinds=("skippy2d",), natural_vary=("kine.p8x", "kine.p8y", "kine.p9x", "kine.p9y"),
    default_targets={}, build=build_balance_margin,
    doc="|Gv| at the reference (the physical ability to balance, Sec. 6.1.5); for pareto()"))
