"""The contract between the objectives and the optimiser runner of ``skippy optimise``.

An *objective* (``skippy_jax/optimise/tracking.py``, ``skippy_jax/optimise/hop.py``, ...) is registered in
:data:`OBJECTIVES` as an :class:`ObjectiveSpec`. Its ``build`` turns a loaded model, the
``--vary`` / ``--target`` choices and the run options into a :class:`Problem`: a pure, jittable,
differentiable ``evaluate(x)`` of the varied values ``x`` (shape ``(n,)``, physical units, the
order of ``Problem.variables``), the constraints it reports, and ``verify``, the full-fidelity
rerun of a finished design. The runner (``skippy_jax/optimise/run.py``) owns everything generic: bounds by
reparameterisation, optax (Adam with a schedule, ``optax.lbfgs``), ``--starts M`` as one vmapped
call, the stop on convergence, the progress bar, ``history.csv``, ``convergence.png``,
``metrics.json`` and the ``design.toml`` it writes with :func:`with_values` applied.

Keys of varied values are the model file's dotted keys (``contact.radius``,
``control.lambda4``, ``springs.main_F25``); one element of an array key is written
``hop.profile[3]`` (0-based); ``--vary hop.profile`` expands to every element.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from skippy_jax.params import Params

_ELEMENT = re.compile(r"^(?P<key>[a-z_0-9]+\.[a-z_0-9]+)\[(?P<i>\d+)\]$")


@dataclasses.dataclass(frozen=True)
class Variable:
    """One varied value: a model key (or ``key[i]``), its bounds and unit, and its start."""

    key: str
    lo: float
    hi: float
    unit: str
    init: float


@dataclasses.dataclass(frozen=True)
class Constraint:
    """A reported constraint: ``Evaluation.constraints[name] <= limit`` (``sense="<="``) or
    ``>= limit`` (``sense=">="``) is satisfied. The objective folds its own penalty into
    ``Evaluation.objective``; the runner reports ``{value, limit, ok}`` in ``metrics.json``."""

    name: str
    limit: float
    unit: str
    sense: str = "<="

    def ok(self, value: float) -> bool:
        return bool(value <= self.limit) if self.sense == "<=" else bool(value >= self.limit)


class Evaluation(NamedTuple):
    """What ``Problem.evaluate(x)`` returns (all scalars, traced)."""

    objective: jax.Array  # the minimised value, penalties included
    metrics: dict  # name -> scalar (e.g. v_takeoff, rms_error), written to history and metrics.json
    constraints: dict  # name -> scalar, compared with Problem.constraints' limits


@dataclasses.dataclass(frozen=True)
class Problem:
    """One optimisation problem, built by an :class:`ObjectiveSpec`.

    ``evaluate(x) -> Evaluation``: pure, jittable, differentiable (reverse mode; forward mode
    where the objective says so), vmappable over starts. ``verify(p) -> dict``: the full-fidelity
    rerun of the design ``p`` (the same metrics ``skippy simulate`` writes for it) with an
    ``"ok"`` bool (e.g. landed and re-balanced, within limits). ``grad_mode``: ``"reverse"`` or
    ``"forward"`` (``jax.jacfwd``: cheaper for few variables through long rollouts)."""

    name: str
    variables: tuple[Variable, ...]
    evaluate: Callable[[jax.Array], Evaluation]
    constraints: tuple[Constraint, ...] = ()
    verify: Callable[[Params], dict] | None = None
    grad_mode: str = "reverse"
    notes: str = ""
    # added for the runner: the objective's unit (axis labels, metrics.json "objective_unit")
    unit: str = ""
    # added for the runner: extra files it writes into --out, {name: text} (e.g. the sampled command)
    files: Mapping[str, str] = dataclasses.field(default_factory=dict)
    # added for the runner: ``repair(p, verified) -> dict | None``, called when the design fails its
    # full-fidelity rerun: {"found": bool, "values": {model key: value}, ...} to write into the
    # design beside the optimised values (the hop: a landing search, optimise.hop.search_landing),
    # or None where it does not apply. The runner re-verifies the repaired design.
    repair: Callable[[Params, dict], dict | None] | None = None
    # added for the runner: Adam's initial learning rate (the normalised box's step) where the
    # objective needs another than the runner's default (run.optimise's ``lr``)
    lr: float | None = None


@dataclasses.dataclass(frozen=True)
class ObjectiveSpec:
    """A registered objective. ``build(p, variables, targets, options) -> Problem``; ``variables``
    are already parsed and bounded :class:`Variable`s (the runner expands ``natural_vary`` when
    ``--vary`` is absent), ``targets`` the ``--target`` values merged over ``default_targets``,
    ``options`` a dict with ``command`` (str | None), ``plant`` ("ideal" | "mjx"), ``robust`` (int,
    0 = off), ``seed`` (int) and any objective-specific flags."""

    name: str
    kinds: tuple[str, ...]  # model kinds it applies to: "skippy2d", "double_pendulum"
    natural_vary: tuple[str, ...]  # default --vary keys
    default_targets: Mapping[str, float]
    build: Callable[..., Problem]
    doc: str = ""
    needs_command: bool = False  # True: --command is required (DP tracking); False: refused if given
    # Added for the runner (all optional; the defaults keep an objective written without them valid):
    # metric -> (lo, hi, unit) a --target may ask for; metrics not here nor in default_targets are refused
    target_ranges: Mapping[str, tuple[float, float, str]] = dataclasses.field(default_factory=dict)
    # default_vary(p) -> keys: the natural variables for this model (None: natural_vary)
    default_vary: Callable[[Params], tuple[str, ...]] | None = None
    # default_bounds(p, key) -> (lo, hi) | None: sane bounds, intersected with the key's valid range
    default_bounds: Callable[[Params, str], tuple[float, float] | None] | None = None
    # check(p, variables, targets, options): raise ParamError for bad options before anything compiles
    check: Callable[..., None] | None = None
    # the option names (of ObjectiveSpec.build's options) it takes; a given option outside it is refused
    # (None: every option is passed through and the objective decides)
    accepts: tuple[str, ...] | None = None
    # map_variables(p, variables) -> variables: the objective's own renaming of the parsed --vary
    # keys for this model, applied by the runner before anything is built, so that the design
    # written and verified holds the values under the keys the objective evaluated (the hop: the
    # profile samples under hop.profile_main_springs when the main springs are on)
    map_variables: Callable[[Params, tuple[Variable, ...]], tuple[Variable, ...]] | None = None
    # default_targets_for(p) -> {metric: value}: the defaults for this model (None: default_targets)
    default_targets_for: Callable[[Params], Mapping[str, float]] | None = None
    # True: one --target at most, and a given one replaces the defaults (the hop: v_takeoff or v_liftoff)
    one_target: bool = False


OBJECTIVES: dict[str, ObjectiveSpec] = {}


def register(spec: ObjectiveSpec) -> ObjectiveSpec:
    OBJECTIVES[spec.name] = spec
    return spec


def split_key(key: str) -> tuple[str, int | None]:
    """``"hop.profile[3]"`` -> ``("hop.profile", 3)``; ``"contact.radius"`` -> (key, None)."""
    m = _ELEMENT.match(key)
    return (m["key"], int(m["i"])) if m else (key, None)


def with_values(p: Params, variables: Sequence[Variable], x) -> Params:
    """``p`` with the varied values ``x`` ((n,), possibly traced) in place of the model's."""
    x = jnp.asarray(x)
    for j, v in enumerate(variables):
        key, i = split_key(v.key)
        sec, name = key.split(".", 1)
        if i is None:
            p = p.set(key, x[j])
        else:
            old = jnp.asarray(getattr(getattr(p, sec), name))
            p = p.set(key, old.at[i].set(x[j].astype(old.dtype)))
    return p


