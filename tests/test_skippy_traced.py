"""Skippy's controller follows the traced design (skippy/control.py, skippy/info.py).

The controller's tree (``build_controller_tree``) is a structure only: ``control_law``,
``balance_controller``, ``balance_rollout`` and ``hop_rollout`` take its H, C, mass and CoM from the
traced parameters (``apply_tree_params``), as the DP family does with ``dp.model.apply_params``.

What each test compares against:

* the MJX fields of a tree rebuilt by MuJoCo's compiler from an edited model file (a copy of
  models/skippy2d.toml written to tmp_path) against the nominal tree with the changed value
  applied: every field the MJCF's numbers reach is set, and the only others that differ are the
  derived ones the smooth stages do not read (named in ``apply_tree_params``'s docstring);
* the law's outputs (qdd, force, L, c_x, m, D, Tc) and the whole 1 kHz controller step (the
  observer and the integrator included) of the nominal tree given the changed design, against
  the same law run on the rebuilt tree's own compiled numbers (``mx=`` the rebuilt model, no
  ``apply_tree_params``), for a mass (``dyn.torso_m``), a length (``kine.p2x``) and the toe radius
  (``contact.radius``), which move body positions;
* the derivative (forward mode) of a balance metric wrt ``dyn.torso_m`` through the controller and
  the MJX plant against central finite differences.

Numerics: float64 (conftest). Each comparison jits one function (the parameters and the MJX
models are arguments), so the three design changes share its compilation.
"""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import skippy_jax
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import plant as SP
from skippy_jax.skippy.info import apply_tree_params

MODEL = "models/skippy2d.toml"
# (dotted key, new value, the TOML line's key in its section): a mass, a length, the toe radius
CHANGES = [("dyn.torso_m", 4.5), ("kine.p2x", 0.525), ("contact.radius", 0.02)]
# measured states (q4 rad, q10 m, q4' rad/s, q10' m/s, q5 rad, q5' rad/s, u m): valid loop
# configurations leaning 0.2-0.3 rad less than the balance (q4 = -0.566 rad), so c_x and L are not 0
STATES = np.array([
    [-0.30, 0.048, 0.0, 0.0, 0.19, 0.0, 0.048],
    [-0.26, 0.040, 0.3, -0.05, 0.15, 0.4, 0.048],
    [-0.35, 0.060, -0.5, 0.08, 0.22, -0.6, 0.052],
])
LAW_FIELDS = ("qdd", "force", "L", "cx", "m", "D", "Tc")


def edited_model(tmp_path, key, value):
    """A copy of models/skippy2d.toml with ``key = value`` written into its section's line."""
    sec, name = key.split(".")
    text = open(MODEL).read()
    pat = re.compile(rf"(\[{sec}\][^\[]*?^{name}\s*=\s*)([-+0-9.eE]+)", re.S | re.M)
    new, n = pat.subn(lambda mt: mt.group(1) + repr(float(value)), text)
    assert n == 1, f"{key} not found once in {MODEL}"
    path = tmp_path / "skippy2d_edited.toml"
    path.write_text(new)
    return skippy_jax.load(str(path))


@pytest.fixture(scope="module")
def p():
    return skippy_jax.load(MODEL)


@pytest.fixture(scope="module")
def tree(p):
    return SC.build_controller_tree(p)


@jax.jit
def _law_traced(tree, p):
    """The law of design ``p`` on the tree ``tree`` (values applied from ``p``: the default path)."""
    pc = SC.controller_params(p)
    return jax.vmap(lambda s: SC.control_law(tree, pc, s[:2], s[2:4], s[4], s[6], q5d=s[5]))(
        jnp.asarray(STATES))


@jax.jit
def _law_compiled(tree, p):
    """The law on ``tree``'s own compiled numbers (``mx=tree``: no apply_tree_params)."""
    pc = SC.controller_params(p)
    return jax.vmap(lambda s: SC.control_law(tree, pc, s[:2], s[2:4], s[4], s[6], q5d=s[5], mx=tree))(
        jnp.asarray(STATES))


def _field_diff(a, b, prefix=""):
    """Names of the mjx.Model fields whose values differ between a and b (nested dataclasses,
    ``opt``, ``stat`` and the jax implementation's ``_impl``, with their prefix)."""
    out = []
    for fl in dataclasses.fields(a):
        x, y = getattr(a, fl.name), getattr(b, fl.name)
        if dataclasses.is_dataclass(x):
            out += _field_diff(x, y, f"{prefix}{fl.name}.")
        elif _differs(x, y):
            out.append(f"{prefix}{fl.name}")
    return out


def _differs(x, y) -> bool:
    try:
        xa, ya = np.asarray(x), np.asarray(y)
    except Exception:  # noqa: BLE001 - non-array fields: compared as objects
        return bool(x != y)
    if xa.shape != ya.shape:
        return True
    if xa.dtype == object:
        return not all(np.all(np.asarray(u) == np.asarray(v)) for u, v in zip(xa.ravel(), ya.ravel()))
    return not np.array_equal(xa, ya)


