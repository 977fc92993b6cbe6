"""Figures of the physics modules (the physics modules themselves draw nothing).

* :func:`plot_force_compression`: the leaf springs' force-compression loops, thesis Fig. 7.9.

The closed-loop figures live beside their runs (:mod:`skippy_jax.app.dp_run`,
:mod:`skippy_jax.app.skippy_run`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.physics.springs import LeafSpring, ankle_spring, arc_length, elastic_force, force, main_spring


def plot_force_compression(
    path,
    springs: Mapping[str, LeafSpring] | Sequence[LeafSpring] | None = None,
    *,
    compression: tuple[float, float] | Mapping[str, tuple[float, float]] | None = None,
    n: int = 400,
) -> str:
    """Force-compression figure in the style of thesis Fig. 7.9, saved as PNG; returns the path.

    One column per spring (default: Ankle and Main, as Fig. 7.9 (a) and (b)). Top: total force
    (N) against compression (mm, bottom axis; % of L_R, top axis): the elastic curve and the
    hysteresis loop of a slow compression/extension cycle (|v| >> v_eps), with the F25 point.
    Bottom: loop force minus elastic force (N), which makes the F_H % band visible.
    ``compression``: the cycle's (min, max) compression as fractions of L_R, one pair for all or a
    mapping label -> pair; default (0, 0.35), and (-0.05, 0.35) for the default Main spring, which
    the thesis tests a little into tension (the Ankle spring works in compression only). Uses the
    Agg canvas only: no pyplot, no global matplotlib state.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if springs is None:
        springs = {"Ankle spring": ankle_spring(), "Main spring": main_spring()}
        if compression is None:
            compression = {"Main spring": (-0.05, 0.35)}
    if not isinstance(springs, Mapping):
        springs = {f"spring {i + 1}": s for i, s in enumerate(springs)}

    fig = Figure(figsize=(5.2 * len(springs), 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(springs), squeeze=False, sharex="col", height_ratios=(3, 1.3))
    f_el = jax.jit(elastic_force)
    f = jax.jit(force)
    for j, (label, s) in enumerate(springs.items()):
        L_R = float(s.L_R)
        S = float(arc_length(s))
        if isinstance(compression, Mapping) or compression is None:
            c_lo, c_hi = (compression or {}).get(label, (0.0, 0.35))
        else:
            c_lo, c_hi = compression
        if not (1.0 - S / L_R) < c_lo < c_hi < 1.0:
            raise ValueError(
                f"compression = ({c_lo}, {c_hi}) of L_R for {label!r} is out of range: must satisfy "
                f"{1.0 - S / L_R:.4f} (straight) < min < max < 1"
            )
        # One cycle L(t) = L_mid + A cos(2 pi t), t in [0, 1] s, from c_lo to c_hi and back.
        t = np.linspace(0.0, 1.0, 2 * n + 1)
        L_mid = L_R * (1.0 - 0.5 * (c_lo + c_hi))
        A = 0.5 * L_R * (c_hi - c_lo)
        L = L_mid + A * np.cos(2 * np.pi * t)
        v = -2 * np.pi * A * np.sin(2 * np.pi * t)
        F = np.asarray(f(s, jnp.asarray(L), jnp.asarray(v)))
        Fe = np.asarray(f_el(s, jnp.asarray(L)))
        cm = L_R - L  # compression, m
        comp = slice(0, n + 1)  # t in [0, 0.5]: v <= 0, compressing
        ext = slice(n, 2 * n + 1)  # t in [0.5, 1]: extending
        ax, axh = axes[0, j], axes[1, j]
        cc = np.linspace(c_lo, c_hi, n)
        ax.plot(1e3 * L_R * cc, np.asarray(f_el(s, jnp.asarray(L_R * (1 - cc)))), "k--", lw=1,
                label="elastic (F_H = 0)")
        ax.plot(1e3 * cm[comp], F[comp], "C3", lw=1.5, label="compressing (v < 0)")
        ax.plot(1e3 * cm[ext], F[ext], "C0", lw=1.5, label="extending (v > 0)")
        F25 = s.n_parallel * float(s.F25)
        ax.plot([1e3 * 0.25 * L_R], [F25], "ko", ms=5,
                label=f"F25 x {s.n_parallel} = {F25:.0f} N")
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.axvline(0.0, color="0.7", lw=0.8)
        letter = "(" + chr(ord("a") + j) + ") " if len(springs) > 1 else ""
        ax.set_title(
            f"{letter}{label}: {s.n_parallel} in parallel\n"
            f"L_R = {1e3 * L_R:.0f} mm, theta = {float(s.theta):.3f} rad, F_H = {float(s.F_H):.2f} %",
            fontsize=9,
        )
        ax.set_ylabel("force (N)")
        ax.legend(fontsize=8, loc="upper left")
        ax.grid(alpha=0.3)
        sec = ax.secondary_xaxis(
            "top", functions=(lambda mm, L_R=L_R: mm / (10 * L_R), lambda p, L_R=L_R: p * 10 * L_R)
        )
        sec.set_xlabel("compression (% of L_R)")
        axh.plot(1e3 * cm[comp], (F - Fe)[comp], "C3", lw=1.5)
        axh.plot(1e3 * cm[ext], (F - Fe)[ext], "C0", lw=1.5)
        axh.axhline(0.0, color="0.7", lw=0.8)
        axh.set_xlabel("compression (mm)")
        axh.set_ylabel("F - F_el (N)")
        axh.grid(alpha=0.3)
    path = str(path)
    fig.savefig(path, dpi=120)
    return path
