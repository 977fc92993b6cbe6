"""The `skippy` CLI contracts of DESIGN.md: info's JSON keys and the MJCF writer."""

import json

import mujoco

from skippy_jax.app import cli


def test_info_json_contract(capsys, tmp_path):
    """`skippy info MODEL --json --set ...` prints the contract keys; values match the tables
    (Table 6.4: lean 0.0456 rad at alpha = -pi/8, 4 decimals)."""
    rc = cli.main(["info", "models/rolling_dp_hw.toml", "--json", "--set", "contact.slope=-0.3927",
                   "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("mass", "com", "Tc", "Gv", "G_omega", "lean_q1"):
        assert k in out
    assert abs(out["lean_q1"] - 0.0456) < 5e-5
    assert abs(out["mass"] - 1.85) < 1e-12
    assert json.loads((tmp_path / "metrics.json").read_text())["Tc"] == out["Tc"]


def test_model_xml_loads_in_mujoco(tmp_path):
    for name in ("rwp", "rolling_dp", "wheel"):
        f = tmp_path / f"{name}.xml"
        assert cli.main(["model", f"models/{name}.toml", "--xml", str(f)]) == 0
        m = mujoco.MjModel.from_xml_path(str(f))
        assert m.nu == 1
        f2 = tmp_path / f"{name}_tree.xml"
        assert cli.main(["model", f"models/{name}.toml", "--xml", str(f2), "--tree"]) == 0
        assert mujoco.MjModel.from_xml_path(str(f2)).nv == 4


def test_info_skippy2d(capsys):
    """skippy2d at the Sec. 7.4 reference (q10 = 0.048 m): the total mass is Table 7.4's sum
    (5.472 kg, plus 6e-9 kg of placeholder masses) and the CoM sits above the toe (balanced)."""
    assert cli.main(["info", "models/skippy2d.toml", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["mass"] - 5.472) < 1e-6
    assert abs(out["com"][0]) < 1e-9
    assert 0.1 < out["Tc"] < 1.0 and out["lean_q1"] < 0


def test_model_xml_skippy2d_plant(tmp_path):
    """skippy2d's plant MJCF loads in MuJoCo: foot planar-free (3) + ankle, lever, torso, follower,
    rocker, nut joints, and the two loops (4-bar, rocker/screw triangle) as equality constraints."""
    f = tmp_path / "skippy2d.xml"
    assert cli.main(["model", "models/skippy2d.toml", "--xml", str(f)]) == 0
    m = mujoco.MjModel.from_xml_path(str(f))
    assert m.neq == 2 and m.nu == 1
    assert all(t == mujoco.mjtEq.mjEQ_CONNECT for t in m.eq_type)
