"""The generic runner of ``skippy optimise``: parse the choices, optimise with optax, verify, write.

    skippy optimise MODEL --objective NAME [--vary KEY[=LO:HI]]... [--target METRIC=VALUE]...
        [--set KEY=VALUE]... [--command CMD] [--plant ideal|mjx] [--optimizer adam|lbfgs|cem]
        [--steps N] [--cem-samples N] [--starts M] [--seed S] [--robust N]
        [--pareto A,B [--along KEY=LO:HI[:N]]] --out DIR

What it owns (the objectives own the physics, :mod:`skippy_jax.optimise.core` the contract):

* **Choices, checked before anything compiles** (:func:`prepare`): the objective and the model
  kind, ``--vary`` against the model schema (numeric keys only; an array key expands to
  ``key[i]``; bounds default to the objective's sane bounds intersected with the key's valid
  range; user bounds outside the valid range, or LO >= HI, are refused naming key, value, unit
  and range, and each end is also loaded as a model value so geometric limits hold, e.g. a
  radius above ``body1.joint_height``), ``--target`` metrics, the objective's options.
* **Bounds by projection or reparameterisation** (:func:`to_x`): two finite bounds, Adam works
  on ``z = (x - lo) / (hi - lo)`` projected onto [0, 1] after each step (a boundary optimum is
  reached, not approached along a flattening sigmoid), L-BFGS on ``x = lo + (hi - lo) sigmoid(z)``
  (its line search needs a smooth unconstrained problem); one finite bound ``lo + softplus(z)`` /
  ``hi - softplus(-z)``, none ``x = z``.
* **optax**: ``adam`` with a cosine-decay schedule, or ``lbfgs`` with its zoom line search
  (:func:`optax.value_and_grad_from_state`). ``--starts M`` is one vmapped call per step: start 0
  is the model's values, the others spread uniformly inside the bounds (seed ``--seed``).
  ``Problem.grad_mode = "forward"`` differentiates with :func:`jax.jacfwd` (cheaper for a few
  variables through a long rollout; for L-BFGS through a ``custom_vjp`` whose rule is the
  forward-mode gradient).
* **Stop on convergence**: the lowest current objective over the starts stays within ``rtol``
  (relative) over the last ``PATIENCE`` steps, or the best start's gradient norm (in ``z``) is below
  ``gtol``, or ``--steps``. The result is the best point seen (never worse than start 0, the model).
* **Outputs** (a temporary folder moved into place at the end): ``history.csv`` (per step the best
  start's objective, values and metrics), ``convergence.png``, ``metrics.json``, ``design.toml``
  (the source model file with the optimised values written in, its comments kept, and a header
  giving the provenance; re-loaded and checked against the optimised values before it is
  written). The design is verified by the objective's full-fidelity rerun **of the written
  file** (``Problem.verify``), so ``verified`` is what ``skippy simulate DIR/design.toml`` gives.
  A design no better than the start, or one that fails verification, is reported on stderr and in
  ``metrics.json`` (``improved``, ``verified.ok``).

Compiled functions are module-level ``jax.jit`` with the objective's ``evaluate`` static: an
objective that returns the same ``evaluate`` object for the same inputs (tracking does) compiles
each shape once per process.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import functools
import importlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from skippy_jax.app import outdir
from skippy_jax.params import SCHEMAS, ParamError, Params, Spec, load, load_dict, parse_value
from skippy_jax.optimise import core
from skippy_jax.optimise.core import OBJECTIVES, ObjectiveSpec, Problem, Variable, split_key, values_dict, with_values

LR = 0.05  # Adam's initial learning rate (~5 % of each variable's range a step) where Problem.lr is None
PATIENCE = 10  # steps over which the relative change of the best objective is measured
RTOL = 1e-4
GTOL = 1e-7
DECAY_STEPS = 50  # Adam's learning rate falls to 10 % over at most this many steps
OBJECTIVE_MODULES = ("tracking", "hop")  # skippy_jax.optimise.<name> register their objectives


def load_objectives() -> dict[str, ObjectiveSpec]:
    """Import the objective modules (each registers itself in :data:`OBJECTIVES`)."""
    for name in OBJECTIVE_MODULES:
        mod = f"skippy_jax.optimise.{name}"
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
    return OBJECTIVES


# --------------------------------------------------------------------------------------------
# --vary and --target
# --------------------------------------------------------------------------------------------


def _unit(spec: Spec) -> str:
    return f" {spec.unit}" if spec.unit and spec.unit != "1" else ""


def _in_range(spec: Spec, v: float) -> bool:
    return not (v < spec.lo or v > spec.hi or (spec.lo_open and v == spec.lo) or (spec.hi_open and v == spec.hi))


def _number(text: str, what: str) -> float:
    v = parse_value(text)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ParamError(f"--vary {what}: {text!r} is not a number")
    return float(v)


def _model_value(p: Params, key: str, i: int | None):
    sec, name = key.split(".", 1)
    v = np.asarray(getattr(getattr(p, sec), name))
    return float(v) if i is None else float(v[i])


ALONG_POINTS = (2, 64)  # --along's N: the points of an epsilon-constraint front


def parse_along(p: Params, item: str, spec: ObjectiveSpec | None, src: Mapping | None,
                variables: Sequence[Variable]) -> dict:
    """``--along KEY=LO:HI[:N]`` -> ``{"variable": Variable, "values": (N,)}`` (ParamError on bad
    input): a scalar numeric key, LO < HI within its valid range (as ``--vary``'s bounds), N points
    (default 5) in :data:`ALONG_POINTS`, not also in ``--vary``."""
    key, _, rng = str(item).partition("=")
    parts = rng.split(":")
    if not rng or len(parts) not in (2, 3):
        raise ParamError(f"--along {item!r}: expected KEY=LO:HI[:N], e.g. hop.q10_ref=0.03:0.05:5")
    n = 5
    if len(parts) == 3:
        try:
            n = int(parts[2])
        except ValueError:
            raise ParamError(f"--along {item!r}: N = {parts[2]!r} is not an integer (points of the front, "
                             f"{ALONG_POINTS[0]}-{ALONG_POINTS[1]})") from None
        if not (ALONG_POINTS[0] <= n <= ALONG_POINTS[1]):
            raise ParamError(f"--along {item!r}: N = {n} points is out of range: must be >= {ALONG_POINTS[0]} "
                             f"and <= {ALONG_POINTS[1]}")
    base, idx = split_key(key.strip())
    ks = SCHEMAS[p.kind].get(base)
    if ks is not None and (ks.type != "float" or idx is not None):
        raise ParamError(f"--along {key.strip()}: {base} is not a scalar number (type {ks.type}: "
                         f"{ks.range_text()}); --along holds one value per point")
    try:
        (var,) = parse_vary(p, [f"{key.strip()}={parts[0]}:{parts[1]}"], spec, src)
    except ParamError as e:
        raise ParamError(str(e).replace("--vary", "--along", 1)) from None
    if any(v.key == var.key for v in variables):
        raise ParamError(f"--along {var.key}: the key is also in --vary (it is held at each point, not varied)")
    return {"variable": var, "values": np.linspace(var.lo, var.hi, n)}


def parse_vary(p: Params, items: Sequence[str], spec: ObjectiveSpec | None = None,
               src: Mapping | None = None) -> tuple[Variable, ...]:
    """``--vary KEY[=LO:HI]`` items -> bounded :class:`Variable` s (ParamError on bad input).

    ``src``: the parsed model file (plus ``--set`` overrides) to load each user bound in, so a bound
    the model cannot take (a radius beyond ``body1.joint_height``) is refused like a ``--set``.
    """
    schema = SCHEMAS[p.kind]
    out: list[Variable] = []
    for item in items:
        key, _, rng = item.partition("=")
        key = key.strip()
        base, idx = split_key(key)
        if base not in schema:
            near = [k for k in schema if k.split(".")[-1] == base.split(".")[-1]]
            raise ParamError(f"--vary {key}: unknown key for kind {p.kind!r}"
                             + (f" (did you mean {', '.join(near)}?)" if near else "")
                             + "; numeric keys: "
                             + ", ".join(k for k, s in schema.items() if s.type in ("float", "array")))
        ks = schema[base]
        if ks.type not in ("float", "array") or (idx is not None and ks.type != "array"):
            raise ParamError(f"--vary {key}: {base} is not a numeric value that can be varied "
                             f"(type {ks.type}: {ks.range_text()})")
        if ks.type == "array":
            n = len(np.asarray(getattr(getattr(p, base.split('.')[0]), base.split('.')[1])))
            if idx is not None and idx >= n:
                raise ParamError(f"--vary {key}: index {idx} is out of range: {base} has {n} elements (0-{n - 1})")
            idxs = [idx] if idx is not None else list(range(n))
            es = ks.scalar()
        else:
            idxs, es = [None], ks
        for i in idxs:
            k = base if i is None else f"{base}[{i}]"
            if rng:
                if ":" not in rng:
                    raise ParamError(f"--vary {item!r}: expected KEY=LO:HI, e.g. contact.radius=0:0.05")
                lo_t, hi_t = rng.split(":", 1)
                lo, hi = _number(lo_t, item), _number(hi_t, item)
                for end, v in (("LO", lo), ("HI", hi)):
                    if not _in_range(es, v):
                        raise ParamError(f"--vary {k}: {end} = {v:g}{_unit(es)} is out of range: {es.range_text()}")
                if lo >= hi:
                    raise ParamError(f"--vary {k}: LO = {lo:g}{_unit(es)} must be < HI = {hi:g}{_unit(es)}")
                if src is not None:
                    for v in (lo, hi):
                        _check_loadable(src, p, base, i, v, k)
            else:
                lo, hi = es.lo, es.hi
                sane = spec.default_bounds(p, base) if (spec is not None and spec.default_bounds) else None
                if sane is not None:
                    lo, hi = max(lo, sane[0]), min(hi, sane[1])
                if not lo < hi:
                    raise ParamError(f"--vary {k}: the default bounds are empty ({lo:g} to {hi:g}{_unit(es)}); "
                                     f"give KEY=LO:HI within {es.range_text()}")
            init = _model_value(p, base, i)
            out.append(Variable(key=k, lo=float(lo), hi=float(hi), unit=es.unit, init=init))
    keys = [v.key for v in out]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ParamError(f"--vary: {', '.join(dup)} given twice")
    if not out:
        raise ParamError("--vary: no variables")
    return tuple(out)


def _check_loadable(src: Mapping, p: Params, base: str, i: int | None, v: float, label: str):
    """Load the model with ``base`` (element ``i``) = ``v``: the model's own checks on a bound."""
    if i is not None:
        sec, name = base.split(".", 1)
        arr = [float(a) for a in np.asarray(getattr(getattr(p, sec), name))]
        arr[i] = v
        val = arr
    else:
        val = v
    try:
        validated_values_of(src, {base: val})
    except ParamError as e:
        raise ParamError(f"--vary {label}: the bound {v:g} is not a valid model value: {e}") from None


def validated_values_of(src: Mapping, overrides: Mapping):
    from skippy_jax.params import validated_values

    return validated_values(src["raw"], {**src.get("overrides", {}), **overrides}, src.get("path", "<model>"))


def parse_targets(items: Sequence[str], spec: ObjectiveSpec, p: Params | None = None) -> dict[str, float]:
    """``--target METRIC=VALUE`` merged over the objective's defaults (those for model ``p``:
    ``spec.default_targets_for``); with ``spec.one_target`` a given target replaces the defaults
    and at most one may be given (ParamError on bad input)."""
    defaults = dict(spec.default_targets_for(p) if (spec.default_targets_for and p is not None) else spec.default_targets)
    out = {} if (spec.one_target and items) else dict(defaults)
    known = set(spec.default_targets) | set(defaults) | set(spec.target_ranges)
    for item in items or []:
        name, eq, val = item.partition("=")
        name = name.strip()
        if not eq:
            raise ParamError(f"--target {item!r}: expected METRIC=VALUE")
        if name not in known:
            raise ParamError(f"--target {name}: unknown metric for objective {spec.name!r}: "
                             + (f"must be one of {', '.join(sorted(known))}" if known else "it takes no targets"))
        v = parse_value(val)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise ParamError(f"--target {name} = {val!r}: not a number")
        if name in spec.target_ranges:
            lo, hi, unit = spec.target_ranges[name]
            if not (lo < float(v) <= hi):
                raise ParamError(f"--target {name} = {float(v):g} {unit} is outside what objective {spec.name!r} "
                                 f"can measure: must be > {lo:g} and <= {hi:g} {unit}")
        out[name] = float(v)
    if spec.one_target and len(out) > 1:
        raise ParamError(f"--target: objective {spec.name!r} takes one target, got "
                         + ", ".join(f"{k}={v:g}" for k, v in out.items()))
    return out


@dataclasses.dataclass(frozen=True)
class Prepared:
    """Everything checked, nothing compiled."""

    spec: ObjectiveSpec
    p: Params
    variables: tuple[Variable, ...]
    targets: dict
    options: dict
    source: str  # the model file's path
    source_text: str
    overrides: dict


def prepare(model: str, objective: str, *, vary: Sequence[str] = (), targets: Sequence[str] = (),
            overrides: Mapping[str, Any] | None = None, options: Mapping[str, Any] | None = None) -> Prepared:
    """Check every choice (ParamError naming what is wrong) and load the model; compiles nothing.

    ``options``: ``command``, ``plant``, ``robust``, ``seed``, ``pareto`` and the objective's own
    (``max_torque``, ``actuation``, ...); None values are "not given".
    """
    objs = load_objectives()
    if objective not in objs:
        raise ParamError(f"--objective {objective!r} is unknown: must be one of {', '.join(sorted(objs))}")
    spec = objs[objective]
    overrides = dict(overrides or {})
    p = load(model, **overrides)
    if p.kind not in spec.kinds:
        raise ParamError(f"--objective {objective} is for {', '.join(spec.kinds)} models; {p.machine!r} "
                         f"({p.source}) is a {p.kind} model (objectives for it: "
                         f"{', '.join(sorted(n for n, s in objs.items() if p.kind in s.kinds)) or 'none'})")
    # given options only: None / False / --robust 0 are "not given"
    opts = {k: v for k, v in (options or {}).items()
            if v is not None and v is not False and not (k == "robust" and v == 0)}
    if spec.needs_command and opts.get("command") is None:
        raise ParamError(f"--objective {objective} needs --command (a thesis command name or a CSV file t,q)")
    if not spec.needs_command and opts.get("command") is not None:
        raise ParamError(f"--command is not an option of objective {objective} on {p.kind} "
                         f"(model {p.machine!r}): its rollout is the objective's own")
    if spec.accepts is not None:
        bad = sorted(k for k in opts if k not in spec.accepts and k not in ("seed",))
        if bad:
            flags = ", ".join("--" + b.replace("_", "-") for b in bad)
            raise ParamError(f"objective {objective} does not take {flags}")
    path = Path(p.source)
    text = path.read_text()
    src = {"raw": tomllib.loads(text), "overrides": overrides, "path": str(path)}
    if not vary:
        vary = spec.default_vary(p) if spec.default_vary else spec.natural_vary
        vary = tuple(k for k in vary if split_key(k)[0] in SCHEMAS[p.kind])
    variables = parse_vary(p, vary, spec, src)
    if spec.map_variables is not None:
        variables = tuple(spec.map_variables(p, variables))
    if opts.get("along") is not None:
        opts["along"] = parse_along(p, opts["along"], spec, src, variables)
    tg = parse_targets(targets, spec, p)
    if spec.check is not None:
        spec.check(p, variables, tg, opts)
    return Prepared(spec=spec, p=p, variables=variables, targets=tg, options=opts, source=str(path),
                    source_text=text, overrides=overrides)


# --------------------------------------------------------------------------------------------
# Bounds by reparameterisation
# --------------------------------------------------------------------------------------------


def _bounds(variables) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([v.lo for v in variables], float), np.array([v.hi for v in variables], float))


