"""H and C of the controller's tree model from MJX vs Pinocchio built independently here.

Pinocchio's model is assembled by hand from the same thesis parameters (not parsed from our
MJCF): joint 0 (slide x), q_r (slide along the slope), q1 and q2 (hinges about -y, so positive is
counter-clockwise in the x-z plane as in the thesis). float64 throughout; both libraries compute
H by the composite-rigid-body algorithm and C by RNEA, so agreement is to round-off: 1e-9
relative (Frobenius norm).
"""

import jax
import numpy as np
import pinocchio as pin
import pytest

import skippy_jax as sj
from skippy_jax.dp import dynamics as dy
from skippy_jax.dp import model as mjcf


def pin_tree(p):
    g = mjcf.dp_geometry(p)
    f = lambda x: float(np.asarray(x))  # noqa: E731
    r, a = f(g.r), f(g.alpha)
    model = pin.Model()
    model.gravity.linear = np.array([0, 0, -f(p.sim.gravity)])
    j0 = model.addJoint(0, pin.JointModelPX(), pin.SE3(np.eye(3), np.array([-r * np.sin(a), 0, r * np.cos(a)])), "q0")
    jr = model.addJoint(j0, pin.JointModelPrismaticUnaligned(np.array([np.cos(a), 0.0, np.sin(a)])), pin.SE3.Identity(), "qr")
    j1 = model.addJoint(jr, pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0])), pin.SE3.Identity(), "q1")
    model.appendBodyToJoint(j1, pin.Inertia(f(g.m1), np.array([f(g.c1x), 0, f(g.c1y)]), np.eye(3) * f(g.I1)), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0])),
                        pin.SE3(np.eye(3), np.array([0, 0, f(g.L1)])), "q2")
    model.appendBodyToJoint(j2, pin.Inertia(f(g.m2), np.array([f(g.c2x), 0, f(g.c2y)]), np.eye(3) * f(g.I2)), pin.SE3.Identity())
    return model


CASES = [("idp", {}), ("rolling_dp", {}), ("rolling_dp", {"contact.slope": 0.3, "contact.radius": 0.05}),
         ("wheel", {})]


@pytest.mark.parametrize("name,over", CASES)
def test_H_C_against_pinocchio(name, over):
    p = sj.load(f"models/{name}.toml", **over)
    tree = mjcf.build_tree(p)
    mx = mjcf.apply_params(tree, p)
    HC = jax.jit(lambda q, qd: dy.tree_H_C(mx, q, qd)[:2])
    model = pin_tree(p)
    data = model.createData()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-1, 1, 4)
        v = rng.uniform(-2, 2, 4)
        H, C = map(np.asarray, HC(q, v))
        H = H.copy()
        H[0, 0] -= mjcf.ARM0  # MJX's armature on the fictitious joint 0 (see mjcf.ARM0)
        Hp = pin.crba(model, data, q)
        Hp = np.triu(Hp) + np.triu(Hp, 1).T
        Cp = pin.rnea(model, data, q, v, np.zeros(4))
        assert np.linalg.norm(H - Hp) <= 1e-9 * np.linalg.norm(Hp)
        assert np.linalg.norm(C - Cp) <= 1e-9 * np.linalg.norm(Cp)
