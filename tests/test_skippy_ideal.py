"""Skippy's ideal plant (explicit constraints through hopper_gq, toe fixed).

Energy conservation of the passive robot (no motor force, hysteresis off) is the independent check
of the whole chain (H, C from MJX, G and g from hopper_gq, the spring's force as -dE/dL): any
inconsistency between g and G, or between the force and the energy, shows up as drift. Released
from the balanced configuration tilted by 0.05 rad with the nut held by no force, the robot folds
and topples over 0.3 s; RK4 at 0.2 ms keeps the relative drift far below the 1e-6 bound.
"""

import jax
import jax.numpy as jnp

import skippy_jax as sj
from skippy_jax.skippy import ideal as si
from skippy_jax._compat import mjx
from skippy_jax.skippy.info import apply_tree_params
from skippy_jax.skippy.model import balanced_q


def test_passive_energy_conservation():
    p = sj.load("models/skippy2d.toml")
    mx0 = si.build(p)

    def run(p):  # one compiled function: start state, rollout and energies (eager calls of the
        # kinematics would dispatch op by op)
        q = balanced_q(apply_tree_params(mx0, p), p.kine, jnp.asarray(0.048), 0.0, p.contact.radius)
        s0 = si.SkippyIdealState(y=jnp.stack([q[3] + 0.05, q[4], q[9]]), yd=jnp.zeros(3), t=jnp.zeros(()))

        def body(s, _):
            s = si.step(mx0, p, s, 0.0, hysteresis=False)
            return s, s
        sT, traj = jax.lax.scan(body, s0, None, length=1500)
        sub = jax.tree_util.tree_map(lambda x: x[::100], traj)  # energy at 15 instants
        return s0, sT, jax.vmap(lambda st: si.energy(mx0, p, st))(sub), si.energy(mx0, p, s0)

    s0, sT, E, E0 = jax.jit(run)(p)
    assert float(jnp.max(jnp.abs(sT.y - s0.y))) > 0.05  # it really moved
    assert float(jnp.max(jnp.abs(E - E0)) / jnp.abs(E0)) < 1e-6
