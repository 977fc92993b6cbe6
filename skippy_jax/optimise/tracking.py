"""Objective ``tracking`` (double pendulums, Chs. 4-6): the contact radius and the poles that track
a command best within the actuator's limits, by gradient through the closed loop.

The rollout is :func:`skippy_jax.dp.loop.run` (the one DP loop, 1 kHz controller, 5 kHz plant),
whose design values are traced: the LoopSpec (plant and controller MJCF, options, rates) is built
once from the start design, and every value of ``x`` (``control.lambda4``, ``contact.radius``,
``control.lambda23``, ...) goes in through :func:`~skippy_jax.optimise.core.with_values`, so no
step of the optimiser recompiles anything.

Objective (rad): the RMS of the actuated joint ``q2`` minus the command ``q_c`` over the run (the
tracking error a user sees: lag behind the command included; ``skippy simulate``'s ``rms_error``
measures ``q2`` against the theoretical response ``q_t`` of the same lambda4 instead, and is
reported as a metric) plus a smooth penalty on the limits:

* ``actuation="torque"``: the joint torque above ``0.95 * max_torque`` (``--max-torque`` N m,
  default ``actuator.slip_torque``), ``penalty_weight * mean(s softplus((|tau|/T - 0.95)/s))^2``
  with ``s = 0.01``: smooth, so central differences agree with the gradient; the 5 % margin keeps
  the optimum's peak torque under the limit (the verification checks ``max_abs_torque <= T``);
* ``actuation="motor"``: the same on the slip torque, the voltage asked of the battery and the
  current asked of the driver (``actuator.slip_torque``, ``.battery``, ``.current_limit``).

A run that falls or diverges is scored ``FALL_SCORE`` rad (a flat value, zero gradient), never NaN.

``verify`` reruns the design with :func:`skippy_jax.app.dp_run.run` (what ``skippy simulate
DIR/design.toml --command C`` runs) and is ok when it balanced and stayed within the limits.
``--robust N`` averages the objective over N perturbed copies (common random numbers from
``--seed``): a CoM-estimate error up to 5 mm (``SensorParams.com_bias``, traced) and plant body
masses scaled by 0.9-1.1 while the controller keeps the nominal model (a scaling of the
controller's gains relative to the plant). The IMU latency is a static option of the DP loop
(``LoopOptions.imu_latency``, whole controller samples), so the robust copies share one latency,
``robust_latency_ms`` (default 5 ms, the spec's), rather than a spread over 4-5.6 ms.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.params import ParamError, Params, SCHEMAS
from skippy_jax.optimise.core import Constraint, Evaluation, ObjectiveSpec, Problem, register, with_values

# a short command for demonstrations and tests: a 0.3 rad minimum-jerk step of q2, 0.8 s
DEMO_COMMAND = "smooth_step:amplitude=0.3,t_step=0.35,rise=0.2,duration=0.8"
FALL_SCORE = 10.0  # rad: the objective of a run that fell or diverged
MARGIN = 0.05  # the penalty starts 5 % below each limit
SOFT = 0.01  # softplus width, in units of the limit
PENALTY_WEIGHT = 1000.0  # rad per unit of mean squared relative excess
ROBUST_COM_BIAS = 0.005  # m, the CoM-estimate error of the robust copies (uniform +-)
ROBUST_MASS_SCALE = 0.1  # plant body masses scaled by 1 +- this (uniform)

# sane default bounds (intersected with the key's valid range; Sec. 6.1.5: rolling_dp's Gv = 0 at
# r = 0.1055 m, so the radius stays below 0.08 m unless the model's own radius is larger)
_BOUNDS = {"control.lambda4": (-60.0, -4.0), "control.lambda23": (-40.0, -1.0)}
_ROLLING = ("rolling", "slope")


def default_bounds(p: Params, key: str):
    """(lo, hi) the objective proposes for ``key`` before the schema's range is applied, or None."""
    if key in _BOUNDS:
        return _BOUNDS[key]
    if key == "contact.radius":
        r0 = float(np.asarray(p.contact.radius))
        hi = 0.08 if r0 < 0.06 else 1.5 * r0
        if "joint_height" in p.body1:
            hi = min(hi, 0.9 * float(np.asarray(p.body1.joint_height)))
        return (0.0 if r0 < 0.06 else 0.5 * r0, hi)
    return None


def default_vary(p: Params) -> tuple[str, ...]:
    """lambda4, plus the radius on rolling machines (the rolling or slope controller)."""
    from skippy_jax.app.dp_run import default_controller

    if default_controller(p) in _ROLLING and not bool(p.contact.get("pinned", False)):
        return ("control.lambda4", "contact.radius")
    return ("control.lambda4",)


