"""Closed-loop rollouts: the balance controller at 1 kHz on either plant at 5 kHz (torque mode).

``closed_loop`` is one ``lax.scan`` over control periods; each period evaluates the controller on
the observed state and holds its torque over ``control_dt / dt`` plant steps. The controller input
u (4.19, leaning in anticipation) and the theoretical response q_t (4.21) are computed from the
whole command in advance, as in the thesis. Divergence is reported per rollout (``balanced``),
never as a silent NaN metric.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skippy_jax.dp import dynamics as dyn
from skippy_jax.signals import filters
from skippy_jax.dp.control import control_law
from skippy_jax.dp.model import DPModel, apply_params
from skippy_jax.params import Params
from skippy_jax.dp.plants import Plant


class Trajectory(NamedTuple):
    t: jax.Array  # (N,) s, control instants
    y: jax.Array  # (N, 2) rad, [q1, q2] at each control instant (before the update)
    yd: jax.Array  # (N, 2) rad/s
    tau: jax.Array  # (N,) N m
    qc: jax.Array  # (N,) rad, command
    u: jax.Array  # (N,) rad, controller input (4.19)
    qt: jax.Array  # (N,) rad, theoretical response (4.21)
    cx: jax.Array  # (N,) m, CoM x
    D: jax.Array  # (N,) D of eq. 6.23
    lean: jax.Array  # (N,) rad, CoM angle about the contact point (fall indicator)


class Metrics(NamedTuple):
    rms_error: jax.Array  # rad, actuated joint vs q_t
    max_error: jax.Array  # rad
    max_abs_torque: jax.Array  # N m
    max_abs_q1: jax.Array  # rad
    balanced: jax.Array  # bool: never fell (CoM within 1 rad of upright about the contact), finite


def tc_star(tree: DPModel, ctrl_params: Params, contact: str):
    """Tc* (s): ``control.Tc_star`` if set (> 0), else Tc of the controller model at its balanced
    reference (q2 = 0, Sec. 5.2). Differentiable in the design parameters."""
    info = dyn.dp_info(tree, ctrl_params, contact=contact)
    given = ctrl_params.control.Tc_star
    return jnp.where(given > 0, given, info.Tc)


def closed_loop(plant: Plant, tree: DPModel, p: Params, ctrl_params: Params, contact: str, qc, dqc, ddqc,
                y0=None, *, substeps: int = 5, control_dt: float = 1e-3) -> Trajectory:
    """Torque-mode closed loop. qc, dqc, ddqc: (N,) command at the control rate (rad, rad/s, rad/s^2)."""
    Ts = tc_star(tree, ctrl_params, contact)
    lam23 = jnp.where(ctrl_params.control.lambda23 < 0, ctrl_params.control.lambda23, -1.0 / Ts)
    a1, a2 = filters.feedforward_gains(lam23, lam23)
    u = filters.leaning_input(qc, control_dt, Ts, a1, a2, dqc=dqc, ddqc=ddqc)
    qt = filters.theoretical_response(qc, control_dt, ctrl_params.control.lambda4)
    mxc = apply_params(tree, ctrl_params)
    if y0 is None:
        lean = dyn.dp_balanced_lean(tree, p, qc[0])
        y0 = jnp.stack([lean, qc[0]])
    s0 = plant.init(p, y0[0], y0[1])

    def period(s, uk):
        y, yd = plant.observe(plant.model, s)
        out = control_law(tree, ctrl_params, y, yd, uk, Ts, contact=contact, mx=mxc, lam23=lam23)
        tau = jnp.where(jnp.isfinite(out.tau), out.tau, 0.0)

        def sub(s, _):
            return plant.step(plant.model, p, s, tau), None

        s, _ = jax.lax.scan(sub, s, None, length=substeps)
        return s, (y, yd, tau, out.cx, out.D, out.lean)

    _, (y, yd, tau, cx, D, lean) = jax.lax.scan(jax.checkpoint(period), s0, u)
    t = jnp.arange(qc.shape[0]) * control_dt
    return Trajectory(t=t, y=y, yd=yd, tau=tau, qc=qc, u=u, qt=qt, cx=cx, D=D, lean=lean)


def metrics(tr: Trajectory, fall_angle: float = 1.0) -> Metrics:
    e = tr.y[:, 1] - tr.qt
    finite = jnp.all(jnp.isfinite(tr.y)) & jnp.all(jnp.isfinite(tr.tau))
    e = jnp.where(jnp.isfinite(e), e, 0.0)
    max_q1 = jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.y[:, 0]), tr.y[:, 0], jnp.inf)))
    max_lean = jnp.max(jnp.abs(jnp.where(jnp.isfinite(tr.lean), tr.lean, jnp.inf)))
    return Metrics(rms_error=jnp.sqrt(jnp.mean(e**2)), max_error=jnp.max(jnp.abs(e)),
                   max_abs_torque=jnp.max(jnp.abs(tr.tau)), max_abs_q1=max_q1,
                   balanced=finite & (max_lean < fall_angle))


def metrics_dict(m: Metrics) -> dict:
    out = {}
    for k, v in m._asdict().items():
        a = np.asarray(v)
        out[k] = a.tolist() if a.ndim else a.item()
    return out
