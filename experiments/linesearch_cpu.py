"""The 1200-step planar push (and, with a second argument, its forward-mode gradient) on this
machine with physics.mjx_planar.LINESEARCH = reduce | unrolled | auto, one process each:
``python -m experiments.linesearch_cpu reduce g`` (README "The line search without a reduction per
point": 84 -> 91 ms and 465 -> 673 ms on the 2-core CPU, reduce -> unrolled)."""
import sys, time, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from skippy_jax.physics import mjx_planar as MP
MP.LINESEARCH = sys.argv[1]  # read at trace time
import skippy_jax as sj
from skippy_jax.skippy import control as SC, hop as H, plant as SP
p = sj.load("models/skippy2d.toml")
p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
plant = SP.build_skippy_plant(p, step="planar")
d0 = SC.reference_state(plant, p, SC.REFERENCE_Q10).d
x = jnp.asarray(H.DEFAULT_PROFILE)
vz = lambda x: H.push_rollout(plant, p, x, d0, H.DEFAULT_T_PUSH, 0.0).vcom[1]
t=time.perf_counter(); c = jax.jit(vz).lower(x).compile(); tc=time.perf_counter()-t
v = c(x).block_until_ready(); rs=[]
for _ in range(5):
    t=time.perf_counter(); c(x).block_until_ready(); rs.append(time.perf_counter()-t)
print(sys.argv[1], f"push compile {tc:.1f}s run {min(rs)*1e3:.1f} ms v {float(v)!r}")
if len(sys.argv) > 2:
    g = jax.jit(jax.jacfwd(vz)); t=time.perf_counter(); c = g.lower(x).compile(); tc=time.perf_counter()-t
    c(x).block_until_ready(); rs=[]
    for _ in range(3):
        t=time.perf_counter(); c(x).block_until_ready(); rs.append(time.perf_counter()-t)
    print(sys.argv[1], f"jacfwd compile {tc:.1f}s run {min(rs)*1e3:.1f} ms")
