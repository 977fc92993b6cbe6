"""Parameter files: every shipped model loads; bad files and --set values are rejected clearly.

Each bad case checks that the message names the key, the value, the unit (where it has one) and
the valid range, and that the error comes before anything is compiled (load_dict / the CLI never
reach JAX tracing for these).
"""

import copy
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

import skippy_jax as sj
from skippy_jax.app import cli
from skippy_jax.params import ParamError, load_dict

MODELS = ["rwp", "idp", "rolling_dp", "rolling_dp_hw", "wheel", "skippy2d"]


def raw(name):
    return tomllib.loads(Path(f"models/{name}.toml").read_text())


@pytest.mark.parametrize("name", MODELS)
def test_shipped_models_load(name):
    p = sj.load(f"models/{name}.toml")
    assert p.machine == name
    leaves = jax.tree_util.tree_leaves(p)
    assert leaves and all(isinstance(x, jax.Array) for x in leaves)


def test_params_are_a_pytree_for_vmap_and_grad():
    """vmap over a radius leaf and grad into it flow through load()'s pytree."""
    p = sj.load("models/rolling_dp.toml")
    f = lambda r: (p.set("contact.radius", r).contact.radius * 2.0) ** 2  # noqa: E731
    assert jnp.allclose(jax.vmap(f)(jnp.array([1.0, 2.0])), jnp.array([4.0, 16.0]))
    assert float(jax.grad(f)(1.0)) == pytest.approx(8.0)
    q = sj.load("models/rolling_dp.toml", **{"contact.radius": 0.04})
    assert float(q.contact.radius) == pytest.approx(0.04)


def _edit(name, sec, key, value=None, delete=False):
    d = copy.deepcopy(raw(name))
    if delete:
        del d[sec][key]
    else:
        d.setdefault(sec, {})[key] = value
    return d


BAD_FILES = [
    # (id, model, section, key, value, delete, words that must appear)
    ("negative mass", "rolling_dp", "body1", "mass", -1.0, False, ["body1.mass", "-1.0", "kg", "> 0"]),
    ("zero inertia", "idp", "body2", "inertia", 0.0, False, ["body2.inertia", "0.0", "kg m^2", "> 0"]),
    ("radius beyond geometry", "rolling_dp", "contact", "radius", 0.3, False,
     ["contact.radius", "0.3", " m", "<= 0.28"]),
    ("negative radius", "wheel", "contact", "radius", -0.01, False, ["contact.radius", "-0.01", " m", ">= 0"]),
    ("unknown key", "idp", "body1", "colour", 1.0, False, ["body1.colour", "unknown key"]),
    ("wrong type", "rolling_dp", "body2", "mass", "heavy", False, ["body2.mass", "'heavy'", "wrong type", "kg"]),
    ("missing required", "rolling_dp", "body2", "com_y", None, True, ["body2.com_y", "required", " m"]),
    ("slope out of range", "rolling_dp", "contact", "slope", 2.0, False, ["contact.slope", "2.0", "rad", "<= 1.0472"]),
    ("bool expected", "rwp", "contact", "pinned", 1, False, ["contact.pinned", "wrong type", "true or false"]),
    ("screw triangle does not close", "skippy2d", "kine", "q10_max", 0.3, False,
     ["kine.q10_max", "0.3", " m", "triangle", "< 0.15"]),
    ("spring theta range", "skippy2d", "springs", "main_theta", 7.0, False, ["springs.main_theta", "7.0", "rad", "< 6.28"]),
]


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_parameter_file_rejected(case):
    _, name, sec, key, value, delete, words = case
    with pytest.raises(ParamError) as e:
        load_dict(_edit(name, sec, key, value, delete), src=f"{name}.toml")
    msg = str(e.value)
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_kind_rejected():
    d = raw("idp")
    d["kind"] = "tricycle"
    with pytest.raises(ParamError, match="kind = 'tricycle' is unknown"):
        load_dict(d)


BAD_SETS = [
    ("misspelled key", "contact.raduis=0.04", ["contact.raduis", "unknown key"]),
    ("mass zero", "body1.mass=0", ["body1.mass", "0", "kg", "> 0"]),
    ("radius too large", "contact.radius=0.5", ["contact.radius", "0.5", " m", "<= 0.28"]),
    ("not key=value", "contact.radius", ["key=value"]),
    ("text for a number", "body2.inertia=abc", ["body2.inertia", "'abc'", "wrong type"]),
]


@pytest.mark.parametrize("case", BAD_SETS, ids=[c[0] for c in BAD_SETS])
def test_bad_set_value_rejected_by_cli(case, capsys):
    _, setting, words = case
    rc = cli.main(["info", "models/rolling_dp.toml", "--set", setting])
    err = capsys.readouterr().err
    assert rc == 2
    for w in words:
        assert w in err, (w, err)


def test_missing_file():
    with pytest.raises(ParamError, match="not found"):
        sj.load("models/nope.toml")
