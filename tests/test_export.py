"""``skippy export`` (issue 10): the exported C compiles with the firmware's flags and matches the
JAX functions on the golden vectors; the header and the JSON agree; bad input writes nothing.

Cheap by design: one export per model in a module fixture (through the CLI's ``main`` in-process),
every test reads those trees. The skippy2d tree is exported from a ``design.toml`` of the kind
``skippy optimise`` writes (a complete model file with a comment header, here Skippy's with a
4 mm toe radius), so the same export also checks that any model file path works.
"""

import hashlib
import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from skippy_jax.app.cli import main
from skippy_jax.app.export import parse_header

ROOT = Path(__file__).resolve().parent.parent
CC = shutil.which("cc")
DESIGN_HEADER = """# design.toml written by skippy optimise (objective hop): a complete model file.
# The values below are the shipped skippy2d's with the toe radius changed.
"""


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    text = (ROOT / "models" / "skippy2d.toml").read_text()
    text = re.sub(r"(?m)^radius = 0\.0 ", "radius = 0.004 ", text, count=1)
    assert "radius = 0.004" in text
    design = base / "run" / "design.toml"
    design.parent.mkdir()
    design.write_text(DESIGN_HEADER + text)
    out = {}
    for name, model in (("skippy2d", str(design)), ("rolling_dp_hw", "rolling_dp_hw")):
        d = base / name
        assert main(["export", model, "--out", str(d)]) == 0
        out[name] = d
    out["design"] = design
    return out


def _make_test(d: Path) -> str:
    r = subprocess.run(["make", "-C", str(d), "test"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


@pytest.mark.skipif(CC is None, reason="no C compiler (cc) on this machine")
@pytest.mark.parametrize("name", ["skippy2d", "rolling_dp_hw"])
def test_make_test_passes(trees, name):
    """`make test` compiles the exported tree with cc -std=c99 -Wall -Wextra -Werror -pedantic -O2
    and compares every C function with the JAX outputs in golden/ (tolerances in test_golden.c,
    justified there from float32 arithmetic). Compared against: the JAX functions in float64."""
    d = trees[name]
    log = _make_test(d)
    assert "-std=c99 -Wall -Wextra -Werror -pedantic -O2" in log
    assert "all golden vectors within tolerance" in log
    expected = {"butter", "velest", "acausal", "response"}
    if name == "skippy2d":
        # imu_calibration: skippy_calib.c's closed form (the model's CoM over the toe) against
        # skippy.hop.settled_imu_correction (Newton on the whole law's settled observer, float64)
        expected |= {"hopper_gq qn", "hopper_gq qdn", "hopper_gq G", "hopper_gq g", "hop_voltage", "hop_phase phase",
                     "imu_calibration dq4", "imu_calibration tree CoM",
                     # skippy_law.c (per-body CoM Jacobians times G) against skippy.control.control_law
                     # (physics.planar.tree_reduced's spatial recursion): two formulations of H_G, C_G
                     "control_law nut force", "control_law q10 acceleration", "control_law L and its derivatives",
                     "control_law D and Tc",
                     # skippy_balance.c: the controller's period (delay line, aligned law, observer, prediction,
                     # integrator, restart, feed-forward) against balance_controller's init and update
                     "balance motor speed command", "balance CoM observer", "balance nut force"}
    else:  # the beyond part of issue 10: the DP balance law against dp.control.control_law
        expected |= {"dp_control tau", "dp_control qdd"}
    found = {m.group(1).strip() for m in re.finditer(r"^(\w[\w _]*?)\s+\d+ values", log, re.M)}
    assert expected <= found, (expected - found, log)
    print(log)


@pytest.mark.skipif(CC is None, reason="no C compiler (cc) on this machine")
def test_c_uses_only_the_allowed_libm(trees, tmp_path):
    """The firmware sources call nothing outside sqrtf/sinf/cosf/atan2f/acosf (and no allocator):
    the undefined symbols of each object compiled at -O0, from nm (at -O2 gcc on glibc fuses a
    sinf/cosf pair of one angle into sincosf, a glibc extension: a compiler choice, not a call the
    source makes; a target libm without it gets sinf and cosf)."""
    allowed = {"sqrtf", "sinf", "cosf", "atan2f", "acosf"}
    for tree in ("skippy2d", "rolling_dp_hw"):
        d = trees[tree]
        und, defined = {}, set()
        for c in sorted((d / "src").glob("*.c")):
            obj = tmp_path / f"{tree}_{c.stem}.o"
            subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O0", "-I", str(d / "include"),
                            "-c", str(c), "-o", str(obj)], check=True)
            u = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()
            und[c.name] = {s for s in u if s not in ("U", "w")}
            nm = subprocess.run(["nm", "-g", "--defined-only", str(obj)], capture_output=True, text=True, check=True)
            defined |= {line.split()[-1] for line in nm.stdout.splitlines() if line.strip()}
        for name, syms in und.items():  # a call into another source of the same export is no libm call
            assert syms - defined <= allowed, (name, syms - defined - allowed)
    # the hop's timed re-engagement (no golden vectors: the CLI's default is the touchdown) compiles too
    d = trees["skippy2d"]
    subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-DSKIPPY_HOP_REENGAGE_TIME=1",
                    "-I", str(d / "include"), "-c", str(d / "src" / "skippy_hop.c"), "-o", str(tmp_path / "t.o")],
                   check=True)


