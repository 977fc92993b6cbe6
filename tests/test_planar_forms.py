"""The planar helpers' kernel-friendly forms (2026-12-25) against the forms they replaced.

On a GPU, XLA gave each stack (a concatenate) used twice and each ``.at[].set`` scatter's bounds
check a kernel of its own, and ended a fusion at each sum over a short axis: the planar hop's
kernels per 1 ms period went 424 -> 278 with the forms below (experiments.gpu_aot_compile, XLA's
H100 compile run without a GPU). They must compute the same values: reversals, sign flips, added
zeros and selects are exact, so those are compared with no tolerance; the written-out products
sum the same terms in index order, where a reduction may pair them otherwise, so those within a
few ulps. What the GPU launches is not checked here (CI has no CUDA compiler); the jaxprs are:
no scatter in the plant step and the loops' solution."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.physics import planar as PL
from skippy_jax.skippy import kinematics as K
from skippy_jax.skippy import planar as PS
from skippy_jax.skippy import plant as SP

EPS = np.finfo(np.float64).eps


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(20261225)


def _stack_perp(v):
    return jnp.stack([-v[..., 1], v[..., 0]], -1)


def test_vector_forms_equal_their_stacks(rng):
    """``_perp``, ``rotate``, ``_crm`` and ``_crf`` against their stack and
    concatenate forms on batched random inputs: bit for bit."""
    v, th = rng.normal(size=(7, 5, 2)), rng.normal(size=(7, 5))
    m, s = rng.normal(size=(7, 5, 3)), rng.normal(size=(7, 5, 3))
    c, sn = np.cos(th), np.sin(th)
    rot_old = jnp.stack([c * v[..., 0] - sn * v[..., 1], sn * v[..., 0] + c * v[..., 1]], -1)
    crm_old = jnp.concatenate([jnp.zeros_like(m[..., :1]),
                               m[..., :1] * _stack_perp(s[..., 1:]) - s[..., :1] * _stack_perp(m[..., 1:])], -1)
    crf_old = jnp.concatenate([PL._cross2(m[..., 1:], s[..., 1:])[..., None], m[..., :1] * _stack_perp(s[..., 1:])], -1)
    for new, old in ((PL._perp(v), _stack_perp(v)), (PL.rotate(th, v), rot_old),
                     (PL.rotate(th[0, 0], v[0, 0]), rot_old[0, 0]), (PL._crm(m, s), crm_old), (PL._crf(m, s), crf_old)):
        assert new.shape == old.shape
        np.testing.assert_array_equal(np.asarray(new), np.asarray(old))


def test_spatial_inertias_equal_their_concatenates(rng):
    """``physics.planar._inertias`` (pads and adds) against its concatenate form on random
    bodies: bit for bit (a sum of two squares is the same two terms either way)."""
    from types import SimpleNamespace

    nb = 6
    mx = SimpleNamespace(body_mass=jnp.asarray(rng.uniform(0.1, 2.0, nb + 1)),
                         body_inertia=jnp.asarray(rng.uniform(1e-3, 1e-1, (nb + 1, 3))))
    com = jnp.asarray(rng.normal(size=(nb, 2)))
    m, inn = mx.body_mass[1:], mx.body_inertia[1:, 1]
    pc = _stack_perp(com)
    top = jnp.concatenate([(inn + m * jnp.sum(com * com, -1))[:, None], (m[:, None] * pc)], -1)
    bot = jnp.concatenate([m[:, None, None] * pc[:, :, None], m[:, None, None] * jnp.eye(2)], -1)
    old = jnp.concatenate([top[:, None, :], bot], -2)
    np.testing.assert_array_equal(np.asarray(PL._inertias(mx, com, com.dtype)), np.asarray(old))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_small_products_equal_their_sums(rng, n):
    """``mv`` / ``mm`` written out (n <= ``WRITE_OUT_MAX``) against the sum over the contracted
    axis (what longer contractions still use): the same terms in index order, where XLA's reduction may pair
    them otherwise, so within 4 ulps of the terms' magnitude."""
    A, x, B = rng.normal(size=(4, 3, n)), rng.normal(size=(4, n)), rng.normal(size=(4, n, 5))
    scale_v = np.abs(A) @ np.abs(x)[..., None]
    np.testing.assert_allclose(np.asarray(PL.mv(A, x)), np.asarray(jnp.sum(A * x[..., None, :], -1)),
                               rtol=0, atol=4 * EPS * scale_v.max())
    scale_m = np.abs(A) @ np.abs(B)
    np.testing.assert_allclose(np.asarray(PL.mm(A, B)), np.asarray(jnp.sum(A[..., :, :, None] * B[..., None, :, :], -2)),
                               rtol=0, atol=4 * EPS * scale_m.max())
    assert PL.mv(A, x).shape == (4, 3) and PL.mm(A, B).shape == (4, 3, 5)