def to_x(z, lo, hi, box: bool = False):
    """Physical values from the optimiser's ``z``. Two finite bounds: ``box=True`` (Adam) the
    affine ``lo + (hi - lo) z`` with ``z`` projected onto [0, 1] after each step (a boundary optimum
    is reached in finitely many steps), ``box=False`` (L-BFGS, which needs a smooth unconstrained
    problem) ``lo + (hi - lo) sigmoid(z)``. One finite bound: ``lo + softplus(z)`` /
    ``hi - softplus(-z)``; none: ``z``."""
    flo, fhi = jnp.isfinite(lo), jnp.isfinite(hi)
    lo_s, hi_s = jnp.where(flo, lo, 0.0), jnp.where(fhi, hi, 1.0)  # finite stand-ins: no inf * 0 in a branch
    both = lo_s + (hi_s - lo_s) * (z if box else jax.nn.sigmoid(z))
    low = lo_s + jax.nn.softplus(z)
    high = hi_s - jax.nn.softplus(-z)
    return jnp.where(flo & fhi, both, jnp.where(flo, low, jnp.where(fhi, high, z)))


def project(z, lo, hi):
    """``z`` of the box-bounded variables (both bounds finite) projected onto [0, 1]
    (:func:`optax.projections.projection_box`); the others unchanged."""
    both = jnp.isfinite(lo) & jnp.isfinite(hi)
    return jnp.where(both, optax.projections.projection_box(z, 0.0, 1.0), z)


