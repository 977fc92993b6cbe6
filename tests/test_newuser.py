"""What a new user tripped over: CLI errors, info digits and warnings, sweep/hop metrics docs, MJCF
numbers, running the experiments outside the repository, the progress bar.

CLI calls run in-process through ``skippy_jax.app.cli.main`` (stdout/stderr via capsys); runs are
short (a 0.2 s command file) and only where a rollout's own output is what is checked.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from skippy_jax.app import cli
from skippy_jax.params import SCHEMAS, ParamError, load

ROOT = Path(__file__).resolve().parent.parent
NOISE = re.compile(r"\d\.?\d{10,}")  # 10+ digits in a row: float32 widened to float64, or float64 sums


def _err_line(capsys):
    out, err = capsys.readouterr()
    return out, err


# --- 1. CSV command errors -----------------------------------------------------------------------

CSV_BAD = {
    "missing_column": ("t\n0\n0.1\n", r"missing header.*missing column 'q'"),
    "duplicate_time": ("t,q\n0,0\n0.1,0\n0.1,0.2\n", r":4: t is not strictly increasing \(duplicate time\)"),
    "decreasing_time": ("t,q\n0,0\n0.1,0\n0.05,0.2\n", r":4: t is not strictly increasing \(decreasing time\)"),
    "empty_file": ("", r"empty file"),
    "missing_file": (None, r"command file not found"),
}


@pytest.mark.parametrize("case", sorted(CSV_BAD))
def test_csv_command_error_is_one_line_exit_2(tmp_path, capsys, case):
    """Each bad command file ends in one ``skippy: error: FILE...: problem`` line on stderr, exit
    status 2, no traceback, and nothing is written to --out (the error comes before compiling).
    Compared: the exit status, the one stderr line (names the file and the problem), --out absent."""
    text, pattern = CSV_BAD[case]
    f = tmp_path / "bad.csv"
    if text is not None:
        f.write_text(text)
    out = tmp_path / "out"
    rc = cli.main(["simulate", "rolling_dp", "--command", str(f), "--out", str(out), "--quiet"])
    stdout, err = capsys.readouterr()
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("skippy: error: "), err
    assert str(f) in lines[0] and re.search(pattern, lines[0]), lines[0]
    assert "Traceback" not in err and stdout == ""
    assert not out.exists()


def test_load_csv_raises_param_error(tmp_path):
    """load_csv's errors are ParamError (the CLI maps it to exit 2), still a ValueError for callers."""
    from skippy_jax.signals.commands import load_csv

    with pytest.raises(ParamError, match="not found"):
        load_csv(tmp_path / "nope.csv", 1e-3)
    assert issubclass(ParamError, ValueError)


# --- 2. unknown model ----------------------------------------------------------------------------


def test_unknown_model_lists_shipped_models(capsys):
    """``skippy info nosuchmodel``: exit 2, one error line that lists every models/*.toml stem
    (compared with the repository's models/ directory listing)."""
    rc = cli.main(["info", "nosuchmodel"])
    _, err = capsys.readouterr()
    assert rc == 2
    line = err.strip()
    assert line.startswith("skippy: error: ") and "'nosuchmodel' not found" in line
    shipped = sorted(f.stem for f in (ROOT / "models").glob("*.toml"))
    assert shipped and all(name in line for name in shipped), line


# --- 3. skippy info ------------------------------------------------------------------------------


