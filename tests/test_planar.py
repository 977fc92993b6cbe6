"""skippy_jax.physics.planar (the controller trees' H, C and CoM in closed form) against MJX.

What it compares: the planar spatial-vector H, C (Featherstone's planar algebra) and the CoM
against MJX's own smooth pipeline on the same model (``dp.dynamics.tree_H_C``: ``qM`` and
``qfrc_bias``; ``mjx.kinematics``' ``xipos`` mass-weighted) at 20 random states, on Skippy's tree
(its design applied traced by ``apply_controller_params``, nominal and edited) and on the double
pendulums' trees (idp, rolling_dp on a 0.3 rad slope with a 5 cm wheel: a slide along the slope,
the wheel's). Both compute the same rigid-body mechanics in float64, one by 3D spatial algebra
per tree level, one in the plane vectorised over the bodies, so they agree to round-off:
tolerance 1e-12 relative to each quantity's largest entry (measured ~5e-16). The reduction
``tree_reduced`` (G' H G and G' (C + H g) without forming H, what both controllers call) is
checked the same way against MJX's H and C reduced in numpy by a random G and g. MJX itself is
checked against Pinocchio in test_dynamics_pinocchio.py and test_skippy_tree.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

import skippy_jax
from skippy_jax.dp import dynamics as dy
from skippy_jax.dp import model as mjcf
from skippy_jax.physics import planar as PL
from skippy_jax.skippy import control as SC


def _mjx_com(mx, q):
    d = mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=q))
    m = mx.body_mass
    return (jnp.sum(m[:, None] * d.xipos, 0) / jnp.sum(m))[jnp.array([0, 2])]


def _compare(mx, n, seed):
    PL.check_planar(mx)
    st = PL.structure(mx)
    rng = np.random.default_rng(seed)
    q = jnp.asarray(rng.uniform(-1.0, 1.0, (20, n)))
    qd = jnp.asarray(rng.uniform(-2.0, 2.0, (20, n)))
    ref = jax.jit(jax.vmap(lambda q, qd: (*dy.tree_H_C(mx, q, qd)[:2], _mjx_com(mx, q))))(q, qd)
    G = jnp.asarray(rng.standard_normal((n, 4)))  # a reduction to 4 columns, and its g, at random
    g = jnp.asarray(rng.standard_normal(n))
    got = jax.jit(jax.vmap(lambda q, qd: (*PL.tree_H_C(mx, q, qd, st), PL.tree_com(mx, q, st),
                                          *PL.tree_reduced(mx, q, qd, G, g, st))))(q, qd)
    # tree_reduced (G' H G, G' (C + H g) without forming H) against MJX's H and C reduced in numpy
    H, C = np.asarray(ref[0]), np.asarray(ref[1])
    Gn, gn = np.asarray(G), np.asarray(g)
    ref = (*ref, np.einsum("jc,njk,kd->ncd", Gn, H, Gn), np.einsum("jc,nj->nc", Gn, C + H @ gn))
    for name, a, b in zip(("H", "C", "com", "H_G", "C_G"), ref, got):
        a, b = np.asarray(a), np.asarray(b)
        err = np.max(np.abs(a - b)) / np.max(np.abs(a))
        assert err < 1e-12, (name, err)
    return got


@pytest.mark.parametrize("edit", [{}, {"dyn.torso_m": 4.5, "kine.p8x": -0.04, "contact.radius": 0.02}],
                         ids=["nominal", "edited"])
def test_skippy_tree_H_C_com_equal_mjx(edit):
    """Skippy's 10-joint tree (3 slides, 6 hinges, the nut's slide) with the design set from
    traced parameters (the controller's own path), at 20 random states."""
    p = skippy_jax.load("models/skippy2d.toml", **edit)
    tree = SC.build_controller_tree(skippy_jax.load("models/skippy2d.toml"))
    mx = jax.jit(lambda p: SC.apply_controller_params(tree, p))(p)
    _compare(mx, 10, 0)


@pytest.mark.parametrize("name,over", [("idp", {}), ("rolling_dp", {"contact.slope": 0.3, "contact.radius": 0.05})],
                         ids=["idp", "rolling_dp_slope"])
def test_dp_trees_H_C_com_equal_mjx(name, over):
    """The double pendulums' controller trees (a fictitious slide, the rolling slide along the
    slope, two hinges), at 20 random states."""
    p = skippy_jax.load(f"models/{name}.toml", **over)
    mx = mjcf.apply_params(mjcf.build_tree(p), p)
    _compare(mx, int(mx.nq), 1)


def test_structure_refuses_what_is_not_a_planar_chain():
    """A ball joint (or a body with two joints) is not a planar tree: a clear error, not a wrong H."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="ball"/><geom size=".1" mass="1"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="hinges or slides"):
        PL.structure(mjx.put_model(m))


def test_small_products_equal_numpy():
    """physics.planar.mv / mm / rotate (the per-element products written as multiplies and sums, so
    that XLA on a GPU does not give each a GEMM kernel) against numpy's matmul and an explicit
    rotation matrix, on batched random operands in float64: the same sums in another order, so
    1e-14 (a few ulps of operands of order 1)."""
    rng = np.random.default_rng(3)
    A, B, x = rng.normal(size=(5, 3, 4)), rng.normal(size=(5, 4, 2)), rng.normal(size=(5, 4))
    th, v = rng.normal(size=7), rng.normal(size=(7, 2))
    np.testing.assert_allclose(PL.mv(jnp.asarray(A), jnp.asarray(x)), np.einsum("bij,bj->bi", A, x), atol=1e-14)
    np.testing.assert_allclose(PL.mm(jnp.asarray(A), jnp.asarray(B)), A @ B, atol=1e-14)
    R = np.stack([np.stack([np.cos(th), -np.sin(th)], -1), np.stack([np.sin(th), np.cos(th)], -1)], -2)
    np.testing.assert_allclose(PL.rotate(jnp.asarray(th), jnp.asarray(v)), np.einsum("bij,bj->bi", R, v), atol=1e-14)