def to_z(x, lo, hi, margin: float = 1e-3, box: bool = False):
    """Inverse of :func:`to_x` (numpy); the sigmoid's ``x`` first moved ``margin`` of the span inside."""
    x, lo, hi = (np.asarray(a, float) for a in (x, lo, hi))
    z = np.array(x, float)
    for j in range(x.size):
        if np.isfinite(lo[j]) and np.isfinite(hi[j]):
            f = (x[j] - lo[j]) / (hi[j] - lo[j])
            if box:
                z[j] = min(max(f, 0.0), 1.0)
            else:
                f = min(max(f, margin), 1 - margin)
                z[j] = math.log(f / (1 - f))
        elif np.isfinite(lo[j]):
            d = max(x[j] - lo[j], margin)
            z[j] = d + math.log(-math.expm1(-d))  # softplus^-1
        elif np.isfinite(hi[j]):
            d = max(hi[j] - x[j], margin)
            z[j] = -(d + math.log(-math.expm1(-d)))
    return z


def starts(variables, n: int, seed: int) -> np.ndarray:
    """(n, len(variables)) start values: row 0 the model's (moved inside the bounds), the others
    uniform within the middle 90 % of each bound (infinite bounds: +-50 % about the model's)."""
    lo, hi = _bounds(variables)
    x0 = np.array([v.init for v in variables], float)
    rng = np.random.default_rng(seed)
    X = np.empty((n, len(variables)))
    X[0] = np.clip(x0, lo, hi)
    for j in range(len(variables)):
        if np.isfinite(lo[j]) and np.isfinite(hi[j]):
            span = hi[j] - lo[j]
            X[1:, j] = rng.uniform(lo[j] + 0.05 * span, hi[j] - 0.05 * span, n - 1)
        else:
            s = max(abs(x0[j]), 1.0) * 0.5
            X[1:, j] = x0[j] + rng.uniform(-s, s, n - 1)
            if np.isfinite(lo[j]):
                X[1:, j] = np.maximum(X[1:, j], lo[j] + 1e-3)
            if np.isfinite(hi[j]):
                X[1:, j] = np.minimum(X[1:, j], hi[j] - 1e-3)
    return X


# --------------------------------------------------------------------------------------------
# Compiled pieces (evaluate static: compiled once per objective and shape)
# --------------------------------------------------------------------------------------------


def _vg_one(evaluate, mode: str, x):
    """(Evaluation, d objective / d x) at one point, reverse or forward mode."""
    if mode == "forward":
        def f(x):
            ev = evaluate(x)
            return ev.objective, ev
        g, ev = jax.jacfwd(f, has_aux=True)(x)
        return ev, g
    (obj, ev), g = jax.value_and_grad(lambda x: (lambda e: (e.objective, e))(evaluate(x)), has_aux=True)(x)
    return ev, g


@functools.partial(jax.jit, static_argnames=("evaluate", "mode"))
def value_and_grad(evaluate, mode: str, X):
    """Evaluations and gradients (physical units) at the rows of ``X`` (M, n): one vmapped call."""
    return jax.vmap(lambda x: _vg_one(evaluate, mode, x))(X)


@functools.partial(jax.jit, static_argnames=("evaluate", "batch_size"))
def evaluate_batch(evaluate, X, batch_size: int = 256):
    """Evaluations at the rows of ``X`` (M, n) without gradients (a grid): ``lax.map`` in vmapped
    chunks of ``batch_size``."""
    return jax.lax.map(evaluate, X, batch_size=min(batch_size, X.shape[0]))


def grid(problem: Problem, n: int | Sequence[int] = 41):
    """The objective on a full grid over the variables' bounds: (axes, X (N, k), Evaluation of N),
    one call of :func:`evaluate_batch` (the independent check of an optimum)."""
    lo, hi = _bounds(problem.variables)
    ns = [n] * len(lo) if isinstance(n, int) else list(n)
    axes = [np.linspace(a, b, m) for a, b, m in zip(lo, hi, ns)]
    X = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    ev = evaluate_batch(problem.evaluate, jnp.asarray(X))
    return axes, X, ev


@jax.jit
def _z_to_x_and_jac(Z, lo, hi):
    X = to_x(Z, lo, hi, box=True)
    J = jax.vmap(jax.vmap(jax.grad(lambda z, a, b: to_x(z, a, b, box=True)), in_axes=(0, 0, 0)),
                 in_axes=(0, None, None))(Z, lo, hi)
    return X, J


@functools.lru_cache(maxsize=16)
def _adam(steps: int, lr: float):
    # cosine decay to 10 % over the run, or over its first DECAY_STEPS (then held): a long run must
    # not keep a large step (Adam's steps are ~lr in the normalised box) for hundreds of steps
    sched = optax.cosine_decay_schedule(init_value=lr, decay_steps=max(min(steps, DECAY_STEPS), 1), alpha=0.1)
    return optax.adam(sched)


@functools.partial(jax.jit, static_argnames=("opt",))
def _adam_update(opt, G, state, Z, lo, hi):
    upd, state = opt.update(G, state, Z)
    return project(optax.apply_updates(Z, upd), lo, hi), state


def _objective_fn(evaluate, mode: str):
    """The scalar objective; forward mode through a ``custom_vjp`` whose rule is ``jacfwd`` (so that
    optax's ``jax.value_and_grad`` of it runs forward mode)."""
    if mode != "forward":
        return lambda x: evaluate(x).objective

    @jax.custom_vjp
    def f(x):
        return evaluate(x).objective

    def fwd(x):
        g, val = jax.jacfwd(lambda x: (lambda o: (o, o))(evaluate(x).objective), has_aux=True)(x)
        return val, g

    def bwd(g, ct):
        return (ct * g,)

    f.defvjp(fwd, bwd)
    return f