def _command(p: Params, options):
    """The command to track: a Command, a thesis command's name or a CSV file (``dp_run.load_command``),
    or ``NAME:key=value,...`` (the named command with its arguments, e.g.
    ``smooth_step:amplitude=0.3,t_step=0.35,rise=0.2,duration=0.8``), which is sampled and read back
    through its CSV (``command_csv``) so that ``skippy simulate --command DIR/command.csv`` runs
    exactly the optimised command."""
    c = options.get("command")
    if c is None:
        raise ParamError("objective tracking needs --command (a thesis command name or a CSV file t,q)")
    return _command_and_csv(c, float(np.asarray(p.sim.control_dt)))[0]


def _command_and_csv(c, dt: float):
    """(Command, CSV text or None) of a ``--command`` value (see :func:`_command`)."""
    import os
    import tempfile

    from skippy_jax.app import dp_run
    from skippy_jax.signals import commands as cmds

    if not isinstance(c, str):
        return c, None
    name, colon, args = c.partition(":")
    if not colon or os.path.exists(c):
        return dp_run.load_command(c, dt), None
    if name not in cmds.COMMANDS:
        raise ParamError(f"--command {name!r} is unknown: must be one of {', '.join(cmds.COMMANDS)} "
                         f"(NAME:key=value,... gives its arguments) or a CSV file with a header line 't,q'")
    kw = {}
    for item in args.split(","):
        k, eq, v = item.partition("=")
        if not eq:
            raise ParamError(f"--command {c!r}: expected NAME:key=value,... "
                             f"e.g. smooth_step:amplitude=0.3,duration=0.8")
        try:
            kw[k.strip()] = float(v)
        except ValueError:
            raise ParamError(f"--command {c!r}: {k.strip()} = {v!r} is not a number") from None
    try:
        cm = cmds.get_command(name, dt, **kw)
    except TypeError as e:
        raise ParamError(f"--command {c!r}: {e}") from None
    except ValueError as e:
        raise ParamError(f"--command {c!r}: {e}") from None
    text = "t,q\n" + "".join(f"{t!r},{q!r}\n" for t, q in zip(cm.t.tolist(), cm.q.tolist()))
    fd, path = tempfile.mkstemp(suffix=".csv")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        return cmds.load_csv(path, dt), text
    finally:
        os.unlink(path)


def check(p: Params, variables, targets, options):
    """Every option checked before anything is compiled (ParamError naming it)."""
    _command(p, options)
    act = options.get("actuation") or "torque"
    if act not in ("torque", "motor"):
        raise ParamError(f"--actuation {act!r} is unknown: must be 'torque' or 'motor'")
    T = _max_torque(p, targets, options)
    if not (0.0 < T <= 50.0):
        raise ParamError(f"--max-torque {T!r} N m is out of range: must be > 0 and <= 50")
    if options.get("pareto"):
        raise ParamError("--pareto is not supported by objective tracking (a skippy2d objective option)")
    lat = float(options.get("robust_latency_ms", 5.0))
    if not (0.0 <= lat <= 20.0):
        raise ParamError(f"robust_latency_ms = {lat!r} ms is out of range: must be >= 0 and <= 20")


def _max_torque(p, targets, options) -> float:
    if targets.get("max_abs_torque") is not None:
        return float(targets["max_abs_torque"])
    if options.get("max_torque") is not None:
        return float(options["max_torque"])
    return float(np.asarray(p.actuator.slip_torque))


def _soft_excess(a, limit):
    """mean((s softplus((|a|/limit - (1 - MARGIN))/s))^2): smooth, ~0 well below the limit."""
    u = jnp.abs(a) / limit - (1.0 - MARGIN)
    return jnp.mean((SOFT * jax.nn.softplus(u / SOFT)) ** 2)


_CACHE: dict = {}


def _leaf_key(p: Params):
    leaves, treedef = jax.tree_util.tree_flatten(p)
    return (str(treedef), tuple(np.asarray(x).tobytes() for x in leaves))


