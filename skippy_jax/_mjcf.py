"""Numbers into MJCF text: the shortest decimal that gives back the value at its own precision.

A float32 parameter (the default dtype of a model loaded without float64) read through
``float(np.float32(0.0002))`` prints as ``0.00019999999494757503``: the float32 value widened to
float64. :func:`num` instead goes through numpy's shortest repr of the value in its own dtype
(``str(np.float32(0.0002)) == "0.0002"``), so the MJCF carries the number the model file gave
(MuJoCo parses it to the float64 nearest that decimal, exactly what ``float()`` of the file's text
gives). Float64 values keep Python's shortest round-trip repr.
"""

from __future__ import annotations

import numpy as np


def num(x) -> float:
    """``x`` (a Python/numpy/JAX scalar) as a Python float whose repr is the shortest decimal that
    round-trips ``x`` in its own dtype (float16/32: via numpy's shortest repr; float64 as is)."""
    a = np.asarray(x)
    if a.ndim != 0:
        raise ValueError(f"num: expected a scalar, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.floating) and a.dtype.itemsize < 8:
        return float(str(a[()]))  # numpy's str of a float32 scalar is its shortest round-trip repr
    return float(a)


def xz(v) -> str:
    """``"x 0 z"`` for a 2-vector ``(x, z)`` (m), each element formatted by :func:`num` in its own
    dtype (a tuple of a Python float and a float32 is not promoted to float64 first)."""
    return f"{num(v[0])!r} 0 {num(v[1])!r}"