@functools.lru_cache(maxsize=16)
def _lbfgs():
    return optax.lbfgs()


@functools.partial(jax.jit, static_argnames=("evaluate", "mode", "opt"))
def _lbfgs_step(evaluate, mode, opt, Z, state, lo, hi):
    """One L-BFGS step of every start (vmapped); returns (value before, grad norm, Z, state, evals)."""
    fx = _objective_fn(evaluate, mode)

    def one(z, st):
        f = lambda zz: fx(to_x(zz, lo, hi))  # noqa: E731
        vg = optax.value_and_grad_from_state(f)
        value, grad = vg(z, state=st)
        upd, st = opt.update(grad, st, z, value=value, grad=grad, value_fn=f)
        n_ls = optax.tree_utils.tree_get(st, "num_linesearch_steps")
        return value, jnp.linalg.norm(grad), optax.apply_updates(z, upd), st, n_ls

    return jax.vmap(one)(Z, state)


# --------------------------------------------------------------------------------------------
# The optimisation
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Result:
    x: np.ndarray  # (n,) the best values found
    objective: float
    objective_initial: float
    metrics: dict  # the best point's metrics (floats)
    constraints: dict  # the best point's constraint values
    steps: int
    evaluations: int  # objective evaluations (rollouts, each with its gradient unless noted)
    stopped: str
    history: list  # per step: {"step", "objective", "x", "metrics", "objectives" (per start)}
    seconds: float
    best_start: int


def _tree_row(tree, i) -> dict:
    return {k: float(np.asarray(v)[i]) for k, v in tree.items()}