def build(p: Params, variables, targets, options) -> Problem:
    """The tracking :class:`Problem` (module docstring). Same inputs, same ``evaluate`` object: a
    second build finds the first's compiled functions (the runner's jits key on it)."""
    from skippy_jax.app import dp_run
    from skippy_jax.dp import loop
    from skippy_jax.dp.model import build_tree
    from skippy_jax.dp.plants import make_plant

    check(p, variables, targets, options)
    cmd, cmd_csv = _command_and_csv(options.get("command"), float(np.asarray(p.sim.control_dt)))
    plant_kind = options.get("plant") or "ideal"
    actuation = options.get("actuation") or "torque"
    controller = options.get("controller") or dp_run.default_controller(p)
    T = _max_torque(p, targets, options)
    robust = int(options.get("robust") or 0)
    seed = int(options.get("seed") or 0)
    lat_ms = float(options.get("robust_latency_ms", 5.0))
    weight = float(options.get("penalty_weight", PENALTY_WEIGHT))
    variables = tuple(variables)
    ctrl_dt = float(np.asarray(p.sim.control_dt))
    n_sub = int(round(ctrl_dt / float(np.asarray(p.sim.dt))))
    key = (_leaf_key(p), tuple(variables), np.asarray(cmd.q).tobytes(), np.asarray(cmd.dq).tobytes(),
           plant_kind, actuation, controller, T, robust, seed, lat_ms, weight, jax.config.jax_enable_x64)
    if key in _CACHE:
        return _CACHE[key]

    pl = make_plant(p, plant_kind)
    tree = build_tree(p)
    if robust:
        opts = loop.LoopOptions(actuation=actuation, imu_latency=int(round(lat_ms * 1e-3 / ctrl_dt)))
    else:
        opts = loop.TORQUE if actuation == "torque" else loop.LoopOptions(actuation="motor")
    spec = loop.LoopSpec(plant=pl.model, tree=tree, plant_kind=plant_kind, controller=controller, options=opts,
                         substeps=n_sub, control_dt=ctrl_dt)
    dtype = jnp.result_type(float)
    qc, dqc, ddqc = (jnp.asarray(np.asarray(a), dtype) for a in (cmd.q, cmd.dq, cmd.ddq))
    if robust:
        rng = np.random.default_rng(seed)
        bias = jnp.asarray(rng.uniform(-ROBUST_COM_BIAS, ROBUST_COM_BIAS, robust), dtype)
        scale = jnp.asarray(rng.uniform(1 - ROBUST_MASS_SCALE, 1 + ROBUST_MASS_SCALE, (robust, 2)), dtype)

    def score(tr, m, pp):
        e = tr.y[:, 1] - tr.qc
        e = jnp.where(jnp.isfinite(e), e, 0.0)
        rms_cmd = jnp.sqrt(jnp.mean(e**2))
        if actuation == "torque":
            pen = _soft_excess(tr.tau, T)
        else:
            pen = (_soft_excess(tr.tau, pp.actuator.slip_torque) + _soft_excess(tr.demand_voltage, pp.actuator.battery)
                   + _soft_excess(tr.demand_current, pp.actuator.current_limit))
        obj = rms_cmd + weight * pen
        ok = m.balanced & jnp.isfinite(obj)
        return jnp.where(ok, obj, FALL_SCORE), rms_cmd, pen

    def evaluate(x) -> Evaluation:
        pp = with_values(p, variables, x)
        if not robust:
            tr, m, Ts = loop.run(spec, pp, qc, dqc, ddqc)
            obj, rms_cmd, pen = score(tr, m, pp)
        else:
            def copy(b, s):
                plant_p = pp.set("body1.mass", pp.body1.mass * s[0]).set("body2.mass", pp.body2.mass * s[1])
                tr, m, Ts = _mismatched(spec, plant_p, pp, qc, dqc, ddqc, loop.SensorParams(com_bias=b))
                return score(tr, m, plant_p), (tr, m, Ts)

            (objs, rmss, pens), (trs, ms, Tss) = jax.vmap(copy)(bias, scale)
            obj, rms_cmd, pen = jnp.mean(objs), jnp.mean(rmss), jnp.mean(pens)
            tr = jax.tree_util.tree_map(lambda a: a[0], trs)
            # the worst copy's metrics (all balanced, the largest errors and torques)
            m = jax.tree_util.tree_map(lambda a: jnp.min(a) if a.dtype == bool else jnp.max(a), ms)
            Ts = Tss[0]
        metrics = {"rms_command_error": rms_cmd, "rms_error": m.rms_error, "max_error": m.max_error,
                   "max_abs_torque": m.max_abs_torque, "penalty": pen,
                   "balanced": m.balanced.astype(dtype), "Tc_star": Ts}
        cons = {"max_abs_torque": m.max_abs_torque}
        if actuation == "motor":
            cons.update(max_demand_voltage=jnp.max(tr.demand_voltage), max_demand_current=jnp.max(tr.demand_current))
        return Evaluation(objective=obj, metrics=metrics, constraints=cons)

    if actuation == "torque":
        constraints = (Constraint("max_abs_torque", T, "N m"),)
    else:
        a = p.actuator
        constraints = (Constraint("max_abs_torque", float(np.asarray(a.slip_torque)), "N m"),
                       Constraint("max_demand_voltage", float(np.asarray(a.battery)), "V"),
                       Constraint("max_demand_current", float(np.asarray(a.current_limit)), "A"))

    def verify(pd: Params) -> dict:
        try:
            tr, m, info = dp_run.run(pd, cmd, plant=plant_kind, controller=controller, actuation=actuation)
        except ParamError as e:  # e.g. Gv = 0 (Sec. 6.1.5): refused by skippy simulate too
            return {"ok": False, "error": str(e)}
        md = loop.metrics_dict(m)
        md.update(dp_run.limits_report(m))
        e = np.asarray(tr.y)[:, 1] - np.asarray(tr.qc)
        md["rms_command_error"] = float(np.sqrt(np.mean(e**2)))
        md["Tc_star"] = float(np.asarray(info["Tc_star"][0]))
        md["dtype"] = str(np.asarray(tr.y).dtype)  # skippy optimise runs float64; skippy simulate (DP) float32
        lim = md["max_abs_torque"] <= T if actuation == "torque" else md["within_limits"]
        md["ok"] = bool(md["balanced"] and lim)
        md["ok_means"] = ("balanced and max_abs_torque <= %g N m" % T if actuation == "torque"
                          else "balanced and within_limits")
        given = options.get("command")
        shown = "DIR/command.csv" if cmd_csv is not None else (given if isinstance(given, str) else "<Command>")
        md["simulate"] = f"skippy simulate DIR/design.toml --command {shown} --plant {plant_kind} " \
                         f"--controller {controller} --actuation {actuation}"
        return md

    prob = Problem(name="tracking", unit="rad", variables=variables, evaluate=evaluate, constraints=constraints,
                   verify=verify,
                   grad_mode="forward" if len(variables) <= 4 else "reverse",
                   files={"command.csv": cmd_csv} if cmd_csv is not None else {},
                   notes=f"RMS(q2 - q_c) of a {len(cmd.q) * ctrl_dt:g} s command, {actuation} mode, "
                         f"{plant_kind} plant, {controller} controller, torque limit {T:g} N m"
                         + (f", robust over {robust} copies" if robust else ""))
    _CACHE[key] = prob
    return prob


