"""Parameter files: TOML in SI units -> a validated, registered pytree of design parameters.

A model file (``models/*.toml``) names its ``machine`` and ``kind`` and holds sections of
numbers (``[contact]``, ``[body1]``, ``[kine]``, ...). :func:`load` reads it, applies dotted
overrides (``load(path, **{"contact.radius": 0.04})``, the same keys as ``skippy info --set``),
checks every value against the schema of its kind *before anything is compiled* and returns a
:class:`Params` pytree: numbers are traced leaves (``vmap`` and ``grad`` flow into them),
strings, booleans and integers are static.

Errors name the key, the value, the unit and the valid range::

    ValueError: models/rolling_dp.toml: body1.mass = -1.0 kg is out of range: must be > 0
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Params", "Section", "Spec", "load", "load_dict", "SCHEMAS", "parse_value", "ParamError",
           "validated_values", "shipped_section", "check_option", "IMU_LATENCY_MS"]


class ParamError(ValueError):
    """A parameter file or override is invalid (names key, value, unit and valid range)."""


# --------------------------------------------------------------------------------------------
# Pytree containers
# --------------------------------------------------------------------------------------------


@jax.tree_util.register_pytree_with_keys_class
class Section:
    """A named group of parameters with attribute access.

    Numbers are pytree leaves; strings, booleans and integers are static aux data. Derived
    quantities (e.g. Skippy's ``kine.d05``) are computed on access from the leaves, so they
    follow ``vmap``/``grad`` of the numbers they depend on.
    """

    __slots__ = ("_name", "_leaves", "_static")

    def __init__(self, name: str, leaves: Mapping[str, Any], static: Mapping[str, Any] = ()):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_leaves", dict(leaves))
        object.__setattr__(self, "_static", dict(static))

    def __getattr__(self, key: str):
        leaves = object.__getattribute__(self, "_leaves")
        if key in leaves:
            return leaves[key]
        static = object.__getattribute__(self, "_static")
        if key in static:
            return static[key]
        name = object.__getattribute__(self, "_name")
        fn = DERIVED.get(name, {}).get(key)
        if fn is not None:
            return fn(self)
        raise AttributeError(f"section [{name}] has no parameter {key!r}")

    def __setattr__(self, key, value):
        raise dataclasses.FrozenInstanceError("Section is frozen: use .replace(key=value)")

    def __contains__(self, key: str) -> bool:
        return key in self._leaves or key in self._static

    def get(self, key: str, default=None):
        try:
            return getattr(self, key)
        except AttributeError:
            return default

    def replace(self, **kw) -> "Section":
        leaves, static = dict(self._leaves), dict(self._static)
        for k, v in kw.items():
            if k in static:
                static[k] = v
            else:
                leaves[k] = v
        return Section(self._name, leaves, static)

    def keys(self):
        return list(self._leaves) + list(self._static)

    def as_dict(self) -> dict:
        out = {k: v for k, v in self._static.items()}
        for k, v in self._leaves.items():
            out[k] = v.as_dict() if isinstance(v, Section) else v
        return out

    def tree_flatten_with_keys(self):
        keys = sorted(self._leaves)
        children = [(jax.tree_util.GetAttrKey(k), self._leaves[k]) for k in keys]
        aux = (self._name, tuple(keys), tuple(sorted(self._static.items())))
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        name, keys, static = aux
        return cls(name, dict(zip(keys, children)), dict(static))

    def __repr__(self):
        items = ", ".join(f"{k}={v!r}" for k, v in {**self._static, **self._leaves}.items())
        return f"{self._name}({items})"


@jax.tree_util.register_pytree_with_keys_class
class Params(Section):
    """All parameters of one machine: ``p.machine`` (str), ``p.kind`` (str), sections as attributes."""

    def __init__(self, leaves, static):
        super().__init__("params", leaves, static)

    @classmethod
    def tree_unflatten(cls, aux, children):
        _, keys, static = aux
        return cls(dict(zip(keys, children)), dict(static))

    def replace(self, **kw) -> "Params":
        s = super().replace(**kw)
        return Params(s._leaves, s._static)

    def set(self, dotted: str, value) -> "Params":
        """Out-of-place update of one dotted key with a (possibly traced) number.

        A concrete value (a Python number, bool, string or list, or a NumPy array) is checked against
        the key's schema like a model file's (ParamError naming key, value, unit and range); a JAX
        array or tracer (vmap, grad, a sweep's values) is not (its values are not known here)."""
        if not isinstance(dotted, str) or "." not in dotted:
            raise ParamError(f"Params.set({dotted!r}, ...): expected a dotted key section.key, e.g. contact.radius")
        sec, key = dotted.split(".", 1)
        schema = SCHEMAS.get(self._static.get("kind"), {})
        if schema and dotted not in schema:
            raise ParamError(f"Params.set: {dotted} = {value!r} is an unknown key for kind "
                             f"{self._static.get('kind')!r}; known keys: {', '.join(sorted(schema))}")
        if schema and not isinstance(value, jax.Array) and not isinstance(value, jax.core.Tracer):
            v = value.tolist() if isinstance(value, np.ndarray) else value
            if schema[dotted].type == "array" or np.ndim(v) == 0:
                src = f"Params.set({self._static.get('source', '')})"
                self._check_cross_keys(src, dotted, _check(src, dotted, v, schema[dotted]))
        old = getattr(getattr(self, sec), key)
        if isinstance(old, jax.Array) and not isinstance(value, jax.core.Tracer):
            value = jnp.asarray(value, dtype=old.dtype)
        return self.replace(**{sec: getattr(self, sec).replace(**{key: value})})

    def _check_cross_keys(self, src: str, dotted: str, value):
        """The model file's cross-key geometry checks (:func:`_check_dp_geometry`,
        :func:`_check_skippy_geometry`: the circle below joint 2, the rocker/screw triangle over
        the nut's travel, q10_ref inside it, the profiles within the battery, ...) on this model
        with ``dotted`` = ``value``: a single key's range cannot see them. Skipped when any other
        leaf is traced (inside jit/vmap its value is not known here)."""
        kind = self._static.get("kind")
        if kind not in ("double_pendulum", "skippy2d"):
            return
        values = {}
        for sname in self.keys():
            sec = getattr(self, sname)
            if not isinstance(sec, Section):
                continue
            for k in sec.keys():
                v = getattr(sec, k)
                if isinstance(v, jax.core.Tracer):
                    return
                if isinstance(v, (jax.Array, np.ndarray)):  # float32 leaves as their shortest decimal
                    a = np.asarray(v)
                    if a.dtype == np.float32:
                        a = np.array([float(str(x)) for x in a.ravel()]).reshape(a.shape)
                    v = a.tolist()
                values[f"{sname}.{k}"] = v
        values[dotted] = value
        schema = SCHEMAS[kind]
        try:
            (_check_dp_geometry if kind == "double_pendulum" else _check_skippy_geometry)(src, values, schema)
        except ParamError as e:  # name the key that was set: the message may be about its partner
            raise ParamError(f"{src}: with {dotted} = {value!r}: {str(e).removeprefix(src + ': ')}") from None

    def __repr__(self):
        return f"Params(machine={self._static.get('machine')!r}, kind={self._static.get('kind')!r})"


# --------------------------------------------------------------------------------------------
# Schema
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Spec:
    """Schema of one key: unit, valid range (``lo < x`` when ``lo_open``), default, type."""

    unit: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    default: Any = None  # None: required
    type: str = "float"  # float | int | bool | str | array (a list of floats, each in range)
    doc: str = ""
    choices: tuple = ()
    min_len: int = 2  # array: the fewest elements

    def range_text(self) -> str:
        if self.type == "array":
            return f"{self.min_len} or more numbers, each {self.scalar().range_text().removeprefix('must be ')}"
        if self.type == "str":
            return "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        if self.type == "bool":
            return "true or false"
        lo = "" if self.lo == -math.inf else f"{'>' if self.lo_open else '>='} {self.lo:g}"
        hi = "" if self.hi == math.inf else f"{'<' if self.hi_open else '<='} {self.hi:g}"
        if lo and hi:
            return f"must be {lo} and {hi}"
        if lo or hi:
            return f"must be {lo or hi}"
        return "any finite number"

    def scalar(self) -> "Spec":
        """The spec of one element of an array key."""
        return dataclasses.replace(self, type="float", default=None)


def _pos(unit, doc="", default=None):
    return Spec(unit, lo=0.0, lo_open=True, default=default, doc=doc)


def _nonneg(unit, doc="", default=None, hi=math.inf):
    return Spec(unit, lo=0.0, hi=hi, default=default, doc=doc)


def _any(unit, doc="", default=None, lo=-math.inf, hi=math.inf):
    return Spec(unit, lo=lo, hi=hi, default=default, doc=doc)


_COMMON = {
    "sim.dt": Spec("s", lo=1e-6, hi=0.01, default=2e-4, doc="physics step (5 kHz)"),
    "sim.control_dt": Spec("s", lo=1e-5, hi=0.1, default=1e-3, doc="balance controller period (1 kHz)"),
    "sim.servo_dt": Spec("s", lo=1e-6, hi=0.01, default=2e-4, doc="motor servo period (5 kHz)"),
    "sim.gravity": Spec("m/s^2", lo=0.0, lo_open=True, hi=100.0, default=9.81),
    "sim.plant_step": Spec("", type="str", choices=("mjx", "planar"), default="mjx",
                           doc="the MJX plant's step: mjx.step, or the same model and solver in closed "
                               "planar form (skippy_jax.skippy.planar, skippy_jax.physics.mjx_planar: "
                               "equal to round-off, faster on a GPU); the ideal plants ignore it"),
    "contact.slope": Spec("rad", lo=-math.pi / 3, hi=math.pi / 3, default=0.0,
                          doc="ground inclination alpha (Sec. 6.2); positive rises towards +x"),
    "contact.friction": Spec("1", lo=0.0, lo_open=True, hi=10.0, default=1.0, doc="Coulomb friction"),
    "contact.timeconst": Spec("s", lo=1e-4, hi=0.5, default=0.005, doc="MuJoCo solref time constant"),
    "contact.dampratio": Spec("1", lo=0.1, hi=10.0, default=1.0, doc="MuJoCo solref damping ratio"),
    "control.lambda4": Spec("1/s", hi=0.0, hi_open=True, default=-20.0, doc="bandwidth pole"),
    "control.Tc_star": Spec("s", lo=0.0, hi=10.0, default=0.0,
                            doc="natural toppling time constant; 0 = compute it upright"),
    "control.lambda23": Spec("1/s", hi=0.0, default=0.0,
                             doc="lambda2 = lambda3; 0 = -1/Tc_star (Sec. 5.2)"),
    "actuator.gear": _pos("1", "motor-to-joint transmission ratio", default=12.5),
    "actuator.slip_torque": _pos("N m", "capstan slip limit (Sec. 4.4.1)", default=3.0),
    "actuator.battery": _pos("V", "battery voltage", default=24.0),
    "actuator.Kp": _pos("V/(rad/s) or 1/(rad/s)", "velocity servo gain (Sec. 4.4.4); its unit is "
                        "actuator.Kp_units", default=0.008),
    "actuator.Kp_units": Spec("", type="str", choices=("V", "duty"), default="V",
                              doc="'V': Kp in V/(rad/s); 'duty': Kp in PWM duty per rad/s, the "
                                  "voltage gain is Kp * actuator.battery (motor.servo_gain)"),
}

_DP = {
    **_COMMON,
    "contact.radius": _nonneg("m", "rolling contact radius r (0 = point foot)", default=0.0),
    "contact.pinned": Spec("", type="bool", default=False,
                           doc="foot pinned to the ground (no slip, no lift-off) in the mjx plant"),
    "body1.mass": _pos("kg"),
    "body1.inertia": _pos("kg m^2", "about its CoM"),
    "body1.com_x": _any("m", default=0.0),
    # Body 1's CoM and joint 2 either relative to the circle's centre (com_y, length) or as
    # heights above the ground in the upright pose (com_height, joint_height), which keeps the
    # robot's height fixed when the radius is a design variable (Sec. 6.1.2, DESIGN.md).
    "body1.com_y": _any("m", default=None),
    "body1.length": _nonneg("m", "joint 2 above the circle's centre", default=None),
    "body1.com_height": _any("m", default=None),
    "body1.joint_height": _nonneg("m", default=None),
    "body2.mass": _pos("kg"),
    "body2.inertia": _pos("kg m^2", "about its CoM"),
    "body2.com_x": _any("m", default=0.0),
    "body2.com_y": _any("m"),
    "body2.length": _nonneg("m", "drawing length", default=0.3),
    # The crossbar motor (Maxon DCX22L GB KL, physics.motor.dcx22l_capstan; dp.loop.
    # motor_from_params). No defaults: the model files hold them with their sources.
    "actuator.kt": _pos("N m/A", "torque constant = back-EMF constant ke (SI)"),
    "actuator.R": _pos("ohm", "terminal resistance"),
    "actuator.rotor_inertia": _pos("kg m^2", "rotor inertia at the motor shaft"),
    "actuator.viscous_friction": _nonneg("N m s/rad", "at the motor shaft"),
    "actuator.static_friction": _nonneg("N m", "Coulomb level at the motor shaft"),
    "actuator.stiction_velocity": _pos("rad/s", "motor speed over which friction reaches its level"),
    "actuator.efficiency": Spec("1", lo=0.0, lo_open=True, hi=1.0, doc="capstan efficiency"),
    "actuator.current_limit": _pos("A", "the driver's active current limit"),
}

_SKIPPY = {
    **_COMMON,
    "contact.radius": _nonneg("m", "toe radius rtoe (0 = knife edge)", default=0.0, hi=0.1),
    **{f"kine.{k}": _any("m") for k in (
        "p1x p1y p2x p2y p3x p3y p4x p4y p5x p5y p6x p6y p7x p7y p8x p8y p9x p9y".split())},
    "kine.d2toe": _pos("m", "length of foot (body 4)"),
    "kine.d6nut": _pos("m", "rocker joint P6 to nut centre at q10 = 0 (App. B)"),
    "kine.bar4_Bmin": _any("rad", "4-bar angle at maximum stretch"),
    "kine.bar4_Bmax": _any("rad", "4-bar angle at maximum fold"),
    "kine.q10_min": _any("m", "nut travel lower limit", default=-0.02),
    "kine.q10_max": _any("m", "nut travel upper limit", default=0.12),
    **{f"dyn.{b}_{k}": (_pos("kg") if k == "m" else _pos("m") if k == "rog" else _any("m"))
       for b in ("foot", "leg", "lever", "torso") for k in ("m", "cx", "cy", "rog")},
    "control.imu_latency_compensation": Spec(
        "", type="bool", default=False,
        doc="the firmware carries the angular momentum over the IMU's latency to predict the foot's rate "
            "(BalanceConfig.imu_predict = \"momentum\"; false: the thesis's delayed attitude)"),
    "dyn.follower_m": _nonneg("kg", default=0.0),
    "dyn.rocker_m": _nonneg("kg", default=0.0),
    "dyn.nut_m": _nonneg("kg", default=0.0),
    **{f"springs.{s}_{k}": spec for s in ("main", "ankle") for k, spec in {
        "L_R": _pos("m", "rest length"),
        "theta": Spec("rad", lo=0.0, lo_open=True, hi=2 * math.pi, hi_open=True),
        "F25": _pos("N", "force at 25 % compression (per spring)"),
        "F_H": Spec("%", lo=0.0, hi=100.0, hi_open=True),
        "n": Spec("1", lo=1, hi=16, type="int", default=1),
    }.items()},
    "springs.main_enabled": Spec("", type="bool", default=False,
                                 doc="main springs in series with the push rods (else rigid links)"),
    "motor.kt": _pos("N m/A", default=0.0273),
    "motor.R": _pos("ohm", default=0.35),
    "motor.rotor_inertia": _pos("kg m^2", default=7.28e-6),
    "motor.lead": _pos("m", "ball-screw lead", default=0.004),
    "motor.efficiency": Spec("1", lo=0.0, lo_open=True, hi=1.0, default=0.9),
    "motor.battery": _pos("V", default=24.0),
    "motor.current_limit": _pos("A", default=30.0),
    # The Sec. 7.4 hop (skippy.hop.HopConfig.from_params, app.skippy_run.run_hop). No defaults
    # here: the model file is the one place of these numbers (models/skippy2d.toml [hop] gives
    # their sources); a file without them is refused naming the missing key.
    "hop.profile": Spec("V", lo=-60.0, hi=60.0, type="array",
                        doc="push voltage samples spread uniformly over t_push, rigid links; "
                            "each within +-motor.battery"),
    "hop.profile_main_springs": Spec("V", lo=-60.0, hi=60.0, type="array",
                                     doc="the same with springs.main_enabled = true"),
    "hop.t_push": Spec("s", lo=0.01, hi=1.0, doc="the profile's duration"),
    "hop.t_off": Spec("s", lo=0.05, hi=2.0,
                      doc="reengage = 'time': controller back on this long after the push ends"),
    "hop.t_land": Spec("s", lo=0.0, hi=1.0, doc="landing phase after the touchdown, rigid links"),
    "hop.t_land_main_springs": Spec("s", lo=0.0, hi=1.0, doc="the same with the main springs"),
    "hop.yield_gain": Spec("(m/s)/rad", lo=0.0, hi=5.0,
                           doc="landing nut speed per rad of ankle deflection, rigid links"),
    "hop.yield_damping": Spec("(m/s)/(rad/s)", lo=0.0, hi=0.5,
                              doc="landing nut speed per ankle rate, rigid links"),
    "hop.yield_gain_main_springs": Spec("(m/s)/rad", lo=0.0, hi=5.0, doc="the same with the main springs"),
    "hop.yield_damping_main_springs": Spec("(m/s)/(rad/s)", lo=0.0, hi=0.5,
                                           doc="the same with the main springs"),
    "hop.flight_gain": Spec("1/s", lo=0.0, hi=500.0,
                            doc="flight: nut speed per m of the CoM's offset from the toe beyond flight_cx "
                                "(0: the servo off in flight, the thesis's), rigid links"),
    "hop.flight_cx": Spec("m", lo=-0.1, hi=0.1, doc="flight: the CoM's aimed offset from the toe, rigid links"),
    "hop.flight_gain_main_springs": Spec("1/s", lo=0.0, hi=500.0, doc="the same with the main springs"),
    "hop.flight_cx_main_springs": Spec("m", lo=-0.1, hi=0.1, doc="the same with the main springs"),
    "hop.t_total": Spec("s", lo=1.0, hi=30.0, doc="the whole hop run"),
    "hop.q10_ref": _any("m", "leg-angle command of the Sec. 7.4 experiment (within the nut's travel)"),
    "hop.observer_delay": Spec("s", lo=0.0, hi=2.0,
                               doc="CoM observer held this long after the controller (re)starts"),
    "hop.flight_brake_current": Spec("A", lo=0.0, hi=100.0, default=0.0,
                                     doc="after the push, where the servo is off: the driver bounds the shorted "
                                         "motor's braking current to this (0: plain 0 V), rigid links "
                                         "(HopConfig.flight_brake_current)"),
    "hop.flight_brake_current_main_springs": Spec("A", lo=0.0, hi=100.0, default=0.0,
                                                  doc="the same with the main springs"),
    "hop.imu_calibration": Spec("", type="bool", default=False,
                                doc="the IMU calibrated on the standing robot before the hop (HopConfig.imu_calibration)"),
}

SCHEMAS: dict[str, dict[str, Spec]] = {"double_pendulum": _DP, "skippy2d": _SKIPPY}

# The IMU latency option (--imu-latency, both families): the VN-100's is 4-5.6 ms (Sec. 4.4.3);
# up to 20 ms (4x) for robustness studies; the balance loops of both families are specified at 5.
IMU_LATENCY_MS = Spec("ms", lo=0.0, hi=20.0, doc="the VN-100's is 4-5.6 ms, Sec. 4.4.3")
_TOP = {"machine", "kind", "description", "sources"}


# --------------------------------------------------------------------------------------------
# Derived quantities (computed from leaves on access: they follow vmap/grad)
# --------------------------------------------------------------------------------------------


def _hyp(x, y):
    return jnp.sqrt(x * x + y * y)


DERIVED: dict[str, dict[str, Callable[[Section], Any]]] = {
    # Appendix B, "Given Quantities" and Fig. B.2.
    "kine": {
        "d01": lambda k: -k.p1y,
        "d03": lambda k: _hyp(k.p3x, k.p3y),
        "d14": lambda k: _hyp(k.p4x, k.p4y),
        "d34": lambda k: _hyp(k.p4x - k.p3x, -k.p1y + k.p3y - k.p4y),
        "d05": lambda k: _hyp(k.p5x, k.p5y),
        "d06": lambda k: _hyp(k.p6x, k.p6y),
        "d56": lambda k: _hyp(k.p6x - k.p5x, k.p6y - k.p5y),
        "d28": lambda k: _hyp(k.p8x, k.p8y),
        "d29": lambda k: _hyp(k.p9x, k.p9y),
        "a3": lambda k: jnp.arctan(k.p3y / -k.p3x),
        "a4": lambda k: jnp.arctan(k.p4y / k.p4x),
        "a5": lambda k: jnp.arctan(-k.p5x / k.p5y),
        "a6": lambda k: jnp.arctan(k.p6y / k.p6x),
        "a8": lambda k: jnp.arctan(k.p8y / -k.p8x),
        "a9": lambda k: jnp.arctan(-k.p9x / -k.p9y),
        "bar4_a": lambda k: _hyp(k.p3x, k.p3y),
        "bar4_b": lambda k: -k.p1y,
        "bar4_c": lambda k: _hyp(k.p4x, k.p4y),
        "bar4_d": lambda k: _hyp(k.p4x - k.p3x, -k.p1y + k.p3y - k.p4y),
        "bar4_phi": lambda k: jnp.pi / 2 - jnp.arctan(k.p3y / -k.p3x) - jnp.arctan(k.p4y / k.p4x),
        "A3": lambda k: jnp.arctan(k.p3y / -k.p3x),
        "A5": lambda k: jnp.arctan(-k.p5x / k.p5y),
    },
}


# --------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------


def parse_value(text: str):
    """Parse a ``--set`` value: bool, int, float (``pi`` expressions allowed), a list of numbers
    (``[7.9, 2.9, 8.8]``, for array keys such as ``hop.profile``) or string."""
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        pass
    try:  # simple expressions such as -pi/8, or a list of numbers [1, 2.5, -pi]
        v = eval(t, {"__builtins__": {}}, {"pi": math.pi})  # noqa: S307 - no builtins, numbers only
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        if isinstance(v, (list, tuple)) and v and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return [float(x) for x in v]
    except Exception:  # noqa: BLE001
        pass
    return t


def _fail(src, key, value, spec: Spec | None, why: str):
    unit = f" {spec.unit}" if spec and spec.unit and spec.unit != "1" else ""
    rng = f": {spec.range_text()}" if spec else ""
    raise ParamError(f"{src}: {key} = {value!r}{unit} {why}{rng}")


def _check(src, key, value, spec: Spec):
    if spec.type == "array":
        if isinstance(value, (np.ndarray, jax.Array)):
            value = np.asarray(value).tolist()
        if not isinstance(value, (list, tuple)) or np.ndim(value) != 1:
            _fail(src, key, value, spec, "has the wrong type (expected an array of numbers)")
        if len(value) < spec.min_len:
            _fail(src, key, value, spec, f"has {len(value)} elements")
        el = spec.scalar()
        return [_check(src, f"{key}[{i}]", v, el) for i, v in enumerate(value)]
    if spec.type == "str":
        if not isinstance(value, str):
            _fail(src, key, value, spec, "has the wrong type (expected a string)")
        if spec.choices and value not in spec.choices:
            _fail(src, key, value, spec, "is not allowed")
        return value
    if spec.type == "bool":
        if not isinstance(value, bool):
            _fail(src, key, value, spec, "has the wrong type (expected true or false)")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(src, key, value, spec, f"has the wrong type (expected a number in {spec.unit or 'SI units'})")
    if spec.type == "int" and int(value) != value:
        _fail(src, key, value, spec, "has the wrong type (expected an integer)")
    v = float(value)
    if not math.isfinite(v):
        _fail(src, key, value, spec, "is not finite")
    bad = (v < spec.lo or v > spec.hi or (spec.lo_open and v == spec.lo)
           or (spec.hi_open and v == spec.hi))
    if bad:
        _fail(src, key, value, spec, "is out of range")
    return int(v) if spec.type == "int" else v


def _flatten(d: Mapping, src: str) -> dict[str, Any]:
    flat = {}
    for k, v in d.items():
        if k in _TOP:
            continue
        if not isinstance(v, Mapping):
            raise ParamError(f"{src}: top-level key {k!r} is unknown (expected one of "
                             f"{sorted(_TOP)} or a [section])")
        for kk, vv in v.items():
            if isinstance(vv, Mapping):
                raise ParamError(f"{src}: {k}.{kk} is a table; sections nest one level only")
            flat[f"{k}.{kk}"] = vv
    return flat


def load_dict(raw: Mapping, overrides: Mapping[str, Any] | None = None, src: str = "<dict>") -> Params:
    """Validate a parsed model file (plus dotted overrides) and build its :class:`Params`."""
    kind, machine, schema, values = validated_values(raw, overrides, src)
    return _build(raw, src, kind, machine, schema, values)


def validated_values(raw: Mapping, overrides: Mapping[str, Any] | None = None, src: str = "<dict>"):
    """(kind, machine, schema, {dotted key: Python value}) of a parsed model file plus overrides,
    every value checked (:class:`ParamError`); no JAX arrays are made (safe at import time)."""
    kind = raw.get("kind")
    if kind not in SCHEMAS:
        raise ParamError(f"{src}: kind = {kind!r} is unknown: must be one of {sorted(SCHEMAS)}")
    machine = raw.get("machine")
    if not isinstance(machine, str) or not machine:
        raise ParamError(f"{src}: machine = {machine!r} must be a non-empty string (the machine's name)")
    schema = SCHEMAS[kind]
    flat = _flatten(raw, src)
    for k, v in (overrides or {}).items():
        if k not in schema:
            raise ParamError(f"{src}: override {k} = {v!r} names an unknown key for kind {kind!r}; "
                             f"known keys: {', '.join(sorted(schema))}")
        flat[k] = v
    for k, v in flat.items():
        if k not in schema:
            raise ParamError(f"{src}: {k} = {v!r} is an unknown key for kind {kind!r}; "
                             f"known keys: {', '.join(sorted(schema))}")
    values = {}
    for k, spec in schema.items():
        if k in flat:
            values[k] = _check(src, k, flat[k], spec)
        elif spec.default is not None:
            values[k] = spec.default
        elif kind == "double_pendulum" and k.startswith("body1.") and k.split(".")[1] in (
                "com_y", "length", "com_height", "joint_height"):
            continue  # checked below: exactly one of the two forms
        else:
            raise ParamError(f"{src}: {k} is required but missing ({spec.unit}, {spec.range_text()})")
    if kind == "double_pendulum":
        _check_dp_geometry(src, values, schema)
    if kind == "skippy2d":
        _check_skippy_geometry(src, values, schema)

    return kind, machine, schema, values


def _build(raw, src, kind, machine, schema, values) -> Params:
    sections: dict[str, dict[str, Any]] = {}
    statics: dict[str, dict[str, Any]] = {}
    for k, v in values.items():
        sec, key = k.split(".", 1)
        if isinstance(v, (bool, str, int)) and schema[k].type not in ("float", "array"):
            statics.setdefault(sec, {})[key] = v
        else:
            # through NumPy: jnp.asarray of a Python list compiles a conversion; of a NumPy array, nothing
            sections.setdefault(sec, {})[key] = jnp.asarray(np.asarray(v, dtype=float), dtype=float)
    names = set(sections) | set(statics)
    leaves = {s: Section(s, sections.get(s, {}), statics.get(s, {})) for s in names}
    static = {"machine": machine, "kind": kind, "description": str(raw.get("description", "")),
              "source": src}
    return Params(leaves, static)


def _check_dp_geometry(src, values, schema):
    centre = ("body1.com_y" in values) or ("body1.length" in values)
    ground = ("body1.com_height" in values) or ("body1.joint_height" in values)
    if centre == ground:
        raise ParamError(f"{src}: body1 needs either (com_y, length) measured from the circle's centre "
                         f"or (com_height, joint_height) measured from the ground, not "
                         f"{'both' if centre else 'neither'}")
    pair = ("body1.com_y", "body1.length") if centre else ("body1.com_height", "body1.joint_height")
    for k in pair:
        if k not in values:
            raise ParamError(f"{src}: {k} is required with {pair[0] if k == pair[1] else pair[1]} "
                             f"({schema[k].unit}, {schema[k].range_text()})")
    r = values["contact.radius"]
    if ground and r > values["body1.joint_height"]:
        spec = dataclasses.replace(schema["contact.radius"], hi=values["body1.joint_height"])
        _fail(src, "contact.radius", r, spec,
              "is out of range: joint 2 would lie below the circle's centre (length = joint_height - r < 0)")
    if centre and r > 2.0:
        _fail(src, "contact.radius", r, dataclasses.replace(schema["contact.radius"], hi=2.0),
              "is out of range")


def _check_skippy_geometry(src, values, schema):
    # Triangle P5-P6-nut must close over the nut's travel (R3Pkin case 2, Appendix B).
    b = math.hypot(values["kine.p5x"], values["kine.p5y"])
    c = math.hypot(values["kine.p6x"], values["kine.p6y"])
    d56 = math.hypot(values["kine.p6x"] - values["kine.p5x"], values["kine.p6y"] - values["kine.p5y"])
    lo, hi = d56 - (b + c), d56 - abs(b - c)  # a = d56 - q10 must lie in (|b-c|, b+c)
    for k in ("kine.q10_min", "kine.q10_max"):
        q = values[k]
        if not (lo < q < hi):
            _fail(src, k, q, dataclasses.replace(schema[k], lo=lo, hi=hi, lo_open=True, hi_open=True),
                  "is out of range: the rocker/screw triangle does not close")
    if values["kine.q10_min"] >= values["kine.q10_max"]:
        raise ParamError(f"{src}: kine.q10_min = {values['kine.q10_min']} m must be < kine.q10_max = "
                         f"{values['kine.q10_max']} m")
    for k in ("hop.profile", "hop.profile_main_springs"):
        batt = values["motor.battery"]
        for i, v in enumerate(values[k]):
            if abs(v) > batt:
                _fail(src, f"{k}[{i}]", v, dataclasses.replace(schema[k].scalar(), lo=-batt, hi=batt),
                      "is out of range: beyond motor.battery")
    q, lo, hi = values["hop.q10_ref"], values["kine.q10_min"], values["kine.q10_max"]
    if not (lo < q < hi):
        _fail(src, "hop.q10_ref", q, dataclasses.replace(schema["hop.q10_ref"], lo=lo, hi=hi, lo_open=True,
                                                         hi_open=True), "is out of range: beyond the nut's travel")
    if values["kine.bar4_Bmin"] >= values["kine.bar4_Bmax"]:
        raise ParamError(f"{src}: kine.bar4_Bmin = {values['kine.bar4_Bmin']} rad must be < "
                         f"kine.bar4_Bmax = {values['kine.bar4_Bmax']} rad")


def _model_dirs() -> list[Path]:
    """Where the shipped model files are: the repository's ``models/`` (a checkout, an editable
    install) first, then the package data ``skippy_jax/models/`` of a regular install."""
    here = Path(__file__).resolve().parent
    return [d for d in (here.parent / "models", here / "models") if d.is_dir()]


def shipped_models() -> list[str]:
    """Names of the shipped models (``models/*.toml`` stems), sorted: what ``load`` takes by name."""
    return sorted({f.stem for d in _model_dirs() for f in d.glob("*.toml")})


def load(path: str | Path, **overrides) -> Params:
    """Load a model file: ``load("models/rolling_dp.toml", **{"contact.radius": 0.04})``.

    Overrides use the file's dotted keys. Raises :class:`ParamError` (a ``ValueError``) naming
    the key, value, unit and valid range for bad input, before anything is compiled.
    """
    p = Path(path)
    if not p.exists():
        for d in _model_dirs():
            alt = d / p.name
            if not p.suffix and alt.with_suffix(".toml").exists():
                p = alt.with_suffix(".toml")
                break
            if alt.exists():
                p = alt
                break
        else:
            raise ParamError(f"model {str(path)!r} not found: neither a file nor a shipped model "
                             f"(shipped: {', '.join(shipped_models()) or 'none found'})")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ParamError(f"{p}: not valid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:  # a folder, a binary file, no permission
        raise ParamError(f"{p}: not a model file (a TOML text file): {e}") from None
    return load_dict(raw, overrides, src=str(p))


def shipped_section(name: str, section: str) -> dict[str, Any]:
    """The validated values of one section of a shipped model file as Python numbers (lists for
    array keys): ``shipped_section("skippy2d", "hop")["t_push"] == 0.24``. For code defaults that
    must equal the model file's numbers (read without JAX: import-time safe, float64 exact)."""
    path = Path(__file__).resolve().parent.parent / "models" / f"{name}.toml"
    _, _, _, values = validated_values(tomllib.loads(path.read_text()), src=str(path))
    return {k.split(".", 1)[1]: v for k, v in values.items() if k.split(".", 1)[0] == section}


def check_option(flag: str, key: str, value, kind: str = "skippy2d"):
    """Check a command-line option that stands for model key ``key`` against that key's schema
    (the one statement of its unit and range); ParamError naming the option, the key, the value,
    the unit and the range. Returns the checked value."""
    model_key = key in SCHEMAS[kind]
    spec = SCHEMAS[kind][key] if model_key else _OPTIONS[key]
    try:
        return _check("", flag, value, spec)
    except ParamError as e:
        why = f"model key {key}" if model_key else spec.doc
        raise ParamError(str(e).removeprefix(": ") + (f" ({why})" if why else "")) from None


_OPTIONS = {"imu_latency": IMU_LATENCY_MS}


def to_numpy_dict(p: Section) -> dict:
    """Plain nested dict of Python floats/strings (for JSON output)."""
    out = {}
    for k in p.keys():
        v = getattr(p, k)
        if isinstance(v, Section):
            out[k] = to_numpy_dict(v)
        elif isinstance(v, (jax.Array, np.ndarray)):
            out[k] = np.asarray(v).tolist()
        else:
            out[k] = v
    return out
