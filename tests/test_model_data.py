"""Model data out of code: the hop's numbers and the DCX22L's live in models/*.toml.

The reference numbers below are written out by hand from their sources (the searches recorded in
models/skippy2d.toml [hop], Sec. 7.4's q10 command, the DCX22L notes of motor.dcx22l_capstan),
not read from the code, and compared with ``==``: moving them into the model files must not
change a bit of any default. Bad values must be refused with a ParamError naming the key, the
value, the unit and the range before anything is compiled (no rollout is run here).
"""

import math

import numpy as np
import pytest

import skippy_jax as sj
from skippy_jax.app import cli
from skippy_jax.app import skippy_run as K
from skippy_jax.dp import loop as ml
from skippy_jax.params import ParamError, parse_value, shipped_section
from skippy_jax.physics import motor as M
from skippy_jax.skippy import control as SC
from skippy_jax.skippy import hop as H
from skippy_jax.skippy import info as SI

# the rigid-links profile: tune_profile then search_profile (skippy2d.toml [hop] recipe), V
PROFILE = [7.93, 2.9, 8.82, 11.58, 16.23, 14.35, 14.39, 3.38, 0.17, 6.63, 14.15]
# the main-springs profile, searched with its landing gains (seed 7), V
PROFILE_MAIN = [5.04, -7.88, 10.72, 9.66, 15.0, 14.29, 10.55, 4.09, -1.86, 15.6, 22.81]
HOP = dict(t_push=0.24, t_off=0.20, t_land=0.15, t_land_main_springs=0.1, yield_gain=0.2,
           yield_damping=0.02, yield_gain_main_springs=0.0631, yield_damping_main_springs=0.0185,
           t_total=6.0, q10_ref=0.048, observer_delay=0.3,  # s, (m/s)/rad, (m/s)/(rad/s), m
           # the foot placement in flight (1/s, m): rigid links from the F25 grid and the Monte Carlo (README),
           # off with the main springs (no gain found that places the foot)
           flight_gain=40.0, flight_cx=-0.0125, flight_gain_main_springs=0.0, flight_cx_main_springs=0.0,
           imu_calibration=True,  # the IMU calibrated standing before the hop (README, Robustness)
           # the flight's braking current bounded by the driver (A): main springs only (models/skippy2d.toml)
           flight_brake_current=0.0, flight_brake_current_main_springs=27.0)
# the DCX22L capstan drive (estimates and data-sheet numbers of motor.dcx22l_capstan's notes)
DCX22L = dict(kt=0.0146, R=0.70, rotor_inertia=9.82e-7, viscous_friction=1e-7, static_friction=1.5e-3,
              stiction_velocity=1.0, efficiency=0.95, current_limit=30.0)
DP_MODELS = ["idp", "rwp", "rolling_dp", "rolling_dp_hw", "wheel"]


def test_hop_numbers_bit_identical():
    """p.hop.* of the shipped skippy2d equal the search results and Sec. 7.4's command exactly
    (==: float64 leaves of the same decimal literals), and so do the code's defaults made from
    them (HopConfig(), hop.DEFAULT_*, REFERENCE_Q10, the CLI's default profile and landing)."""
    p = sj.load("models/skippy2d.toml")
    assert np.asarray(p.hop.profile).tolist() == PROFILE
    assert np.asarray(p.hop.profile_main_springs).tolist() == PROFILE_MAIN
    for k, v in HOP.items():
        assert float(np.asarray(getattr(p.hop, k))) == v, k
    assert shipped_section("skippy2d", "hop") == {"profile": PROFILE, "profile_main_springs": PROFILE_MAIN, **HOP}
    assert H.DEFAULT_PROFILE.tolist() == PROFILE and H.DEFAULT_PROFILE_MAIN_SPRINGS.tolist() == PROFILE_MAIN
    assert H.DEFAULT_T_PUSH == 0.24 and (H.DEFAULT_YIELD_GAIN, H.DEFAULT_YIELD_DAMPING) == (0.2, 0.02)
    assert H.DEFAULT_YIELD_MAIN_SPRINGS == (0.0631, 0.0185, 0.1) and H.DEFAULT_FLIGHT_MAIN_SPRINGS == (0.0, 0.0)
    assert SC.REFERENCE_Q10 == SI.REFERENCE_Q10 == 0.048
    c = H.HopConfig()
    assert (c.t_push, c.t_off, c.t_land, c.yield_gain, c.yield_damping, c.t_total, c.balance.observer_delay,
            c.flight_gain, c.flight_cx, c.imu_calibration) == (0.24, 0.20, 0.15, 0.2, 0.02, 6.0, 0.3, 40.0, -0.0125, True)
    assert c.balance.imu_predict == "momentum"  # control.imu_latency_compensation = true (README, Robustness)
    assert H.HopConfig.from_params(p) == c
    assert K.default_profile(p).tolist() == PROFILE and K.default_landing(p) == (0.2, 0.02, 0.15)
    pm = p.replace(springs=p.springs.replace(main_enabled=True))
    assert K.default_profile(pm).tolist() == PROFILE_MAIN and K.default_landing(pm) == (0.0631, 0.0185, 0.1)