def _mismatched(spec, plant_p: Params, ctrl_src: Params, qc, dqc, ddqc, sensors):
    """One closed loop whose plant has ``plant_p`` while the controller keeps ``ctrl_src``'s model
    (the robust copies): :func:`loop.closed_loop` with the controller model of ``ctrl_src``."""
    from skippy_jax.dp import loop
    from skippy_jax.dp import plants as pl
    from skippy_jax.dp.control import controller_params, tc_star

    plant = pl.plant_from_model(spec.plant_kind, spec.plant)
    pc, contact = controller_params(ctrl_src, spec.controller)
    motor = loop.motor_from_params(plant_p)
    tr = loop.closed_loop(plant, spec.tree, plant_p, pc, contact, qc, dqc, ddqc, sensors=sensors, motor=motor,
                          options=spec.options, law=_law(spec.controller), substeps=spec.substeps,
                          control_dt=spec.control_dt)
    return tr, loop.metrics(tr, motor), tc_star(spec.tree, pc, contact)


def _law(controller: str):
    """The balance law of ``controller`` (dp.loop.run's choice): the RWP special case or the general one."""
    if controller == "rwp":
        from skippy_jax.dp import rwp

        return rwp.control_law
    from skippy_jax.dp.control import control_law

    return control_law


def _valid_torque_range():
    return (0.0, 50.0, "N m")


TRACKING = register(ObjectiveSpec(
    name="tracking", kinds=("double_pendulum",), natural_vary=("control.lambda4", "contact.radius"),
    default_targets={}, build=build, needs_command=True,
    doc="RMS tracking error of --command (q2 - q_c) within the torque (or motor) limits; vary the contact "
        "radius and the poles (control.lambda4, control.lambda23)",
    target_ranges={"max_abs_torque": _valid_torque_range()},
    default_vary=default_vary, default_bounds=default_bounds, check=check,
    accepts=("command", "plant", "actuation", "max_torque", "robust", "seed", "controller", "penalty_weight",
             "robust_latency_ms")))
