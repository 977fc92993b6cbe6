"""Products of small matrices as broadcast multiplies and sums (no ``dot`` in the HLO).

Under ``vmap`` a product of two 10x10 matrices becomes a batched ``dot_general``, which XLA on a
GPU gives to a GEMM kernel of its own (cuBLAS or a Triton GEMM fusion): at the hop's batch each
such kernel took ~85 us for a few hundred FLOPs per element, a quarter of the whole hop's GPU time
(README "GPU benchmarks": the hop's profile). Written as a multiply and a sum over the shared
axis, the same product is elementwise over the batch and fuses with its neighbours. Same
mathematics; the sums run in another order, so results differ from ``@`` by round-off only.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["mm", "mv", "tmv"]


def mm(a, b):
    """a @ b for a (..., n, k), b (..., k, m)."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def mv(a, x):
    """a @ x for a (..., n, k), x (..., k)."""
    return jnp.sum(a * x[..., None, :], axis=-1)


def tmv(a, x):
    """a.T @ x for a (..., k, n), x (..., k)."""
    return jnp.sum(a * x[..., :, None], axis=-2)
