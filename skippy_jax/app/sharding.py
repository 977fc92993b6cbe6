"""The batch axis of a vmapped call sharded over the local devices (``jax.sharding``).

Sweeps (``skippy simulate --sweep``), the robustness Monte Carlo (app/robustness.py) and the
optimiser's starts (optimise/run.py, when the starts divide by the device count) put their batch
on a 1-D mesh of every local device; XLA's SPMD partitioner then runs each device's share of the one jitted,
vmapped program. A batch that does not divide by the device count is padded with copies of its
first element, and the results are cut back to the batch. With one device nothing changes.

Over several hosts, start the same command on every host after ``jax.distributed.initialize()``
(JAX's multi-controller runtime; e.g. ``JAX_COORDINATOR_ADDRESS=host0:1234 JAX_NUM_PROCESSES=N
JAX_PROCESS_ID=i python -m skippy_jax.app.cli ...``, see JAX's "Multi-host and multi-process"
guide): the mesh here is ``jax.local_devices()`` only, so each host runs its own batch; a global
mesh over ``jax.devices()`` is not built (not measured: only single-host machines were lent).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def shard_batch(x):
    """(x padded to a multiple of the local device count and sharded along axis 0, B): ``x`` an
    array (B, ...) or a pytree of them with one leading batch size."""
    leaves = jax.tree_util.tree_leaves(x)
    B = int(leaves[0].shape[0])
    n = jax.local_device_count()
    if n == 1:
        return x, B
    pad = (-B) % n
    if pad:
        x = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]), x)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    sh = NamedSharding(Mesh(np.array(jax.local_devices()), ("batch",)), PartitionSpec("batch"))
    return jax.device_put(x, sh), B


def unpad(tree, B: int):
    """Every leaf's first B rows (the padding of :func:`shard_batch` removed)."""
    return jax.tree_util.tree_map(lambda a: a[:B] if getattr(a, "ndim", 0) else a, tree)
