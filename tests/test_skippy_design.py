"""Skippy's controller tree follows traced design changes (apply_tree_params).

Reference: the MJCF rebuilt by MuJoCo's compiler from the changed parameter file. H and C at a
random configuration must agree to round-off (1e-10 relative, float64) for changes of a mass, a
CoM, a radius of gyration, a kinematic coordinate and the toe radius; vmap over foot mass works.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.dp import dynamics as dy
from skippy_jax._compat import mjx
from skippy_jax.skippy.info import apply_tree_params
from skippy_jax.skippy.model import skippy_tree_model

CHANGES = [("dyn.foot_m", 0.7), ("dyn.torso_cx", 0.35), ("dyn.leg_rog", 0.2), ("kine.p6x", 0.41),
           ("contact.radius", 0.03)]


@pytest.fixture(scope="module")
def base():
    p = sj.load("models/skippy2d.toml")
    mx = mjx.put_model(skippy_tree_model(p))
    f = jax.jit(lambda mx, q, qd: dy.tree_H_C(mx, q, qd)[:2])
    return p, mx, f


@pytest.mark.parametrize("key,value", CHANGES)
def test_traced_design_equals_rebuilt_model(base, key, value):
    p, mx, f = base
    q = jnp.asarray(np.random.default_rng(1).uniform(-0.5, 0.5, 10))
    qd = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, 10))
    p2 = sj.load("models/skippy2d.toml", **{key: value})
    H_ref, C_ref = f(mjx.put_model(skippy_tree_model(p2)), q, qd)
    H, C = f(apply_tree_params(mx, p.set(key, value)), q, qd)
    assert jnp.linalg.norm(H - H_ref) <= 1e-10 * jnp.linalg.norm(H_ref)
    assert jnp.linalg.norm(C - C_ref) <= 1e-10 * jnp.linalg.norm(C_ref)


def test_vmap_over_foot_mass(base):
    p, mx, f = base
    q, qd = jnp.zeros(10), jnp.zeros(10)
    masses = jnp.array([0.4, 0.52, 0.7])
    Hs = jax.vmap(lambda m: f(apply_tree_params(mx, p.set("dyn.foot_m", m)), q, qd)[0])(masses)
    total = jax.vmap(lambda m: jnp.sum(apply_tree_params(mx, p.set("dyn.foot_m", m)).body_mass))(masses)
    assert np.allclose(np.asarray(total) - np.asarray(masses), 5.472 - 0.52, atol=1e-6)
    assert not np.allclose(Hs[0], Hs[2])