@pytest.mark.parametrize("name", ["skippy2d", "rolling_dp_hw"])
def test_header_and_json_agree(trees, name):
    """Every #define and array of skippy_design.h equals float32 of the JSON's float64 value (ints
    exactly), the two name the same constants, and SKIPPY_MODEL_SHA256 is the model file's sha256.
    Compared against: the JSON (written from the same float64 numbers) and hashlib."""
    d = trees[name]
    text = (d / "include" / "skippy_design.h").read_text()
    doc = json.loads((d / "skippy_design.json").read_text())
    h = parse_header(text)
    consts, arrays = doc["constants"], doc["arrays"]
    marker = f"SKIPPY_KIND_{doc['model']['kind'].upper()}"  # 1: the #if switch of the sources
    assert h.pop(marker) == 1
    assert set(consts) | set(arrays) | {f"{a}_LEN" for a in arrays} == set(h)
    for k, c in consts.items():
        v = c["value"]
        if isinstance(v, int):
            assert h[k] == v, k
        else:
            assert h[k] == float(np.float32(v)), (k, h[k], v)
        assert c["unit"] is not None and c["source"], k
    for k, a in arrays.items():
        assert h[k] == [float(np.float32(x)) for x in a["value"]]
        assert h[f"{k}_LEN"] == len(a["value"])
    src = Path(doc["model"]["source"])
    sha = hashlib.sha256(src.read_bytes()).hexdigest()
    assert doc["model_sha256"] == sha and f'#define SKIPPY_MODEL_SHA256 "{sha}"' in text
    assert re.search(r'#define SKIPPY_JAX_VERSION "[0-9.]+"', text)
    assert text.count("#include") == 0 or set(re.findall(r"#include\s*(\S+)", text)) <= {"<stdint.h>"}


def test_exported_values(trees):
    """The numbers come from the model file that was exported (the design.toml's 4 mm toe) and
    the derived constants match closed forms computed here independently: the gear 2 pi/lead,
    alpha1 = -2/lambda23, alpha2 = 1/lambda23^2 (4.19 with lambda2 = lambda3), the Butterworth
    from scipy.signal.butter directly, the acausal filter's a = exp(-dt/Tc*). All to float32."""
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    sk = parse_header((trees["skippy2d"] / "include" / "skippy_design.h").read_text())
    dp = parse_header((trees["rolling_dp_hw"] / "include" / "skippy_design.h").read_text())
    assert sk["SKIPPY_CONTACT_RADIUS"] == f32(0.004)
    assert sk["SKIPPY_KIND_SKIPPY2D"] == 1 and dp["SKIPPY_KIND_DOUBLE_PENDULUM"] == 1
    assert sk["SKIPPY_CTRL_GEAR"] == f32(2 * math.pi / 0.004)
    assert sk["SKIPPY_CONTROL_LAMBDA4"] == f32(-6.0) and dp["SKIPPY_CONTROL_LAMBDA4"] == f32(-14.0)
    for h in (sk, dp):
        l23 = h["SKIPPY_CTRL_LAMBDA23"]
        assert h["SKIPPY_CTRL_ALPHA1"] == pytest.approx(-2.0 / l23, rel=1e-6)
        assert h["SKIPPY_CTRL_ALPHA2"] == pytest.approx(1.0 / l23**2, rel=1e-6)
        assert h["SKIPPY_CTRL_AF_A"] == pytest.approx(math.exp(-1e-3 / h["SKIPPY_CTRL_TC"]), rel=1e-6)
        b, a = scipy.signal.butter(2, 400.0 / (2 * math.pi), fs=5000.0)
        for i, k in enumerate(("B0", "B1", "B2")):
            assert h[f"SKIPPY_CTRL_BW_{k}"] == f32(b[i])
        assert (h["SKIPPY_CTRL_BW_A1"], h["SKIPPY_CTRL_BW_A2"]) == (f32(a[1]), f32(a[2]))
        assert h["SKIPPY_CTRL_SERVO_RATE"] == 5000.0 and h["SKIPPY_CTRL_CONTROL_RATE"] == 1000.0
    assert sk["SKIPPY_SPRINGS_MAIN_N"] == 4 and sk["SKIPPY_HOP_PROFILE_LEN"] == 11
    assert dp["SKIPPY_CTRL_TC"] == pytest.approx(0.192, abs=5e-4)  # Sec. 6.1.6: Tc* = 0.192 s
    assert "SKIPPY_KINE_D05" in sk and "SKIPPY_KINE_D05" not in dp
    assert not (trees["rolling_dp_hw"] / "src" / "skippy_kin.c").exists()
    assert (trees["rolling_dp_hw"] / "src" / "skippy_dp.c").exists()
    assert dp["SKIPPY_CTRL_DP_CONTACT_R"] == f32(0.03) and dp["SKIPPY_CTRL_DP_C1Y"] == f32(0.22)