def optimise(problem: Problem, *, optimizer: str = "adam", steps: int = 50, n_starts: int = 1, seed: int = 0,
             lr: float | None = None, rtol: float = RTOL, gtol: float = GTOL, progress: bool | str = False,
             desc: str = "skippy optimise") -> Result:
    """Minimise ``problem.evaluate`` over its bounded variables (module docstring). ``progress``:
    True a tqdm bar on stderr (a terminal), ``"log"`` one plain line a step on stderr (a log
    file or a batch job's output: a bar's carriage returns would pile up there), False nothing."""
    from tqdm import tqdm

    if optimizer not in ("adam", "lbfgs"):
        raise ParamError(f"--optimizer {optimizer!r} is unknown: must be 'adam' or 'lbfgs' ('cem': run_optimise)")
    t0 = time.perf_counter()
    lo, hi = _bounds(problem.variables)
    X0 = starts(problem.variables, n_starts, seed)
    Z = jnp.asarray(np.stack([to_z(x, lo, hi, box=optimizer == "adam") for x in X0]))
    n_dev = jax.local_device_count()
    if n_dev > 1 and n_starts % n_dev == 0:  # the starts over the local devices (app.sharding's mesh)
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        Z = jax.device_put(Z, NamedSharding(Mesh(np.array(jax.local_devices()), ("batch",)), PartitionSpec("batch")))
    lo_j, hi_j = jnp.asarray(lo), jnp.asarray(hi)
    history, best_f, best, n_eval = [], [], None, 0
    stopped = f"--steps {steps} reached"
    bar = tqdm(total=steps, desc=desc, file=sys.stderr, disable=progress is not True, unit="step", leave=True)
    t_start = time.perf_counter()
    bar.set_postfix_str("step 1 compiles (XLA), later steps reuse it")
    obj0 = None

    def record(k, f, x, metrics, constraints, grad_norm):
        """Append step k's row (the best start of the batch ``f``), update the best point and the
        bar; returns the convergence reason, or None to go on."""
        nonlocal obj0, best
        i = int(np.nanargmin(f))
        row = {"step": k, "objective": float(f[i]), "x": np.asarray(x)[i].copy(), "start": i,
               "metrics": metrics(i), "constraints": constraints(i), "objectives": f.tolist(),
               "grad_norm": float(grad_norm(i))}
        history.append(row)
        if obj0 is None:
            obj0 = float(f[0])
        if best is None or row["objective"] < best["objective"]:
            best = row
        best_f.append(row["objective"])
        bar.update(1)
        bar.set_postfix_str(f"objective {row['objective']:.6g} (best {best['objective']:.6g})")
        if progress == "log":
            print(f"{desc}: step {k + 1}/{steps} objective {row['objective']:.6g} (best {best['objective']:.6g}) "
                  f"{time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
        if row["grad_norm"] < gtol:
            return "converged: gradient norm %.2g < %g" % (row["grad_norm"], gtol)
        if _converged(best_f, rtol):
            return f"converged: objective within {rtol:g} (relative) over {PATIENCE} steps"
        return None

    try:
        if optimizer == "adam":
            opt = _adam(int(steps), float(lr if lr is not None else (problem.lr or LR)))
            state = core.strong_types(opt.init(Z))
            for k in range(steps):
                X, J = _z_to_x_and_jac(Z, lo_j, hi_j)
                ev, gx = value_and_grad(problem.evaluate, problem.grad_mode, X)
                f = np.asarray(ev.objective, float)
                gz = gx * J
                n_eval += f.size
                if not np.all(np.isfinite(np.asarray(gz))):
                    gz = jnp.where(jnp.isfinite(gz), gz, 0.0)
                why = record(k, f, X, lambda i: _tree_row(ev.metrics, i), lambda i: _tree_row(ev.constraints, i),
                             lambda i: np.linalg.norm(np.asarray(gz)[i]))
                if why:
                    stopped = why
                    break
                if k + 1 < steps:
                    Z, state = _adam_update(opt, gz, state, Z, lo_j, hi_j)
        else:
            opt = _lbfgs()
            state = core.strong_types(jax.vmap(opt.init)(Z))
            for k in range(steps):
                X = np.asarray(to_x(Z, lo_j, hi_j))
                f, gn, Z, state, n_ls = _lbfgs_step(problem.evaluate, problem.grad_mode, opt, Z, state, lo_j, hi_j)
                f = np.asarray(f, float)
                n_eval += int(np.sum(np.asarray(n_ls))) + f.size
                why = record(k, f, X, lambda i: {}, lambda i: {}, lambda i: np.asarray(gn)[i])
                if why:
                    stopped = why
                    break
            # the metrics of the best point (L-BFGS keeps only values): one more evaluation
            ev = evaluate_batch(problem.evaluate, jnp.asarray(best["x"][None, :]), batch_size=1)
            best = {**best, "metrics": _tree_row(ev.metrics, 0), "constraints": _tree_row(ev.constraints, 0)}
            n_eval += 1
    finally:
        bar.close()
    return Result(x=np.asarray(best["x"]), objective=best["objective"], objective_initial=obj0,
                  metrics=best["metrics"], constraints=best["constraints"], steps=len(history),
                  evaluations=n_eval, stopped=stopped, history=history, seconds=time.perf_counter() - t0,
                  best_start=best["start"])


# the CEM's defaults (``--optimizer cem``): candidates per iteration, the initial std of every
# sample (V: a local search around the model's profile, as the gradient's start 0 is the model's)
CEM_SAMPLES = 32
CEM_STD = 0.3
CEM_STEPS = 8  # the default --steps with --optimizer cem (each iteration: samples x copies whole hops)
# it stops when the best score has improved by less than CEM_RTOL (relative) over CEM_PATIENCE iterations
CEM_PATIENCE = 3
CEM_RTOL = 1e-3


def check_cem(prep, optimizer: str, n_starts: int = 1):
    """``--optimizer cem`` is the hop objective's whole-hop search over the profile: refused for
    other objectives, other varied keys, a subset of the samples or ``--starts`` (ParamError, before
    anything compiles)."""
    if optimizer != "cem":
        return
    if prep.spec.name != "hop":
        raise ParamError(f"--optimizer cem is the hop objective's search over whole hops (skippy2d); "
                         f"--objective {prep.spec.name} takes adam or lbfgs")
    from skippy_jax.optimise import hop as OH

    key = OH.profile_key(prep.p)
    K = np.asarray(getattr(prep.p.hop, key.split(".")[1])).size
    heads = {core.split_key(v.key)[0] for v in prep.variables}
    if heads - {"hop.profile", "hop.profile_main_springs"} or len(prep.variables) != K:
        raise ParamError(f"--optimizer cem varies the whole profile ({key}, {K} samples) and nothing else; "
                         f"--vary {', '.join(v.key for v in prep.variables)} takes adam or lbfgs")
    if n_starts != 1:
        raise ParamError(f"--starts {n_starts}: --optimizer cem has no starts (--cem-samples sets its population)")


def cem_optimise(problem: Problem, prep, *, steps: int = CEM_STEPS, samples: int = CEM_SAMPLES, std: float = CEM_STD,
                 robust: int = 0, seed: int = 0, progress: bool | str = False,
                 desc: str = "skippy optimise") -> Result:
    """The cross-entropy search over whole hops (:func:`skippy_jax.optimise.cem.search_profile`,
    scored by :func:`~skippy_jax.optimise.cem.target_score`: ``hop_score`` with its velocity term on
    the target's metric, ``v_takeoff`` or ``v_liftoff``, the one the verify judges) from the model's
    profile: ``steps`` iterations of ``samples`` candidates, each a whole hop as ``verify`` runs it
    (the model's landing, foot placement and braking current, 5 ms IMU latency); with ``robust`` =
    N > 1 each candidate also runs N - 1 perturbed copies (the same copies for every candidate of
    an iteration: profile noise N(0, ``ROBUST["dv"]``) V, landing gains x U(1 -+ ``ROBUST["gain"]``))
    and its score is the mean. It stops early when the best score has improved by less than
    ``CEM_RTOL`` (relative) over ``CEM_PATIENCE`` iterations. The model's profile is the first
    iteration's first candidate, so the result is never worse than the start on this score. A :class:`Result` like
    :func:`optimise`'s: ``objective`` the best (mean) score, ``evaluations`` the whole hops run."""
    from tqdm import tqdm

    from skippy_jax.app import skippy_run as K
    from skippy_jax.optimise import cem
    from skippy_jax.optimise import hop as OH
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H

    t0 = time.perf_counter()
    p = prep.p
    target, v_target = OH.hop_target(p, prep.targets)
    bc = SC.BalanceConfig.from_params(p, imu_latency=5e-3, observer_delay=float(np.asarray(p.hop.observer_delay)))
    cfg = H.HopConfig.from_params(p, balance=bc)
    plant, tree = K._models(p)
    mean = np.asarray([v.init for v in problem.variables], float)
    history, costs = [], []
    stopped = f"--steps {steps} iterations"
    bar = tqdm(total=steps, desc=desc, file=sys.stderr, disable=progress is not True, unit="iter", leave=True)
    bar.set_postfix_str("iteration 1 compiles (XLA), later ones reuse it")

    def log(i, c, m, x):
        nonlocal stopped
        met = {k: float(np.asarray(v)) for k, v in m._asdict().items()}
        history.append({"step": i, "objective": float(c), "x": np.asarray(x, float).copy(), "start": 0,
                        "metrics": met, "constraints": {}, "objectives": costs[-1].tolist(),
                        "grad_norm": float("nan")})
        bar.update(1)
        bar.set_postfix_str(f"best mean score {c:.4g}")
        if progress == "log":
            print(f"{desc}: iteration {i + 1}/{steps} best mean score {c:.6g} ({samples} candidates x "
                  f"{max(robust, 1)} hops) {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        best = [r["objective"] for r in history]
        if len(best) > CEM_PATIENCE and best[-1] >= best[-1 - CEM_PATIENCE] * (1.0 - CEM_RTOL):
            stopped = (f"converged: the best score improved by less than {CEM_RTOL:g} (relative) over "
                       f"{CEM_PATIENCE} iterations")
            return True
        return None

    try:
        x, m, _ = cem.search_profile(plant, tree.obj, p, mean, np.full(mean.shape, std), n_samples=samples,
                                     n_elite=max(2, samples // 8), iters=steps, seed=seed, config=cfg, log=log,
                                     score=cem.target_score(target), v_target=v_target,
                                     perturb=max(robust - 1, 0),
                                     perturb_V=OH.ROBUST["dv"], perturb_gain=OH.ROBUST["gain"], common=True,
                                     keep_start=True, costs=costs)
    finally:
        bar.close()
    best = min(history, key=lambda r: r["objective"])
    return Result(x=np.asarray(x, float), objective=best["objective"], objective_initial=float(costs[0][0]),
                  metrics=best["metrics"], constraints={}, steps=len(history),
                  evaluations=int(len(history) * samples * max(robust, 1)),
                  stopped=stopped, history=history, seconds=time.perf_counter() - t0,
                  best_start=0)


def _converged(cur_f, rtol) -> bool:
    """The lowest current objective over the starts has stayed within ``rtol`` (relative) over the
    last ``PATIENCE`` steps: neither still falling nor oscillating (an Adam step too large for the
    valley keeps the spread above rtol until the schedule has shrunk it)."""
    if len(cur_f) <= PATIENCE:
        return False
    w = cur_f[-1 - PATIENCE:]
    return max(w) - min(w) <= rtol * max(abs(min(w)), 1e-12)


# --------------------------------------------------------------------------------------------
# design.toml
# --------------------------------------------------------------------------------------------

_SECTION = re.compile(r"^\s*\[([A-Za-z0-9_]+)\]\s*(#.*)?$")
_KEYLINE = re.compile(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)(.*?)(\s*)$")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in list(np.asarray(v).tolist())) + "]"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def _split_comment(rest: str) -> tuple[str, str]:
    """(value text, ' # comment' or '') of a TOML line's value part (numbers, lists, plain strings)."""
    in_str = False
    for j, ch in enumerate(rest):
        if ch == '"':
            in_str = not in_str
        elif ch == "#" and not in_str:
            return rest[:j].rstrip(), rest[j - (len(rest[:j]) - len(rest[:j].rstrip())):]
    return rest.rstrip(), ""


def rewrite_toml(text: str, updates: Mapping[str, Any]) -> str:
    """``text`` with the dotted ``updates`` written in place (comments kept, the value's alignment
    kept where the new value fits); keys the file lacks are added at the end of their section."""
    lines = text.splitlines(keepends=True)
    todo = dict(updates)
    out: list[str] = []
    section, sec_end = None, {}
    j = 0
    while j < len(lines):
        line = lines[j]
        m = _SECTION.match(line)
        if m:
            section = m.group(1)
            out.append(line)
            sec_end[section] = len(out)
            j += 1
            continue
        km = _KEYLINE.match(line.rstrip("\n"))
        if km and section is not None and f"{section}.{km.group(2)}" in todo:
            key = f"{section}.{km.group(2)}"
            rest = km.group(4)
            # a multi-line array: take lines until its brackets close
            span = rest
            while span.count("[") > span.count("]") and j + 1 < len(lines):
                j += 1
                span += "\n" + lines[j].rstrip("\n")
            val, comment = _split_comment(rest if span == rest else span.split("\n")[0])
            if span != rest:
                comment = ""
            new = _toml_value(todo.pop(key))
            pad = max(len(val) - len(new), 0) if comment else 0
            out.append(f"{km.group(1)}{km.group(2)}{km.group(3)}{new}{' ' * pad}{comment}\n")
            sec_end[section] = len(out)
            j += 1
            continue
        out.append(line)
        if section is not None and line.strip() and not line.lstrip().startswith("#"):
            sec_end[section] = len(out)
        j += 1
    # keys the file lacks (defaults of the schema): at the end of their section, or a new section
    inserts: dict[int, list[str]] = {}
    tail: list[str] = []
    for key, v in todo.items():
        sec, name = key.split(".", 1)
        line = f"{name} = {_toml_value(v)}  # set by skippy optimise (the model file had the default)\n"
        if sec in sec_end:
            inserts.setdefault(sec_end[sec], []).append(line)
        else:
            tail.append(f"\n[{sec}]\n{line}")
    for pos in sorted(inserts, reverse=True):
        out[pos:pos] = inserts[pos]
    text = "".join(out)
    if not text.endswith("\n"):
        text += "\n"
    return text + "".join(tail)


def fresh_toml(p: Params) -> str:
    """A complete model file from loaded parameters (every key, arrays as lists)."""
    from skippy_jax.params import to_numpy_dict

    d = to_numpy_dict(p)
    top = [f"machine = {_toml_value(p.machine)}", f"kind = {_toml_value(p.kind)}"]
    if p.description:
        top.append(f"description = {_toml_value(p.description)}")
    body = []
    for sec in sorted(k for k, v in d.items() if isinstance(v, dict)):
        body.append(f"\n[{sec}]")
        for k in sorted(d[sec]):
            body.append(f"{k} = {_toml_value(d[sec][k])}")
    return "\n".join(top + body) + "\n"


def _same_params(a: Params, b: Params) -> bool:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    if len(la) != len(lb):
        return False
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def design_text(prep: Prepared, x, header: str) -> tuple[str, Params]:
    """(design.toml text, its loaded Params). The source file with the values in place, checked by
    loading it back against the optimised parameters; a complete fresh file if that check fails."""
    p_opt = with_values(prep.p, prep.variables, jnp.asarray(x))
    upd: dict[str, Any] = {}
    for k, v in prep.overrides.items():
        upd[k] = v
    for v in prep.variables:
        base, _ = split_key(v.key)
        sec, name = base.split(".", 1)
        val = np.asarray(getattr(getattr(p_opt, sec), name))
        upd[base] = val.tolist() if val.ndim else float(val)
    src = prep.source
    body = rewrite_toml(prep.source_text, upd)
    text = header + body
    try:
        loaded = load_dict(tomllib.loads(text), src=src)
        if _same_params(_strip_source(loaded), _strip_source(p_opt)):
            return text, loaded
    except (ParamError, tomllib.TOMLDecodeError):
        pass
    text = header + "# (written from the loaded parameters: the source file could not be edited in place)\n" + \
        fresh_toml(p_opt)
    return text, load_dict(tomllib.loads(text), src=src)


def _strip_source(p: Params) -> Params:
    return Params(p._leaves, {k: v for k, v in p._static.items() if k != "source"})


# --------------------------------------------------------------------------------------------
# Outputs and the command
# --------------------------------------------------------------------------------------------


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("skippy-jax")
    except Exception:  # noqa: BLE001
        return "unknown"


def device_name() -> str:
    """The device the rollouts ran on, e.g. ``gpu: NVIDIA H100 80GB HBM3`` or ``cpu (2 cores)``."""
    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores)"
    return f"{d.platform}: {getattr(d, 'device_kind', '') or d}"


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.generic,)):
        v = v.item()  # then as a Python number (a NumPy NaN is null too)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_history(path: Path, problem: Problem, res: Result):
    keys = [v.key for v in problem.variables]
    mkeys = sorted({k for r in res.history for k in r["metrics"]})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "objective", *keys, *mkeys, "start", "grad_norm"])
        for r in res.history:
            w.writerow([r["step"], repr(r["objective"]), *[repr(float(a)) for a in r["x"]],
                        *[repr(r["metrics"].get(k, float("nan"))) for k in mkeys], r["start"], repr(r["grad_norm"])])


