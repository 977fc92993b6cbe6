"""The shipped hop in float32 or float64 (README "Float32 Skippy"): python -m experiments.float32_hop 32|64.

Prints the metrics and writes /tmp/f32hop_<32|64>.npz (CoM, q10, t) for the comparison."""
import sys, time, numpy as np, jax
x64 = sys.argv[1] == "64"
jax.config.update("jax_enable_x64", x64)
import jax.numpy as jnp
import skippy_jax
from skippy_jax.app import skippy_run as K
from skippy_jax.skippy import hop as H, control as SC
p = skippy_jax.load("models/skippy2d.toml")
plant, tree = K._models(p)
cfg = H.HopConfig.from_params(p, balance=SC.BalanceConfig.from_params(p, imu_latency=0.005, observer_delay=0.3))
q_ref = float(np.asarray(p.hop.q10_ref))
t0 = time.time()
tr, m = jax.jit(lambda p, prof: H.hop_rollout(plant, tree.obj, p, prof, q_ref=q_ref, config=cfg))(p, jnp.asarray(K.default_profile(p)))
m = jax.tree_util.tree_map(np.asarray, m)
print("x64" if x64 else "f32", f"{time.time()-t0:.0f}s", {k: float(getattr(m, k)) for k in ("v_takeoff", "apex_measured", "t_touchdown", "final_cx", "final_q10", "max_residual", "max_toe_after_landing")}, "rebalanced", bool(m.rebalanced), "fell", bool(m.fell))
np.savez(f"/tmp/f32hop_{sys.argv[1]}.npz", com=np.asarray(tr.com), q10=np.asarray(tr.q10), t=np.asarray(tr.t))