def test_golden_kinematics_rows(trees):
    """The hopper_gq golden rows are random states over the nut's travel, its two end stops
    exactly, the wider range where the loops close up to 1 mm from its ends, and q10 outside it
    (flag 0); most are consistent (the dependents equal hopper_gq's own solution to float32)."""
    doc = json.loads((trees["skippy2d"] / "skippy_design.json").read_text())
    c = doc["constants"]
    data = np.loadtxt(trees["skippy2d"] / "golden" / "hopper_gq.csv", delimiter=",", skiprows=1)
    assert data.shape == (data.shape[0], 101) and data.shape[0] >= 200
    q10, valid = data[:, 9], data[:, 20]
    lo, hi = c["SKIPPY_KINE_Q10_VALID_LO"]["value"], c["SKIPPY_KINE_Q10_VALID_HI"]["value"]
    qmin, qmax = c["SKIPPY_KINE_Q10_MIN"]["value"], c["SKIPPY_KINE_Q10_MAX"]["value"]
    assert np.all(valid == ((q10 > lo) & (q10 < hi)))
    assert (valid == 0).sum() >= 4
    for edge in (qmin, qmax):
        assert np.any(np.abs(q10 - edge) < 1e-8)
    assert q10[valid == 1].min() < lo + 2e-3 and q10[valid == 1].max() > hi - 2e-3
    inside = (q10 >= qmin) & (q10 <= qmax)
    assert inside.sum() >= 180 and np.ptp(q10[inside]) > 0.9 * (qmax - qmin)
    dep = [2, 5, 6, 7, 8]
    consistent = np.all(np.abs(data[:, dep] - data[:, [21 + i for i in dep]]) < 1e-6, axis=1) & (valid == 1)
    assert consistent.sum() >= 150