def plot_convergence(path: Path, problem: Problem, res: Result, title: str, cem: bool = False):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), dpi=110)
    ax, bx = fig.add_subplot(121), fig.add_subplot(122)
    steps = [r["step"] for r in res.history]
    F = np.array([r["objectives"] for r in res.history])
    if cem:  # a new population every iteration: its candidates as points, the best so far as the line
        for k, row in zip(steps, F):
            ax.plot(np.full(row.shape, k), row, ".", ms=3, alpha=0.5, color="C0",
                    label="candidates (mean score)" if k == steps[0] else None)
        ax.plot(steps, [r["objective"] for r in res.history], "k", lw=1.6, label="best so far")
    else:
        for s in range(F.shape[1]):
            ax.plot(steps, F[:, s], lw=0.8, alpha=0.6, label=f"start {s}" if F.shape[1] <= 8 else None)
        ax.plot(steps, [r["objective"] for r in res.history], "k", lw=1.6, label="best start")
    ax.set_xlabel("iteration" if cem else "step")
    ax.set_ylabel("hop_score (whole hops; the mean over the copies)" if cem else
                  f"objective ({problem.name}" + (f", {problem.unit})" if problem.unit else ")"))
    if np.all(F[np.isfinite(F)] > 0):
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    lo, hi = _bounds(problem.variables)
    X = np.array([r["x"] for r in res.history])
    for j, v in enumerate(problem.variables):
        if np.isfinite(lo[j]) and np.isfinite(hi[j]):
            bx.plot(steps, (X[:, j] - lo[j]) / (hi[j] - lo[j]), label=f"{v.key} [{lo[j]:g}, {hi[j]:g}] {v.unit}")
        else:
            bx.plot(steps, X[:, j], label=f"{v.key} ({v.unit})")
    bx.set_xlabel("iteration (the best so far)" if cem else "step")
    bx.set_ylabel("value within its bounds (0 = LO, 1 = HI)")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)


def _move_into_place(tmp: Path, out: Path):
    outdir.raise_if_interrupted()
    if not out.exists():
        os.replace(tmp, out)
        return
    for f in tmp.iterdir():
        os.replace(f, out / f.name)
    tmp.rmdir()