def test_info_digits_warning_and_metrics_path(tmp_path, capsys):
    """``skippy info rolling_dp --set contact.radius=0.1055``: printed numbers have at most 6
    significant digits (mass 1.985, not 1.9849999999999999), a ``warning:`` line on stderr says
    |Gv| is too small to balance, and the metrics.json path is printed. The warning's threshold
    is check_can_balance's: that function (what ``simulate`` uses) refuses this same design.
    --json keeps full precision: its numbers equal metrics.json's and round-trip float64 exactly."""
    out = tmp_path / "o"
    rc = cli.main(["info", "rolling_dp", "--set", "contact.radius=0.1055", "--out", str(out)])
    stdout, err = capsys.readouterr()
    assert rc == 0
    assert re.search(r"mass\s+= 1\.985 ", stdout), stdout
    assert not NOISE.search(stdout), stdout
    assert "Gv       = 7.16294e-06" in stdout
    assert f"wrote {out / 'metrics.json'}" in stdout
    warn = [ln for ln in err.splitlines() if ln.startswith("warning: ")]
    assert len(warn) == 1 and "Gv" in warn[0] and "unable to balance" in warn[0]
    md = json.loads((out / "metrics.json").read_text())
    assert md["can_balance"] is False and md["warnings"] and abs(md["Gv"]) < cli.GV_MIN

    # the same design is refused by simulate's check (same threshold), the default one is not
    from skippy_jax.dp.control import check_can_balance, controller_params
    from skippy_jax.dp.model import build_tree

    bad = load("rolling_dp", **{"contact.radius": 0.1055})
    pc, contact = controller_params(bad, "rolling")
    with pytest.raises(ParamError, match="unable to balance"):
        check_can_balance(build_tree(bad), pc, contact)

    rc = cli.main(["info", "rolling_dp", "--json", "--out", str(tmp_path / "j")])
    stdout, err = capsys.readouterr()
    assert rc == 0
    js = json.loads(stdout)  # stdout is exactly the JSON document (the path goes to stderr)
    assert js == json.loads((tmp_path / "j" / "metrics.json").read_text())
    assert js["can_balance"] is True and js["warnings"] == [] and "warning:" not in err
    assert "metrics.json" in err
    digits = repr(js["Tc"]).replace("0.", "", 1).lstrip("0").replace(".", "")
    assert len(digits) > 6 and js["mass"] == pytest.approx(1.985, abs=1e-12)  # full float64 digits kept


# --- 4. sweep: legend and per-element Tc_star ----------------------------------------------------


def test_sweep_labels_and_tc_star_per_element(tmp_path, capsys):
    """A 2-element sweep of contact.radius over a 0.2 s command: metrics.json's Tc_star has one
    value per element, each equal (1e-9 relative: the same float64 quantity through another code
    path, the info command's dp_info) to Tc of that design from ``skippy info`` (control.Tc_star
    = 0 in rolling_dp.toml: computed upright); the legend labels give the key with its schema unit
    and say the curves are q2."""
    f = tmp_path / "c.csv"
    f.write_text("t,q\n0,0\n0.2,0\n")
    out = tmp_path / "sw"
    rc = cli.main(["simulate", "rolling_dp", "--command", str(f), "--sweep", "contact.radius=0,0.04",
                   "--out", str(out), "--quiet"])
    capsys.readouterr()
    assert rc == 0
    md = json.loads((out / "metrics.json").read_text())
    assert len(md["Tc_star"]) == 2
    for r, ts in zip((0.0, 0.04), md["Tc_star"]):
        tc = cli.info_dict(load("rolling_dp", **{"contact.radius": r}))["Tc"]
        assert ts == pytest.approx(tc, rel=1e-9)
    assert md["Tc_star"][0] != pytest.approx(md["Tc_star"][1], rel=1e-3)  # really per element
    assert md["units"]["contact.radius"] == "m" and md["units"]["Tc_star"] == "s"
    from skippy_jax.app import dp_run

    labels = dp_run._labels(md, load("rolling_dp"))
    assert labels == ["$q_2$, radius = 0 m", "$q_2$, radius = 0.04 m"]
    a = np.load(out / "trajectory.npz")
    assert a["qf"].shape == a["qc"].shape


# --- 5. hop / balance metrics documented ---------------------------------------------------------


def _fake(nt_cls, n):
    """A NamedTuple of zeros (N,) / (N, 2) for the write_outputs tests (no rollout needed)."""
    vals = {}
    for k in nt_cls._fields:
        vals[k] = np.zeros((n, 2)) if k in ("com", "vcom") else np.zeros(n)
    return nt_cls(**vals)