def test_set_entries_equals_at_set(rng):
    """``set_entries`` against ``.at[idx].set`` for 1-D and 2-D indices, single and under
    ``vmap`` (the controller's use), bit for bit, with no scatter in its program."""
    x, G = rng.normal(size=10), rng.normal(size=(10, 5))
    vals = rng.normal(size=(6, 3))

    def new(x, G, v):
        return (PL.set_entries(x, [(2, v[0]), (5, v[1]), (9, -v[2])]),
                PL.set_entries(G, [((2, 2), v[0]), ((8, 4), v[1]), ((0, 0), 1.0)]))

    def old(x, G, v):
        return (x.at[2].set(v[0]).at[5].set(v[1]).at[9].set(-v[2]),
                G.at[2, 2].set(v[0]).at[8, 4].set(v[1]).at[0, 0].set(1.0))

    for a, b in zip(new(jnp.asarray(x), jnp.asarray(G), jnp.asarray(vals[0])),
                    old(jnp.asarray(x), jnp.asarray(G), jnp.asarray(vals[0]))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    bx, bG = np.broadcast_to(x, (6, 10)), np.broadcast_to(G, (6, 10, 5))
    for a, b in zip(jax.vmap(new)(bx, bG, vals), jax.vmap(old)(jnp.asarray(bx), jnp.asarray(bG), jnp.asarray(vals))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert "scatter" not in str(jax.make_jaxpr(jax.vmap(new))(bx, bG, vals))


def test_plant_step_and_loop_solution_hold_no_scatter():
    """The planar plant step and the 4-bar loops' solution (the controller's, every period)
    trace to programs without a scatter: each was a bounds-check kernel on the GPU."""
    p = skippy_jax.load("models/skippy2d.toml")
    pl = SP.build_skippy_plant(p, step="planar")
    d = SP.skippy_init(pl, p, 0.048)
    assert "scatter" not in str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d))
    z = jnp.zeros(10)
    assert "scatter" not in str(jax.make_jaxpr(lambda q: K.hopper_gq(q, z, p.kine))(z.at[9].set(0.048)))


def test_packed_mass_matrix_only_where_asked(rng, monkeypatch):
    """``physics.mjx_planar.symmetric_barrier`` (BARRIERS "mass": the planar step's mass matrix
    materialised as its 45 distinct entries on a GPU, the fused 9x9 recomputed the Jacobians in
    each of its 81 entries' threads). Its values: an exactly symmetric matrix comes back bit for
    bit, any matrix as its lower triangle mirrored (the only entries the Cholesky factor reads;
    M's two triangles differ by one rounding of m Jc_i Jc_j against m Jc_j Jc_i). Where it is: one
    more ``optimization_barrier`` in the planar step's trace on a faked GPU with "mass" than
    without it, none on a CPU, where it returns its input (the GPU's speed is the bench's, not
    a test's: run24 measured it slower, so it is off by default)."""
    from skippy_jax.physics import mjx_planar as MP

    a = rng.normal(size=(9, 9))
    sym = a + a.T
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS | {"mass"})
    monkeypatch.setattr(MP, "target_platform", lambda: "cuda")
    np.testing.assert_array_equal(np.asarray(MP.symmetric_barrier("mass", jnp.asarray(sym))), sym)
    low = np.tril(a) + np.tril(a, -1).T
    np.testing.assert_array_equal(np.asarray(MP.symmetric_barrier("mass", jnp.asarray(a))), low)
    p = skippy_jax.load("models/skippy2d.toml")
    pl = SP.build_skippy_plant(p, step="planar")
    d = SP.skippy_init(pl, p, 0.048)
    trace = lambda: str(jax.make_jaxpr(lambda d: PS.planar_step(pl, p, d, 1.0))(d))  # noqa: E731
    gpu_mass = trace()
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS - {"mass"})
    gpu = trace()
    assert gpu.count("optimization_barrier") + 1 == gpu_mass.count("optimization_barrier")
    monkeypatch.setattr(MP, "BARRIERS", MP.BARRIERS | {"mass"})
    monkeypatch.setattr(MP, "target_platform", lambda: "cpu")
    cpu = trace()
    assert "optimization_barrier" not in cpu
    np.testing.assert_array_equal(np.asarray(MP.symmetric_barrier("mass", jnp.asarray(a))), a)