def run_optimise(prep: Prepared, out: str | Path, *, optimizer: str = "adam", steps: int = 50, n_starts: int = 1,
                 seed: int = 0, argv: Sequence[str] | None = None, progress: bool | str = False,
                 log=print, cem_samples: int = CEM_SAMPLES) -> dict:
    """Build the problem, optimise, write and verify the design, write every output into ``out``
    (through a temporary folder). Returns metrics.json's dict. ``optimizer`` ``"cem"``: the hop
    objective's whole-hop search (:func:`cem_optimise`, ``cem_samples`` candidates per step)."""
    spec = prep.spec
    options = {**prep.options, "seed": seed}
    check_cem(prep, optimizer, n_starts)
    problem = spec.build(prep.p, prep.variables, prep.targets, options)
    desc = f"skippy optimise {prep.p.machine} --objective {spec.name}"
    if optimizer == "cem":
        res = cem_optimise(problem, prep, steps=steps, samples=cem_samples, robust=int(options.get("robust") or 0),
                           seed=seed, progress=progress, desc=desc)
    else:
        res = optimise(problem, optimizer=optimizer, steps=steps, n_starts=n_starts, seed=seed, progress=progress,
                       desc=desc)
    if optimizer == "cem":  # the search's own score, not the push's objective
        from skippy_jax.optimise import hop as OH

        metric, v = OH.hop_target(prep.p, prep.targets)
        n_rob = int(options.get("robust") or 0)
        problem = dataclasses.replace(problem, notes=(
            f"cem over whole hops: hop_score at {metric} {v:g} m/s (the {metric} miss, not re-balanced, a fall, "
            f"the final CoM offset, the bounce)" + (f"; the mean over {n_rob} hops per candidate, the nominal and "
                                                    f"{n_rob - 1} with N(0, {OH.ROBUST['dv']:g} V) on every sample and "
                                                    f"the landing gains x U(1 -+ {OH.ROBUST['gain']:g})"
                                                    if n_rob > 1 else "")))
    improved = bool(res.objective < res.objective_initial)
    cmdline = "skippy " + " ".join(argv) if argv is not None else "(python API)"
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    vals = values_dict(problem.variables, res.x)
    header = "".join([
        f"# design.toml written by skippy optimise (skippy-jax {_version()}), {now}\n",
        f"# source model: {prep.source}\n",
        f"# objective: {spec.name}: {problem.notes}\n",
        f"# objective {res.objective_initial:.6g} -> {res.objective:.6g} after {res.steps} steps "
        f"({optimizer}, " + (f"{cem_samples} candidates" if optimizer == "cem" else f"{n_starts} start(s)")
        + f", {res.stopped})\n",
        f"# command line: {cmdline}\n",
        *[f"# optimised: {v.key} = {vals[v.key]!r} {v.unit} (was {v.init!r}; bounds {v.lo:g} to {v.hi:g})\n"
          for v in problem.variables],
        *([f"# --set {k} = {v!r}\n" for k, v in prep.overrides.items()]),
        "\n",
    ])
    text, p_design = design_text(prep, res.x, header)
    verified = problem.verify(p_design) if problem.verify is not None else {"ok": False, "error": "no verify"}
    repaired = None
    if problem.repair is not None and not verified.get("ok"):
        # the design failed its full-fidelity rerun: the objective's repair (the hop: a landing
        # searched on whole hops), written beside the optimised values and verified again
        repaired = problem.repair(p_design, verified)
        if repaired is not None and repaired.get("found"):
            prep = _with_repair(prep, repaired)
            header = header[:-1] + _repair_lines(repaired, "the optimised design's") + "\n"
            verified_before = verified
            text, p_design = design_text(prep, res.x, header)
            verified = problem.verify(p_design)
            repaired["verified_before"] = verified_before
    cons = {}
    for c in problem.constraints:
        val = res.constraints.get(c.name)
        cons[c.name] = {"value": val, "limit": c.limit, "unit": c.unit, "sense": c.sense,
                        "ok": None if val is None else c.ok(val)}
    md = {
        "objective_name": spec.name, "objective_unit": problem.unit, "objective": res.objective,
        "objective_initial": res.objective_initial,
        "improved": improved, "steps": res.steps, "stopped": res.stopped, "seconds": res.seconds,
        "device": device_name(), "optimizer": optimizer, "starts": n_starts, "seed": seed,
        **({"cem_samples": cem_samples, "robust_copies": int(options.get("robust") or 0)} if optimizer == "cem" else {}),
        "best_start": res.best_start, "evaluations": res.evaluations, "grad_mode": problem.grad_mode,
        "values": vals, "values_initial": {v.key: v.init for v in problem.variables},
        "bounds": {v.key: [v.lo, v.hi] for v in problem.variables}, "units": {v.key: v.unit for v in problem.variables},
        "metrics": res.metrics, "constraints": cons, "targets": prep.targets, "verified": verified,
        "source_model": prep.source, "command_line": cmdline, "notes": problem.notes,
    }
    if repaired is not None:
        md["repair"] = repaired
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "design.toml").write_text(text)
        write_history(tmp / "history.csv", problem, res)
        plot_convergence(tmp / "convergence.png", problem, res,
                         f"{prep.p.machine}: {spec.name}, {optimizer}, "
                         + (f"{cem_samples} candidates" if optimizer == "cem" else f"{n_starts} start(s)"),
                         cem=optimizer == "cem")
        (tmp / "metrics.json").write_text(json.dumps(_jsonable(md), indent=2))
        for name, body in problem.files.items():
            (tmp / name).write_text(body)
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log(json.dumps({"objective_initial": res.objective_initial, "objective": res.objective, "values": vals,
                    "improved": improved, "verified_ok": verified.get("ok")}))
    if not improved:
        print(f"warning: the design is no better than the start (objective {res.objective:.6g} vs "
              f"{res.objective_initial:.6g}); {out}/design.toml holds the start's values "
              f"(metrics.json: improved = false)", file=sys.stderr)
    if not verified.get("ok"):
        why = verified.get("ok_means", verified.get("error", ""))
        failed = verified.get("failed")
        print(f"warning: the design failed its full-fidelity rerun"
              + (f": {'; '.join(failed)}" if failed else "")
              + (f" (ok means: {why})" if why else "")
              + "; metrics.json: verified.ok = false", file=sys.stderr)
    log(f"wrote {out}/design.toml, metrics.json, history.csv, convergence.png"
        + "".join(f", {n}" for n in problem.files))
    if "simulate" in verified:
        log(f"rerun it with: {verified['simulate'].replace('DIR', str(out))}")
    return md


def _with_repair(prep: Prepared, repaired: dict) -> Prepared:
    """``prep`` with a repair's values (``repaired["values"]``, model keys) set in its model and
    recorded among its overrides (what design.toml writes)."""
    p = prep.p
    for k, v in repaired["values"].items():
        p = p.set(k, v)
    return dataclasses.replace(prep, p=p, overrides={**prep.overrides, **repaired["values"]})


def _repair_lines(repaired: dict, whose: str) -> str:
    """design.toml's ``# repaired:`` header lines, one per repaired key."""
    return "".join(f"# repaired: {k} = {v!r} (landing search: {repaired['succeeded']} of {repaired['candidates']} "
                   f"landings re-balance; {whose} own landing did not)\n" for k, v in repaired["values"].items())


# the hop objectives' term weights with the landing's-start terms off (vx, L, the predicted touchdown
# and capture: optimise.hop.hop_terms), the limits and the lift-off kept (the API's
# options={"weights": ALONG_WEIGHTS}; not the CLI's default: see run_pareto)
ALONG_WEIGHTS = {"vx": 0.0, "L": 0.0, "cx": 0.0, "capture": 0.0}