def test_golden_spring_feedforward_follows_its_formula(trees):
    """The series-elastic feed-forward's golden rows (skippy.control.spring_feedforward, the
    balance controller's own step, forced on: the exported design has rigid links, so its header
    says SKIPPY_CTRL_SPRING_FF 0 and skippy_ff.c returns 0, which `make test` checks) against the
    closed form of its docstring, from the exported constants: nothing fed for N_HOLD periods
    after the start and the landing's restart, nor in the flight; elsewhere dw = G (F_k - F_k-1)
    / (h k(L_k)) with F the low-passed force F_k = F_k-1 + alpha (F_law - F_k-1), k the springs'
    stiffness (physics.springs, float64: 1e-12 relative for F, 1e-9 for dw, a difference of
    nearby forces, ~1e-4 of them). The stiffness table's
    samples against physics.springs.stiffness at their own lengths (the header's float32
    rounding: 1e-7)."""
    from skippy_jax.physics import springs as sp
    from skippy_jax.skippy import plant as SP
    import skippy_jax as sj

    doc = json.loads((trees["skippy2d"] / "skippy_design.json").read_text())
    c = {k: v["value"] for k, v in doc["constants"].items()}
    d = np.loadtxt(trees["skippy2d"] / "golden" / "spring_ff.csv", delimiter=",", skiprows=1)
    F_law, L, active, restart, F, dw = d[:, 0], d[:, 1], d[:, 2] > 0.5, d[:, 3] > 0.5, d[:, 5], d[:, 6]
    # the inputs are float32 values written in their shortest float32 form: back to those exactly
    F_law, L = (x.astype(np.float32).astype(np.float64) for x in (F_law, L))
    assert c["SKIPPY_CTRL_SPRING_FF"] == 0 and c["SKIPPY_CTRL_SPRING_FF_N_HOLD"] == 20
    h, nh = c["SKIPPY_SIM_CONTROL_DT"], c["SKIPPY_CTRL_SPRING_FF_N_HOLD"]
    k_r = int(np.flatnonzero(restart)[0])
    held = np.zeros(len(dw), bool)
    held[:nh] = True
    held[k_r:k_r + nh] = True
    fed = active & ~held
    assert np.all(dw[~fed] == 0.0) and np.all(dw[fed] != 0.0) and (~active).sum() == 50
    alpha = h / (c["SKIPPY_CTRL_SPRING_FF_T"] + h)
    np.testing.assert_allclose(F[1:][fed[1:]], (F[:-1] + alpha * (F_law[1:] - F[:-1]))[fed[1:]], rtol=1e-12)
    np.testing.assert_array_equal(F[held], F_law[held])
    p = sj.load(str(trees["design"]))
    k = np.asarray(sp.stiffness(SP.main_spring(p), L))
    np.testing.assert_allclose(dw[1:][fed[1:]], (c["SKIPPY_CTRL_GEAR"] * np.diff(F) / (h * k[1:]))[fed[1:]], rtol=1e-9)
    Lg = np.linspace(c["SKIPPY_CTRL_SPRING_K_LO"], c["SKIPPY_CTRL_SPRING_K_HI"], len(doc["arrays"]["SKIPPY_CTRL_SPRING_K"]["value"]))
    np.testing.assert_allclose(doc["arrays"]["SKIPPY_CTRL_SPRING_K"]["value"], np.asarray(sp.stiffness(SP.main_spring(p), Lg)),
                               rtol=1e-6)
    assert 0 < c["SKIPPY_CTRL_SPRING_K_TABLE_ERR"] < 2e-3


def test_golden_hop_phases_follow_the_schedule(trees):
    """The phase machine's golden phases (skippy_loop's own phase_step and phase_after_period on scripted signals) switch where the
    schedule says, computed here from the exported times: balance until t_balance, the push for
    t_push, off until the first period after the flight with the toe below the touch height,
    landing (off again while the scripted bounce is above the lift height), the controller on
    t_land after the first touchdown. Compared against: that closed form."""
    c = {k: v["value"] for k, v in json.loads((trees["skippy2d"] / "skippy_design.json").read_text())["constants"].items()}
    d = np.loadtxt(trees["skippy2d"] / "golden" / "hop_phase.csv", delimiter=",", skiprows=1)
    toe, toe_max_prev, phase, restart = d[:, 0], d[:, 1], d[:, 6].astype(int), d[:, 8]
    h = c["SKIPPY_SIM_CONTROL_DT"]
    k_b = round(c["SKIPPY_CTRL_HOP_T_BALANCE"] / h)
    k_e = k_b + round(c["SKIPPY_HOP_T_PUSH"] / h)
    k = np.arange(len(phase))
    assert np.all(phase[:k_b] == 0) and np.all(phase[k_b:k_e] == 1)
    lifted = np.flatnonzero((k > k_b) & (toe_max_prev > c["SKIPPY_CTRL_HOP_LIFT_HEIGHT"]))[0]
    k_td = np.flatnonzero((k >= lifted) & (toe < c["SKIPPY_CTRL_HOP_TOUCH_HEIGHT"]))[0]
    k_on = k_td + math.ceil(c["SKIPPY_CTRL_HOP_T_LAND"] / h - 1e-6)
    assert np.all(phase[k_e:k_td] == 2) and phase[k_td] == 4
    assert np.all(phase[k_on:] == 3) and np.flatnonzero(restart).tolist() == [k_on]
    assert set(phase[k_td:k_on]) == {2, 4}  # the bounce: off while flying, landing otherwise
    assert c["SKIPPY_CTRL_HOP_K_BALANCE"] == k_b and c["SKIPPY_CTRL_HOP_K_PUSH_END"] == k_e
    # the foot placement (the shipped rigid hop has it on): from the first period whose previous
    # period's toe rose above the lift height (phase_after_period marks the flight at a period's
    # end) to the first touchdown, and only then, the servo tracks -FLIGHT_GAIN (cx - FLIGHT_CX) on the scripted cx input (column 14);
    # float32 inputs, so 1e-6 m/s (the C test's tolerance)
    placing, nut, cx, servo = d[:, 15], d[:, 12], d[:, 14], d[:, 9]
    assert c["SKIPPY_CTRL_HOP_FLIGHT_GAIN"] > 0
    assert np.flatnonzero(placing).tolist() == list(range(lifted, k_td))
    want = -c["SKIPPY_CTRL_HOP_FLIGHT_GAIN"] * (cx - c["SKIPPY_CTRL_HOP_FLIGHT_CX"])
    np.testing.assert_allclose(nut[placing == 1], want[placing == 1], atol=1e-6)
    assert np.all(servo[placing == 1] == 1)


