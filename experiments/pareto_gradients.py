"""The rigid front's two objectives' derivatives at the shipped design (jax.jacfwd), each times its
variable's bounded range: where hop height and |Gv| agree and where they trade.

    python -m experiments.pareto_gradients
"""
import time, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import skippy_jax
from skippy_jax.optimise import hop as OH, core
p = skippy_jax.load("models/skippy2d.toml")
vars_ = OH.make_variables(p, [OH.profile_key(p)] + list(OH.HEIGHT_KEYS), OH.height_bounds(p))
ph = OH.build_hop_height(p, vars_, {}, {"weights": {"vx": 0, "L": 0, "cx": 0, "capture": 0}})
pb = OH.build_balance_margin(p, ph.variables, {}, {})
x0 = jnp.asarray([v.init for v in ph.variables])
def f(x):
    e1, e2 = ph.evaluate(x), pb.evaluate(x)
    return jnp.stack([e1.metrics["hop_height"], e2.metrics["balance_margin"], e1.objective, e1.metrics["v_takeoff"],
                      e1.constraints["max_current"]])
t = time.time()
J, y = jax.jit(jax.jacfwd(lambda x: (lambda o: (o, o))(f(x)), has_aux=True))(x0)
print("s", time.time() - t)
J = np.asarray(J)
print("values apex, |Gv|, J, v, I:", np.asarray(y))
for i, v in enumerate(ph.variables):
    rng = v.hi - v.lo
    print(f"{v.key:22s} init {v.init:10.4g} [{v.lo:.4g},{v.hi:.4g}]  d apex/d(range) {J[0,i]*rng:+.4e}  d|Gv|/d(range) {J[1,i]*rng:+.4e}  dI {J[4,i]*rng:+.3e}")