def run_pareto(prep: Prepared, out: str | Path, *, steps: int = 15, weights=None,
               argv: Sequence[str] | None = None, log=print, verify: bool = True, repair: bool = True) -> dict:
    """``skippy optimise MODEL --pareto A,B``: the front between objectives A and B
    (:func:`skippy_jax.optimise.hop.pareto`: weighted sums, every weight one start of one
    vmapped L-BFGS) over ``prep.variables`` (``--vary``, default the objective's natural ones).
    Writes, through a temporary folder: ``front.csv`` (per point: the weights, both objectives,
    every metric, every varied value), ``front.png`` (B against A), ``point_<k>/design.toml``
    (complete model files, header with provenance) and ``metrics.json``. ``verify``: each point's
    design rerun at full fidelity (:func:`skippy_jax.optimise.hop.verify_hop`, the whole hop
    ``skippy simulate DIR/point_<k>/design.toml --command hop`` runs), its metrics under
    ``verified`` per point (``ok``: landed, re-balanced, within the hip stops) and ``verified_ok``
    in front.csv; ``verify=False``: ``verified`` is "not run". ``repair`` (with ``verify``): a
    point whose own landing fails gets :func:`skippy_jax.optimise.hop.search_landing` (as
    ``--objective hop_height`` does), the chosen landing written into its design.toml (a
    ``# repaired:`` header line per key) and verified again; metrics.json ``repair`` per point
    (null where not needed), front.csv ``landing_searched`` and ``landing_found``."""
    import time

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skippy_jax.optimise import hop as OH

    objs = tuple(prep.options["pareto"])
    known = load_objectives()
    for o in objs:
        if o not in known or prep.p.kind not in known[o].kinds:
            raise ParamError(f"--pareto {','.join(objs)}: {o!r} is not an objective for {prep.p.kind} models "
                             f"(for it: {', '.join(sorted(n for n, s in known.items() if prep.p.kind in s.kinds))})")
    along = prep.options.get("along")
    opts = {k: v for k, v in prep.options.items() if k not in ("pareto", "along")}
    if along is not None:
        # the epsilon-constraint front: the held key joins the design's values (design.toml); the
        # first objective keeps all its terms (hop_height: the landing's start too). Measured
        # (README, Co-design): with the landing's-start terms off (ALONG_WEIGHTS, the API's
        # options={"weights": ...}) the postures 30-45 mm took off at 1.59-1.77 m/s and none
        # re-balanced, with a landing search or without; with them on, 3 of 5 re-balanced unaided
        prep = dataclasses.replace(prep, variables=tuple(prep.variables) + (along["variable"],))
    t0 = time.time()
    pts = OH.pareto(prep.p, objs, weights=weights, options=opts, variables=list(prep.variables), steps=steps,
                    along=None if along is None else (along["variable"].key, along["values"]))
    seconds = time.time() - t0
    checks, preps, repairs = [], [prep] * len(pts), [None] * len(pts)
    if verify:  # the whole hop of every point (one compile: the designs are traced values)
        for k, (w, x, m) in enumerate(pts):
            try:
                checks.append(_jsonable(OH.verify_hop(with_values(prep.p, prep.variables, jnp.asarray(x)))))
            except ParamError as e:
                checks.append({"ok": False, "error": str(e)})
            log(f"point {k}: full-fidelity hop {'re-balanced' if checks[-1].get('ok') else 'FAILED'}")
            if repair and not checks[-1].get("ok") and "error" not in checks[-1]:
                # as skippy optimise --objective hop_height does: a landing searched on whole hops
                # for this point's design, written into its design.toml and verified again
                rep = OH.search_landing(with_values(prep.p, prep.variables, jnp.asarray(x)), log=log)
                if rep.get("found"):
                    preps[k] = _with_repair(prep, rep)
                    rep["verified_before"] = checks[-1]
                    checks[-1] = _jsonable(OH.verify_hop(with_values(preps[k].p, prep.variables, jnp.asarray(x))))
                    log(f"point {k}: with the searched landing {'re-balanced' if checks[-1].get('ok') else 'FAILED'}")
                repairs[k] = {q: rep[q] for q in ("found", "values", "succeeded", "candidates", "neighbours",
                                                   "bounce_m", "seconds", "grid", "verified_before") if q in rep}
    seconds_verify = time.time() - t0 - seconds
    cmdline = "skippy " + " ".join(argv) if argv is not None else "(python API)"
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    keys = [v.key for v in prep.variables]
    rows, designs = [], []
    for k, (w, x, m) in enumerate(pts):
        vals = values_dict(prep.variables, x)
        ver = ("rerun at full fidelity: " + ("re-balanced" if checks[k].get("ok") else "FAILED (see metrics.json)")
               if verify else "not rerun at full fidelity: skippy simulate <this file> --command hop checks it")
        rep = repairs[k]
        header = "".join([
            f"# design.toml written by skippy optimise --pareto (skippy-jax {_version()}), {now}\n",
            f"# source model: {prep.source}\n",
            (f"# point {k} of the front {objs[0]} / {objs[1]}: {along['variable'].key} held at {m['along_value']:.6g}, "
             f"{objs[0]} optimised (epsilon-constraint); objectives " if along is not None else
             f"# point {k} of the front {objs[0]} / {objs[1]}: weights {w}; objectives ")
            + ", ".join(f"{o} {m[f'objective_{o}']:.6g}" for o in objs) + "\n",
            f"# command line: {cmdline}\n",
            _repair_lines(rep, "the point's") if rep is not None and rep.get("found") else "",
            f"# {ver}\n\n",
        ])
        text, _ = design_text(preps[k], x, header)
        designs.append(text)
        row = {"point": k, **{f"weight_{o}": wi for o, wi in zip(objs, w)}, **m, **vals}
        if verify:
            row["verified_ok"] = bool(checks[k].get("ok"))
            row["landing_searched"] = rep is not None
            row["landing_found"] = bool(rep is not None and rep.get("found"))
        rows.append(row)
    # non-dominated among the points whose whole hop re-balanced (all points without verify), by
    # the minimised objectives
    ok_rows = [r for r in rows if r.get("verified_ok", True)]
    for r in rows:
        r["on_front"] = bool(r.get("verified_ok", True)) and not any(
            all(q[f"objective_{o}"] <= r[f"objective_{o}"] for o in objs)
            and any(q[f"objective_{o}"] < r[f"objective_{o}"] for o in objs) for q in ok_rows)
    md = {"pareto": list(objs), "method": "weighted sums" if along is None else "epsilon-constraint",
          "along": None if along is None else {"key": along["variable"].key,
                                                "values": [float(v) for v in along["values"]]},
          "options": _jsonable({k: v for k, v in opts.items() if k == "weights"}),
          "points": _jsonable(rows), "steps": steps, "seconds": seconds,
          "device": device_name(), "varied": keys, "source_model": prep.source, "command_line": cmdline,
          "verified": checks if verify else "not run"}
    if verify:
        md["seconds_verify"] = seconds_verify
        md["repair"] = repairs  # per point: the landing search where its own landing failed (else null)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        cols = list(rows[0])
        with open(tmp / "front.csv", "w") as f:
            f.write(",".join(cols) + "\n")
            for r in rows:
                f.write(",".join(repr(float(r[c])) if isinstance(r[c], (int, float, np.floating)) else str(r[c])
                                 for c in cols) + "\n")
        for k, text in enumerate(designs):
            (tmp / f"point_{k}").mkdir()
            (tmp / f"point_{k}" / "design.toml").write_text(text)
        fig, ax = plt.subplots(figsize=(5, 4))
        # the objectives' own metrics where they have one of their name (hop_height m, |Gv|), else
        # the minimised objectives
        named = all(o in rows[0] for o in objs)
        a = [r[objs[0]] if named else r[f"objective_{objs[0]}"] for r in rows]
        b = [r[objs[1]] if named else r[f"objective_{objs[1]}"] for r in rows]
        ax.plot(a, b, "-", color="0.6", zorder=1)
        front = [r for r in rows if r.get("on_front")]
        if front:
            ax.scatter([r[objs[0]] if named else r[f"objective_{objs[0]}"] for r in front],
                       [r[objs[1]] if named else r[f"objective_{objs[1]}"] for r in front],
                       s=120, facecolors="none", edgecolors="k", zorder=3, label="non-dominated, re-balanced")
        if verify:  # re-balanced at full fidelity (filled) or not (a cross)
            okm = np.array([bool(r["verified_ok"]) for r in rows])
            ax.scatter(np.asarray(a)[okm], np.asarray(b)[okm], marker="o", color="C2", zorder=2,
                       label="whole hop re-balanced")
            ax.scatter(np.asarray(a)[~okm], np.asarray(b)[~okm], marker="x", color="C3", zorder=2,
                       label="whole hop failed")
            ax.legend(fontsize=8)
        else:
            ax.scatter(a, b, marker="o", color="C0", zorder=2)
        for r, ai, bi in zip(rows, a, b):
            ax.annotate(str(r["point"]), (ai, bi), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_xlabel(objs[0] if named else f"objective {objs[0]} (minimised)")
        ax.set_ylabel(objs[1] if named else f"objective {objs[1]} (minimised)")
        ax.set_title(f"{prep.p.machine}: Pareto front, " + (f"{len(rows)} weightings" if along is None else
                     f"{along['variable'].key} held at {len(rows)} values"), fontsize=9)
        fig.tight_layout()
        fig.savefig(tmp / "front.png", dpi=120)
        plt.close(fig)
        (tmp / "metrics.json").write_text(json.dumps(_jsonable(md), indent=2))
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log(f"wrote {out}/front.csv, front.png, metrics.json, point_0..{len(rows) - 1}/design.toml "
        f"({len(rows)} points, {seconds:.0f} s)")
    return md