def test_load_override_reaches_hopconfig():
    """skippy_jax.load(..., **{"hop.yield_gain": 0.05}) is what HopConfig.from_params uses (and a
    list override replaces the profile), while the other fields keep the file's values."""
    p = sj.load("models/skippy2d.toml", **{"hop.yield_gain": 0.05, "hop.t_push": 0.3,
                                            "hop.profile": [1.0, 2.0, 3.0]})
    c = H.HopConfig.from_params(p)
    assert c.yield_gain == 0.05 and c.t_push == 0.3 and c.yield_damping == 0.02
    assert K.default_profile(p).tolist() == [1.0, 2.0, 3.0]
    assert parse_value("[7.9, -2, pi]") == [7.9, -2.0, math.pi]


@pytest.mark.parametrize("model", DP_MODELS)
def test_dp_motor_from_model_file(model):
    """motor_from_params builds the DCX22L from the file's [actuator]: every field equals the
    hand-written numbers and dcx22l_capstan's defaults (with the file's gear, battery and slip
    limit, as before the move), exactly."""
    p = sj.load(f"models/{model}.toml")
    m = ml.motor_from_params(p)
    a = p.actuator
    ref = M.dcx22l_capstan(gear=float(a.gear), battery_voltage=float(a.battery), slip_torque=float(a.slip_torque))
    for k, v in DCX22L.items():
        assert float(np.asarray(getattr(a, k))) == v, k
    for f in ("kt", "ke", "R", "rotor_inertia", "viscous_friction", "static_friction", "stiction_velocity",
              "battery_voltage", "current_limit", "gear", "efficiency", "output_torque_limit"):
        assert float(np.asarray(getattr(m, f))) == float(getattr(ref, f)), f


def test_screw_gear_is_the_old_expression():
    """G = 2 pi / lead (rad/m) exactly as written before (2.0 * pi / lead), 1570.796... for 4 mm."""
    assert M.screw_gear(0.004) == 2.0 * math.pi / 0.004
    assert M.dcx32l_ballscrew().gear == 2.0 * math.pi / 0.004


BAD_SETS = [
    # (--set, words the message must contain)
    ("hop.t_push=0", ["hop.t_push", "0", " s", ">= 0.01", "<= 1"]),
    ("hop.profile=[5, 30, 2]", ["hop.profile[1]", "30.0", " V", "motor.battery", ">= -24", "<= 24"]),
    ("hop.profile=[5]", ["hop.profile", "1 elements", "2 or more"]),
    ("hop.profile=abc", ["hop.profile", "'abc'", "wrong type", "array"]),
    ("hop.yield_gain=-1", ["hop.yield_gain", "-1", "(m/s)/rad", ">= 0"]),
    ("hop.q10_ref=0.2", ["hop.q10_ref", "0.2", " m", "travel", "< 0.1424"]),
]


@pytest.mark.parametrize("setting,words", BAD_SETS, ids=[b[0] for b in BAD_SETS])
def test_bad_hop_set_refused_before_compiling(setting, words, tmp_path, capsys, monkeypatch):
    """skippy simulate skippy2d --command hop --set BAD: exit 2, one 'skippy: error:' line naming
    key, value, unit and range, and no plant is built (build_skippy_plant is never reached)."""
    from skippy_jax.skippy import plant as SP

    def boom(*a, **k):
        raise AssertionError("compiled before refusing bad input")

    monkeypatch.setattr(SP, "build_skippy_plant", boom)
    rc = cli.main(["simulate", "models/skippy2d.toml", "--command", "hop", "--set", setting,
                   "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("skippy: error:"), err
    for w in words:
        assert w in err, (w, err)


def test_missing_hop_section_names_the_key():
    """A skippy2d file without [hop] is refused naming the first missing key and its unit."""
    import tomllib
    from pathlib import Path

    from skippy_jax.params import load_dict

    raw = tomllib.loads(Path("models/skippy2d.toml").read_text())
    del raw["hop"]
    with pytest.raises(ParamError, match=r"hop\.profile is required but missing \(V"):
        load_dict(raw)


def test_imu_latency_one_range_both_families(tmp_path, capsys):
    """--imu-latency 25 ms is refused the same way for a double pendulum and for Skippy (0-20 ms)."""
    for model, cmd in (("models/idp.toml", "ch5"), ("models/skippy2d.toml", "balance")):
        rc = cli.main(["simulate", model, "--command", cmd, "--imu-latency", "25", "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert rc == 2 and "--imu-latency" in err and "25" in err and "<= 20" in err and "ms" in err, err


def test_float32_times_pass_the_period_checks():
    """A float32 model's times read back rounded (0.001 s as 1.00000005e-3, 0.0002 s as
    1.99999995e-4): the hop schedule's and the substep count's whole-number checks accept them
    (relative 1e-6, far above float32's 6e-8 and far below one period's 1) and still refuse a
    time that is off by a tenth of a period."""
    h = float(np.float32(0.001))
    bc = SC.BalanceConfig(control_dt=h)
    c = H.HopConfig(balance=bc, t_balance=float(np.float32(0.2)), t_push=float(np.float32(0.24)),
                    t_total=float(np.float32(6.0)))
    assert c.t_push == float(np.float32(0.24))
    with pytest.raises(ValueError, match="whole number of controller"):
        H.HopConfig(balance=bc, t_balance=0.2001)
    p = sj.load("models/skippy2d.toml")
    p32 = p.replace(sim=p.sim.replace(**{k: np.float32(float(np.asarray(getattr(p.sim, k))))
                                         for k in ("dt", "control_dt", "servo_dt")}))
    assert SC._n_substeps(p32) == 5