@pytest.mark.parametrize("key,value", CHANGES)
def test_applied_tree_equals_rebuilt_tree_field_by_field(p, tree, tmp_path, key, value):
    """Every MJX field of the nominal tree with the changed value applied (apply_tree_params)
    equals the tree MuJoCo compiles from the edited file, bit for bit or to 1e-15 (the a3
    rotation's quaternion: MuJoCo normalises cos/sin itself), except the derived fields named in
    apply_tree_params's docstring as unread by the smooth stages; a field this list does not
    know (a new design number in skippy_tree_xml) fails the test."""
    p2 = edited_model(tmp_path, key, value)
    rebuilt = SC.build_controller_tree(p2)
    applied = apply_tree_params(tree, SC.controller_params(p.set(key, value)))
    set_fields = {"body_pos", "body_quat", "body_ipos", "body_mass", "body_inertia", "site_pos",
                  "opt.gravity", "opt.timestep"}
    unread = {"body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0",  # derived
              "stat.meaninertia", "stat.meanmass", "stat.meansize", "stat.center",  # statistics
              "geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb",  # visual geoms
              "_impl.geom_rbound_hfield"}
    for f in set_fields:
        obj_a, obj_b = (applied.opt, rebuilt.opt) if f.startswith("opt.") else (applied, rebuilt)
        a, b = np.asarray(getattr(obj_a, f.split(".")[-1])), np.asarray(getattr(obj_b, f.split(".")[-1]))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15, err_msg=f)
    changed = set(_field_diff(applied, rebuilt)) - set_fields
    assert changed <= unread, sorted(changed - unread)
    # the change is real: the nominal tree's numbers differ from the rebuilt one's
    assert set(_field_diff(tree, rebuilt)) & set_fields


@pytest.mark.parametrize("key,value", CHANGES)
def test_law_of_traced_design_equals_law_of_rebuilt_model(p, tree, tmp_path, key, value):
    """control_law on the NOMINAL tree given the changed design (p.set) against control_law on
    the tree MuJoCo compiles from the edited file, run on that model's own numbers (mx = the
    rebuilt model: nothing of apply_tree_params in the reference), at three measured states.
    Tolerance 1e-10 relative: both are float64 evaluations of the same formulas; the models'
    numbers agree to 1e-16 (the test above), and the solve of 4.22 and the gains of 4.17-4.18
    amplify that by the conditioning of H_R and D (seen: 0, bit for bit; the margin is for other
    XLA fusions). For the mass and the length
    the nominal tree's own numbers (the old, frozen behaviour) miss by 1e-4 or more, which this
    tolerance catches. The toe radius moves only the foot's frame up the q2 slide (a vertical
    translation of the whole tree, on which H and C do not depend; the radius acts through
    hopper_gq and H_R's m rtoe, which took the traced value before too): there the frozen tree
    agrees, and the test checks that applying the radius changes nothing else."""
    p2 = edited_model(tmp_path, key, value)
    ref = _law_compiled(SC.build_controller_tree(p2), p2)
    got = _law_traced(tree, p.set(key, value))
    frozen = _law_compiled(tree, p.set(key, value))  # the nominal numbers with the new kinematics
    assert np.all(np.asarray(got.valid)) and np.all(np.asarray(ref.valid))
    worst_frozen = 0.0
    for f in LAW_FIELDS:
        r, g, z = (np.asarray(getattr(o, f)) for o in (ref, got, frozen))
        scale = np.max(np.abs(r))
        np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-10 * scale, err_msg=f)
        worst_frozen = max(worst_frozen, float(np.max(np.abs(z - r)) / scale))
    if key != "contact.radius":
        assert worst_frozen > 1e-4, worst_frozen


def _measurement(s, dtype=jnp.float64):
    """A rigid-link Measurement at the state s = (q4, q10, q4', q10', q5, q5', u)."""
    c = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    q67 = c(0.9)  # the hip angle enters only through q4 = theta_torso - q5 - q67 (latency "torso")
    return SC.Measurement(q4=c(s[0]), q5=c(s[4]), q10=c(s[1]), q67=q67, q4d=c(s[2]), q5d=c(s[5]),
                          q67d=c(0.1), q10d=c(s[3]), q10_hip=c(s[1]), q10d_hip=c(s[3]), nut=c(s[1]),
                          nutd=c(s[3]), toe_z=c(0.0))


@jax.jit
def _controller_steps(tree, p, mx):
    """init at STATES[0], then one 1 kHz update at each of STATES[1:] (the observer, the delay
    line and the integrator run; one ``lax.scan``, so the update compiles once); ``mx`` None: the
    controller applies p's values itself."""
    ctrl = SC.balance_controller(tree, SC.BalanceConfig(imu_latency=0.002))
    s = ctrl.init(p, _measurement(STATES[0]), STATES[0, 6], mx=mx)

    def step(s, x):
        return ctrl.update(s, p, _measurement(x), x[6], 0.005, mx=mx)

    return jax.lax.scan(step, s, jnp.asarray(STATES[1:]))