@pytest.mark.parametrize("reengage", ["touchdown", "time"])
def test_hop_metrics_documented_and_t_off_only_when_used(tmp_path, reengage):
    """skippy_run.write_outputs on a synthetic hop (zeros; the rollout is not what is tested):
    every HopMetrics field and every info key run_hop reports has a unit and a doc line, and t_off
    is present only with reengage = time. apex_from_measure's doc says its reference (the
    standing CoM) and apex_measured's (the CoM at lift-off)."""
    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import hop as H

    p = load("skippy2d")
    m = H.HopMetrics(**{k: np.float64(0.1) for k in H.HopMetrics._fields})
    info = {"command": "hop", "plant": "mjx", "actuation": "motor", "reengage": reengage, "t_balance": 0.2,
            "t_push": 0.1, "t_off": 0.2, "t_total": 1.0, "profile_V": [1.0, 2.0], "imu_latency_ms": 5.0,
            "cx_offset": 0.0, "landing": "none", "t_land": 0.2, "yield_gain": 0.1, "yield_damping": 0.01,
            "main_springs": False, "ankle_F25": 1.0, "ankle_rate": "measured", "servo_gain_V_per_rad_s": 1.0}
    md = K.write_outputs(tmp_path, p, _fake(H.HopTrajectory, 20), m, info)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(md))
    keys = set(md) - {"units", "doc"}
    assert keys <= set(md["units"]) and keys <= set(md["doc"]), keys - set(md["doc"])
    assert set(H.HopMetrics._fields) <= set(K.HOP_DOC)
    assert ("t_off" in md) == (reengage == "time")
    assert "STANDING" in md["doc"]["apex_from_measure"] and "LIFT-OFF" in md["doc"]["apex_measured"]
    assert md["units"]["apex_measured"] == "m" and md["units"]["v_takeoff"] == "m/s"


def test_balance_metrics_documented(tmp_path):
    """The same for the balance run: every BalanceMetrics field and info key documented."""
    from skippy_jax.app import skippy_run as K
    from skippy_jax.skippy import control as SC

    p = load("skippy2d")
    m = SC.BalanceMetrics(**{k: np.float64(0.0) for k in SC.BalanceMetrics._fields})
    info = {"command": "balance", "plant": "mjx", "actuation": "motor", "q10": 0.048, "duration": 0.1,
            "imu_latency_ms": 5.0, "cx_offset": 0.0, "main_springs": False, "ankle_F25": 1.0,
            "ankle_rate": "measured"}
    md = K.write_outputs(tmp_path, p, _fake(SC.BalanceTrajectory, 20), m, info)
    keys = set(md) - {"units", "doc"}
    assert keys <= set(md["doc"]) and keys <= set(md["units"]), keys - set(md["doc"])


# --- 6. MJCF numbers -----------------------------------------------------------------------------


def test_mjcf_has_no_float32_noise(tmp_path, capsys):
    """The MJCF of rolling_dp (plant and tree) and skippy2d (plant) written from float32 parameters
    (what ``skippy model`` gets without float64) says timestep="0.0002" and has no 10+-digit
    noise; MuJoCo C loads it with the model file's own values: timestep and each body's mass equal
    (exactly: the XML's decimal is the file's, parsed to the same float64) the TOML's numbers
    (sim.dt: the schema's default 2e-4 s, the file does not set it).
    The CLI's own file is checked the same way."""
    from skippy_jax._mjcf import num
    from skippy_jax.dp.model import plant_xml, tree_xml
    from skippy_jax.skippy.plant import skippy_plant_xml

    assert repr(num(np.float32(0.0002))) == "0.0002" and num(0.1 + 0.2) == 0.1 + 0.2
    raw = tomllib.loads((ROOT / "models" / "rolling_dp.toml").read_text())
    with jax.enable_x64(False):  # float32 parameters, as the CLI's ``skippy model`` loads them
        p32 = load("rolling_dp")
        assert np.asarray(p32.sim.dt).dtype == np.float32
        xmls = (plant_xml(p32), tree_xml(p32))
        sxml = skippy_plant_xml(load("skippy2d"))
    for xml in xmls:
        assert 'timestep="0.0002"' in xml and not NOISE.search(xml), NOISE.findall(xml)[:3]
        mm = mujoco.MjModel.from_xml_string(xml)
        assert mm.opt.timestep == raw.get("sim", {}).get("dt", SCHEMAS["double_pendulum"]["sim.dt"].default) == 0.0002
        for b in ("body1", "body2"):
            assert mm.body(b).mass[0] == raw[b]["mass"]
    assert 'timestep="0.0002"' in sxml and not NOISE.search(sxml), NOISE.findall(sxml)[:3]
    assert mujoco.MjModel.from_xml_string(sxml).opt.timestep == 0.0002

    f = tmp_path / "f.xml"
    assert cli.main(["model", "rolling_dp", "--xml", str(f)]) == 0
    capsys.readouterr()
    text = f.read_text()
    assert 'timestep="0.0002"' in text and not NOISE.search(text)


