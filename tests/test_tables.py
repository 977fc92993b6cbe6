"""The thesis's tables reproduced from its body parameters (Tables 4.1, 5.1, 6.1-6.4).

The numbers come from the controller model (H, C from MJX, eqs. 6.13-6.28) evaluated on the model
files; the tables are the independent reference.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.dp import dynamics as dy
from skippy_jax.dp import model as mjcf

RADII = np.array([0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.20, 0.225, 0.25])
GV_TABLE = np.array([0.0218, 0.0177, 0.0135, 0.0094, 0.0053, 0.0011, -0.0196, -0.0247, -0.0299])
TC_TABLE = np.array([0.1899, 0.1965, 0.2040, 0.2123, 0.2216, 0.2324, 0.3277, 0.3777, 0.4609])


@pytest.fixture(scope="module")
def table62():
    p = sj.load("models/rolling_dp.toml")
    tree = mjcf.build_tree(p)

    @jax.jit
    @jax.vmap
    def info(r):  # one vmapped call over the nine radii
        return dy.dp_info(tree, p.set("contact.radius", r), contact="rolling")

    return info(jnp.asarray(RADII))


def test_table_6_2_velocity_gain(table62):
    """Gv = -D/(m H_R11) (6.28) at q = 0 vs Table 6.2.

    Eight of nine entries round to the table's 4 decimals. At r = 0.04 we get 0.013565 against the
    table's 0.0135: our Gv is exactly linear in r (0.0218444 - 0.206988 r), which the table's own
    fit (-0.207 r + 0.0218) also gives as 0.01352..0.01357, so the table entry is off by its last
    digit. Tolerance: half a unit of the 4th decimal plus 2e-5 m for that entry.
    """
    gv = np.asarray(table62.Gv_upright)
    err = np.abs(gv - GV_TABLE)
    assert np.all(err <= 0.5e-4 + 2e-5), (gv, err)
    assert np.sum(np.round(gv, 4) == GV_TABLE) >= 8


def test_table_6_2_toppling_time_constant(table62):
    """Tc^2 = H_R11 / (m g h) at q = 0 vs Table 6.2.

    Four of nine round to the table's digits; the other five (r = 0.04, 0.06, 0.10, 0.225, 0.25:
    0.20391, 0.21220, 0.23234, 0.37763, 0.46077) are 1e-5..1.3e-4 s below it. No single g
    (9.80..9.81) or contact-point convention removes all of them at once (the required correction is
    not monotonic in r), so we take them as the thesis's own rounding/numerics. Tolerance: 0.5e-4
    (rounding) + 1.3e-4 s, i.e. < 0.05 % of Tc.
    """
    tc = np.asarray(table62.Tc_upright)
    err = np.abs(tc - TC_TABLE)
    assert np.all(err <= 0.5e-4 + 1.3e-4), (tc, err)
    assert np.sum(np.abs(np.round(tc, 4) - TC_TABLE) < 1e-9) >= 4


def test_gv_zero_crossing_and_slope(table62):
    """Sec. 6.1.5 / eq. 6.29: Gv = -0.207 r + 0.0218, zero at r = 0.1055 m.

    Linear fit over r = 0..0.10 (the six radii of Fig. 6.4); the model's Gv is linear in r to
    machine precision, so the tolerances are the issue's (+-0.003 slope, +-0.001 m crossing).
    """
    gv = np.asarray(table62.Gv_upright)[:6]
    slope, icpt = np.polyfit(RADII[:6], gv, 1)
    assert abs(slope - (-0.207)) < 0.003
    assert abs(icpt - 0.0218) < 0.0001
    assert abs(-icpt / slope - 0.1055) < 0.001


def test_idp_tc_star():
    """Ch.5 machine (Table 5.1 tuned) upright: Tc* = 0.182 s (Sec. 5.3), +-0.001 s."""
    p = sj.load("models/idp.toml")
    i = dy.dp_info(mjcf.build_tree(p), p)
    assert abs(float(i.Tc_upright) - 0.182) < 0.001
    assert abs(float(i.Tc) - 0.182) < 0.001  # at the balanced lean (c1x = -0.009 m)


@pytest.fixture(scope="module")
def table64():
    p = sj.load("models/rolling_dp_hw.toml")
    tree = mjcf.build_tree(p)
    alphas = jnp.array([-np.pi / 4, -np.pi / 8, 0.0, np.pi / 8, np.pi / 4])
    f = jax.jit(jax.vmap(lambda a: dy.dp_info(tree, p.set("contact.slope", a), contact="slope")))
    return f(alphas)


def test_table_6_3_tc_upright(table64):
    """Table 6.3 robot upright on flat ground: Tc* = 0.192 s (Sec. 6.1.6), to the stated digits."""
    assert abs(float(table64.Tc[2]) - 0.192) < 0.0005


def test_table_6_4_balanced_lean(table64):
    """Balanced lean q1 with q2 = 0 on slopes (Table 6.4), to the table's 4 decimals.

    The table's headers for pi/4 and pi/8 on the positive side appear swapped: its values read
    (-pi/4, -pi/8, 0, pi/4, pi/8) -> (0.0842, 0.0456, 0, -0.0456, -0.0842), while the physics is odd
    in alpha, giving q1(pi/8) = -0.0456 and q1(pi/4) = -0.0842. We compare with the swap applied.
    """
    q1 = np.asarray(table64.lean_q1)
    expected = np.array([0.0842, 0.0456, 0.0, -0.0456, -0.0842])  # alpha = -pi/4 .. pi/4
    assert np.all(np.abs(q1 - expected) <= 0.5e-4), q1


def test_table_6_4_tc_on_slopes(table64):
    """Tc at the balanced lean (Table 6.4): 0.187 s at |alpha| = pi/4, 0.191 s at pi/8.

    The physics is symmetric in alpha (the robot of Table 6.3 is mirror-symmetric), so Tc is even
    in alpha; the table's last column (0.197 s) breaks that symmetry and we do not reproduce it.
    Tolerance: the table's 3 decimals.
    """
    tc = np.asarray(table64.Tc)
    assert np.allclose(tc, tc[::-1], rtol=1e-12)
    assert abs(tc[0] - 0.187) <= 0.5e-3 and abs(tc[1] - 0.191) <= 0.5e-3


def test_rwp_table_4_1():
    """The RWP file reproduces Table 4.1's tuned Tc = 0.182 s, G_omega = -0.071, mc = 0.55 kg m.

    The body parameters were chosen by eqs. 4.24-4.26 to give exactly these; the check recomputes
    them from MJX's H (4.24: G_omega = -H12/H11, Tc^2 = H11/(m c g)), so 1e-6 relative covers the
    9-digit values written in the file.
    """
    p = sj.load("models/rwp.toml")
    c = dy.rwp_constants(mjcf.build_tree(p), p)
    assert float(c.Tc) == pytest.approx(0.182, rel=1e-6)
    assert float(c.G_omega) == pytest.approx(-0.071, rel=1e-6)
    assert float(c.mcg / p.sim.gravity) == pytest.approx(0.55, rel=1e-6)
    assert float(c.Y1) == pytest.approx(-1.0 / (0.182**2 * -0.071), rel=1e-6)  # eq. 4.29