def test_controller_step_of_traced_design_equals_rebuilt_model(p, tree, tmp_path):
    """balance_controller's init and two updates (law, CoM observer with the model's mass, the
    acceleration integrator) for the NOMINAL tree given dyn.torso_m = 4.5 kg (mx None: the
    controller applies the design itself) against the controller on the tree compiled from the
    edited file, run on its own numbers (mx = that model). Tolerance 1e-10 relative: the same
    float64 formulas on models equal to 1e-16 (see the law test); the nominal tree's own numbers
    (the old, frozen behaviour) miss the motor-velocity command by more than 1e-4 relative."""
    key, value = "dyn.torso_m", 4.5
    p2 = edited_model(tmp_path, key, value)
    t2 = SC.build_controller_tree(p2)
    ref = _controller_steps(t2, p2, t2)
    got = _controller_steps(tree, p.set(key, value), None)
    leaves_r, leaves_g = jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)
    assert len(leaves_r) == len(leaves_g)
    for a, b in zip(leaves_g, leaves_r):
        a, b = np.asarray(a, float), np.asarray(b, float)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * max(1e-3, float(np.max(np.abs(b)))))
    frozen = _controller_steps(tree, p.set(key, value), tree)  # the nominal numbers: the old behaviour
    assert abs(float(frozen[1].w_cmd[-1]) - float(ref[1].w_cmd[-1])) > 1e-4 * abs(float(ref[1].w_cmd[-1]))
    assert abs(float(got[1].out.m[-1]) - (5.472 + 0.53)) < 1e-6  # Table 7.4's total + 0.53 kg


N_GRAD = 200  # 1 kHz control periods: 0.2 s of balance (1000 plant steps)
GRAD_CONFIG = SC.BalanceConfig(imu_latency=0.005, observer_aligned=False)


def test_derivative_of_balance_metric_wrt_torso_mass_matches_central_differences(p, tree):
    """The derivative of a smooth balance metric, 1e4 x the mean squared q4 deviation from the
    start over 0.2 s of balance with a 5 mm CoM-estimate offset, wrt dyn.torso_m (kg) at the
    nominal 3.97 kg, through the controller (its H, C, mass, CoM and the observer from the traced
    mass) AND the MJX plant (iterations = 1, pyramidal cone: the gradient path), against central
    differences with h = 1e-3 kg run by the same jitted function (one compile).
    Forward mode (``jax.jvp``): one parameter, so the forward derivative is the cheap one to
    compile (about a third of reverse mode's here); reverse mode is JAX's transpose of this same
    linearisation (the package defines only ``custom_jvp`` rules, no ``custom_vjp``), and its scan
    and checkpoint path through the Skippy plant is checked in test_hop (take-off gradient).
    The start is the nominal design's equilibrium (a constant): differentiating through the
    plant's Newton equilibrium as well quadruples the compile time; and the observer reads the
    law's own c_x and L (observer_aligned=False: one law evaluation per period instead of two,
    the same stages). The toe stays on the ground and the servo below the battery throughout
    (asserted: no contact switch, no clip, so the metric is smooth).
    Tolerance 1e-5 relative: FD truncation ~ h^2 f'''/(6 f') measured 1.6e-6 at h = 3e-3 kg and
    1.7e-7 at 1e-3 (scaling as h^2), round-off ~1e-12 at this h."""
    plant = SP.build_skippy_plant(p)
    assert plant.mj.opt.iterations == 1
    u = jnp.full(N_GRAD, SC.REFERENCE_Q10)
    ref = jax.device_get(SC.reference_state(plant, p, SC.REFERENCE_Q10))  # a constant start

    def metric(m):
        tr, _ = SC.balance_rollout(plant, tree, p.set("dyn.torso_m", m), u, cx_offset=0.005,
                                   d0=ref.d, config=GRAD_CONFIG, ref=ref)
        return 1e4 * jnp.mean((tr.q4 - tr.q4[0]) ** 2), jnp.max(tr.toe_z), jnp.max(tr.voltage_cmd)

    # one compile: the jvp's primal output serves the central differences
    fwd = jax.jit(lambda m, dm: jax.jvp(metric, (m,), (dm,)))
    m0 = jnp.asarray(float(np.asarray(p.dyn.torso_m)))
    (v, toe, vcmd), (g, _, _) = fwd(m0, jnp.ones_like(m0))
    assert np.isfinite(float(v)) and float(v) > 0.0
    assert float(toe) < 0.0, float(toe)  # in contact at every substep
    assert float(vcmd) < float(np.asarray(p.motor.battery)), float(vcmd)
    g = float(g)
    h = 1e-3
    zero = jnp.zeros_like(m0)
    fd = (float(fwd(m0 + h, zero)[0][0]) - float(fwd(m0 - h, zero)[0][0])) / (2 * h)
    err = abs(g - fd) / abs(fd)
    print(f"\nd metric / d torso_m: jvp {g:.10g}, FD {fd:.10g} (h = {h} kg), rel. error {err:.1e}")
    assert err < 1e-5, (g, fd)