# --- 7. experiments outside the repository -------------------------------------------------------


def _installed_layout(dst: Path) -> Path:
    """Copy the checkout into ``dst`` the way a non-editable install lays it out, following
    pyproject.toml's [tool.setuptools] package-dir and package-data (no pip, no network)."""
    import shutil

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    pdir = cfg["package-dir"]
    for pkg in cfg["packages"]:
        src = ROOT / pdir.get(pkg, pkg.replace(".", "/"))
        if pkg in pdir and pkg != "skippy_jax":
            target = dst / pkg.replace(".", "/")
            target.mkdir(parents=True, exist_ok=True)
            pats = ["*.py"] + cfg.get("package-data", {}).get(pkg, [])
            for pat in pats:
                for f in src.glob(pat):
                    shutil.copy2(f, target / f.name)
        elif pkg == "skippy_jax":
            shutil.copytree(src, dst / "skippy_jax", ignore=shutil.ignore_patterns("__pycache__"),
                            dirs_exist_ok=True)
    return dst


def _run_help(cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run([sys.executable, "-m", "skippy_jax.experiments.search_hop", "--help"], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=120)


def test_search_hop_help_outside_the_repo(tmp_path):
    """``python -m skippy_jax.experiments.search_hop --help`` from a directory outside the repo,
    (a) with PYTHONPATH the checkout and (b) from a copy laid out as pyproject.toml installs it (no
    models/ beside the package: the shipped models must come from the package data
    skippy_jax/models, which ``load("models/skippy2d.toml")`` then finds by name)."""
    work = tmp_path / "elsewhere"
    work.mkdir()
    r = _run_help(work, ROOT)
    assert r.returncode == 0 and "usage: search_hop" in r.stdout, r.stderr
    site = _installed_layout(tmp_path / "site")
    assert sorted(f.name for f in (site / "skippy_jax" / "models").glob("*.toml")) == \
        sorted(f.name for f in (ROOT / "models").glob("*.toml"))
    r = _run_help(work, site)
    assert r.returncode == 0 and "usage: search_hop" in r.stdout, r.stderr
    code = ("import skippy_jax, skippy_jax.params as P; p = skippy_jax.load('models/skippy2d.toml'); "
            "print(skippy_jax.__file__); print(p.source)")
    r = subprocess.run([sys.executable, "-c", code], cwd=work, env={**os.environ, "PYTHONPATH": str(site)},
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    pkg_file, src = r.stdout.split()
    assert pkg_file.startswith(str(site)) and src == str(site / "skippy_jax" / "models" / "skippy2d.toml")


# --- 8. progress bar -----------------------------------------------------------------------------


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_phases_and_compile_count():
    """RunProgress on a (fake) terminal stream: the bar shows the phases and counts the XLA
    compilation of a jitted function run inside the rollout phase (1 compile: a fresh function);
    after the phase the listener is gone (a later compile is not counted). The bar is off for a
    non-terminal stream and with --quiet; results are untouched (the function's own output is
    compared bitwise with a run without the bar)."""
    from skippy_jax.app import progress

    assert progress.enabled(False, _Tty()) and not progress.enabled(True, _Tty())
    assert not progress.enabled(False, io.StringIO())
    s = _Tty()
    bar = progress.RunProgress("test", True, stream=s)

    def f(x):
        return jax.lax.scan(lambda c, _: (c * 1.0000001 + 1e-3, c), x, None, length=50)

    x = jnp.asarray(0.5)
    ref = jax.jit(f)(x)
    try:
        with bar.rollout():
            got = jax.jit(lambda y: f(y))(x)  # a new function: compiled once here
        assert bar.n_compiled >= 1
        n = bar.n_compiled
        jax.jit(lambda y: f(y))(x + 1)
        assert bar.n_compiled == n
        bar.finish()
    finally:
        bar.close()
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got)))
    text = s.getvalue()
    assert "compile + rollout" in text and "XLA compilation" in text and "3/3" in text