def values_dict(variables: Sequence[Variable], x) -> dict[str, Any]:
    """``{key: float}`` of the varied values (metrics.json ``values``)."""
    return {v.key: float(xi) for v, xi in zip(variables, list(jnp.asarray(x)))}


def strong_types(tree):
    """``tree`` with every leaf strongly typed. ``optax.lbfgs``'s init state holds weakly typed
    scalars (its line search's info) that its update returns strongly typed, so a jitted step fed
    the init state compiles twice: once for the first step and once for every later one (measured
    on the hop objective: 143 s of the first L-BFGS steps' compile). Optimiser inits go through
    this."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=jnp.asarray(a).dtype), tree)


def reverse_via_forward(fun: Callable) -> Callable:
    """``fun(x, *args)`` (``x`` one array (n,), ``args`` float arrays not differentiated, any
    pytree out) with its reverse-mode derivative in ``x`` (``jax.grad``, ``jax.vjp``: what
    optax's line searches call) computed in forward mode: the primal pass runs ``jax.jacfwd``
    over the n components of ``x`` and keeps the Jacobian, the backward pass contracts it with
    the cotangent (``args`` get zero cotangents). For :attr:`Problem.grad_mode` ``"forward"``
    objectives (few variables through long rollouts, where a checkpointed reverse pass compiles
    slowly). The result is not itself forward-differentiable (a ``jax.custom_vjp``)."""

    @jax.custom_vjp
    def f(x, *args):
        return fun(x, *args)

    def fwd(x, *args):
        jac, out = jax.jacfwd(lambda x: (lambda o: (o, o))(fun(x, *args)), has_aux=True)(x)
        return out, (jac, args)

    def bwd(res, ct):
        jac, args = res
        parts = jax.tree_util.tree_map(lambda c, j: jnp.tensordot(c, j, axes=jnp.ndim(c)), ct, jac)
        return (sum(jax.tree_util.tree_leaves(parts)),) + tuple(jax.tree_util.tree_map(jnp.zeros_like, args))

    f.defvjp(fwd, bwd)
    return f