BAD_MODELS = {
    "nan": ("rolling_dp_hw", lambda t: t.replace("radius = 0.03 ", "radius = nan "), "not finite"),
    "kind": ("rolling_dp_hw", lambda t: t.replace('kind = "double_pendulum"', 'kind = "tricycle"'), "kind"),
    "not_toml": (None, lambda t: "this is not a model file\n[[[", "not valid TOML"),
    "other_toml": (None, lambda t: (ROOT / "pyproject.toml").read_text(), "kind = None is unknown"),
    "binary": (None, None, "not a model file"),
}


@pytest.mark.parametrize("case", sorted(BAD_MODELS))
def test_bad_model_exits_2_and_writes_nothing(tmp_path, capsys, case):
    """A NaN value, an unknown kind, a file that is not TOML, a TOML file that is not a model (the
    project's pyproject.toml), a binary file: one `skippy: error:`
    line, exit status 2, no output directory (checked before any computation)."""
    base, edit, words = BAD_MODELS[case]
    f = tmp_path / "model.toml"
    if base is None and edit is None:
        f.write_bytes(bytes(range(256)) * 4)
    elif base is None:
        f.write_text(edit(""))
    else:
        f.write_text(edit((ROOT / "models" / f"{base}.toml").read_text()))
    out = tmp_path / "out"
    assert main(["export", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skippy: error:") and words in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["model.toml"]


def test_bad_out_exits_2_and_writes_nothing(tmp_path, capsys):
    """An --out under a regular file (unwritable) and an --out that is a non-empty directory not
    made by an earlier export: exit 2, `skippy: error:`, nothing written or removed."""
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    assert main(["export", "rolling_dp_hw", "--out", str(blocker / "sub")]) == 2
    assert "skippy: error:" in capsys.readouterr().err
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "notes.md").write_text("mine")
    assert main(["export", "rolling_dp_hw", "--out", str(keep)]) == 2
    assert "not an earlier export" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "keep"]
    assert [p.name for p in keep.iterdir()] == ["notes.md"] and blocker.read_text() == "x"


def test_reexport_into_an_earlier_export_replaces_it(trees, tmp_path):
    """Exporting into the folder of an earlier export (it holds skippy_design.json) replaces it
    whole: a file the earlier export had and the new one does not write is gone, every file the
    new export writes is there with the same bytes as the earlier export's (the same model: the
    export is deterministic), and nothing is left beside the folder (no temporary folder).
    Compared against: a copy of the fixture's export of rolling_dp_hw, byte for byte."""
    src = trees["rolling_dp_hw"]
    d = tmp_path / "earlier"
    shutil.copytree(src, d)
    (d / "stale_from_an_older_version.txt").write_text("old")
    assert main(["export", "rolling_dp_hw", "--out", str(d)]) == 0
    files = sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())
    # the export's files: the fixture's folder less what `make test` built there (test_golden)
    ref = sorted(p.relative_to(src).as_posix() for p in src.rglob("*") if p.is_file()
                 and p.relative_to(src).as_posix() != "test_golden")
    assert "stale_from_an_older_version.txt" not in files and "test_golden" not in files
    assert files == ref
    for f in ref:
        assert (d / f).read_bytes() == (src / f).read_bytes(), f
    assert sorted(p.name for p in tmp_path.iterdir()) == ["earlier"]
