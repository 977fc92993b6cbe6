"""Bad input, inventoried (issue 11, deliverable 5): every case is refused the same way.

Each row of :data:`CLI` is one ``skippy ...`` command line run in-process through
``skippy_jax.app.cli.main`` (no subprocess: the whole table runs in seconds); each row of
:data:`API` one library call. What is checked, for every row, against the contract of DESIGN.md
("exit status 2 and one ``skippy: error: ...`` line for every bad input, before anything is
compiled; every ``--out`` is written to a temporary folder and renamed at the end"):

* the CLI returns 2 and stderr's last line starts with ``skippy: error:`` (the API raises
  ``ParamError``), with no traceback;
* the message holds the row's words: the key or option, the value, the unit and the valid range
  where the input has them (a syntax error has no range: it names the file and the line);
* nothing is written: the row's ``--out`` (or ``--xml``) does not exist afterwards and no
  temporary sibling (``.NAME.*``) is left in its folder;
* nothing is compiled: zero XLA compilations during the call (conftest.CompileCounter, JAX's
  public monitoring events); the two Gv = 0 rows are the exception: Gv (6.28) is itself computed
  by MJX, so there the check's own small programs compile, and the test asserts instead that the
  rollout (dp.loop.run) is never reached.

No tolerances: exact exit codes, substrings, file existence and compile counts.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

import skippy_jax as sj
from skippy_jax.app import cli
from skippy_jax.params import ParamError

ROOT = Path(__file__).resolve().parent.parent


def _dump(d: dict) -> str:
    """A model dict as TOML (numbers, strings, bools, lists; one level of sections)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if v != v else ("inf" if v > 0 else "-inf")
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    top = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    secs = [f"\n[{k}]\n" + "\n".join(f"{kk} = {val(vv)}" for kk, vv in v.items()) for k, v in d.items()
            if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(secs) + "\n"


def _edited(name, edits=(), delete=()):
    d = tomllib.loads((ROOT / "models" / f"{name}.toml").read_text())
    for key, v in edits:
        if "." in key:
            s, k = key.split(".", 1)
            d.setdefault(s, {})[k] = v
        else:
            d[key] = v
    for key in delete:
        s, k = key.split(".", 1)
        del d[s][k]
    return _dump(d)


# files a row can name as {NAME}: (file name, text or bytes)
FILES = {
    "syntax": ("syntax.toml", 'machine = "idp"\nkind = "double_pendulum"\n[body1\nmass = 1.0\n'),
    "kind": ("kind.toml", _edited("idp", [("kind", "tricycle")])),
    "unknown_key": ("unknown_key.toml", _edited("idp", [("body1.colour", 1.0)])),
    "unknown_top": ("unknown_top.toml", _edited("idp", [("colour", 3.0)])),
    "wrong_type": ("wrong_type.toml", _edited("rolling_dp", [("body2.mass", "heavy")])),
    "wrong_unit": ("wrong_unit.toml", _edited("rolling_dp", [("contact.radius", "28 mm")])),
    "out_of_range": ("out_of_range.toml", _edited("rolling_dp", [("body1.mass", -1.0)])),
    "nan": ("nan.toml", _edited("idp", [("body1.inertia", float("nan"))])),
    "inf": ("inf.toml", _edited("rwp", [("sim.dt", float("inf"))])),
    "neg_inf": ("neg_inf.toml", _edited("idp", [("control.lambda4", float("-inf"))])),
    "missing": ("missing.toml", _edited("rolling_dp", delete=["body2.com_y"])),
    "geometry_dp": ("geometry_dp.toml", _edited("rolling_dp", [("contact.radius", 0.3)])),
    "geometry_skippy": ("geometry_skippy.toml", _edited("skippy2d", [("kine.q10_max", 0.3)])),
    "bar4": ("bar4.toml", _edited("skippy2d", [("kine.bar4_Bmin", 3.0)])),
    "profile_batt": ("profile_batt.toml", _edited("skippy2d", [("hop.profile", [5.0, 30.0, 2.0])])),
    "int_key": ("int_key.toml", _edited("skippy2d", [("springs.main_n", 2.5)])),
    "skippy_design": ("design.toml", _edited("skippy2d")),
    "json_model": ("skippy_design.json", '{"constants": {"SKIPPY_CTRL_TC": {"value": 0.3}}}\n'),
    "binary": ("binary.toml", b"\xff\xfe\x00\x81binary"),
    "csv_missing_col": ("c1.csv", "t,x\n0,0\n1,0\n"),
    "csv_one_col": ("c2.csv", "t\n0\n0.1\n"),
    "csv_empty": ("c3.csv", ""),
    "csv_header_only": ("c4.csv", "t,q\n"),
    "csv_duplicate": ("c5.csv", "t,q\n0,0\n0.1,0\n0.1,0.2\n"),
    "csv_decreasing": ("c6.csv", "t,q\n0,0\n0.1,0\n0.05,0.2\n"),
    "csv_nan": ("c7.csv", "t,q\n0,0\n0.1,nan\n0.2,0\n"),
    "csv_start": ("c8.csv", "t,q\n0.5,0\n1.0,0\n"),
    "csv_text": ("c9.csv", "t,q\n0,0\n0.1,abc\n"),
    "prof_header": ("p1.csv", "volts\n5\n6\n"),
    "prof_empty": ("p2.csv", ""),
    "prof_nan": ("p3.csv", "V\n5\nnan\n6\n"),
    "prof_batt": ("p4.csv", "V\n5\n30\n2\n"),
    "prof_short": ("p5.csv", "V\n5\n"),
    "a_file": ("a_file.txt", "not a folder\n"),
    "not_export": ("not_export/notes.txt", "a user's notes\n"),
}

DP = "models/rolling_dp.toml"
SK = "models/skippy2d.toml"
SIM = ["simulate", DP, "--command", "hold", "--quiet"]
GV_CHECK = "gv"  # rows refused by dp.control.check_can_balance: Gv (6.28) is computed by MJX, so that check
# compiles its own small programs (the tree's put_model, the Gv evaluation); what must not happen
# is the rollout: the test replaces dp.loop.run by a function that fails if it is reached
HOP = ["simulate", SK, "--command", "hop", "--quiet"]

# (id, argv without --out, words the error must name, out flag) -- {NAME} a file of FILES, {OUT} the --out
CLI = [
    # --- model files ---------------------------------------------------------------------------------
    ("toml syntax", ["info", "{syntax}"], ["syntax.toml", "not valid TOML", "line 3"]),
    ("wrong kind", ["info", "{kind}"], ["kind", "'tricycle'", "double_pendulum", "skippy2d"]),
    ("unknown key", ["info", "{unknown_key}"], ["body1.colour", "unknown key", "known keys"]),
    ("unknown top-level key", ["info", "{unknown_top}"], ["colour", "unknown"]),
    ("wrong type", ["info", "{wrong_type}"], ["body2.mass", "'heavy'", "wrong type", "kg", "> 0"]),
    ("wrong unit (a string with a unit)", ["info", "{wrong_unit}"], ["contact.radius", "'28 mm'", " m", ">= 0"]),
    ("out of range", ["info", "{out_of_range}"], ["body1.mass", "-1.0", "kg", "> 0"]),
    ("NaN", ["info", "{nan}"], ["body1.inertia", "nan", "kg m^2", "not finite", "> 0"]),
    ("inf", ["info", "{inf}"], ["sim.dt", "inf", " s", "not finite", "<= 0.01"]),
    ("-inf", ["simulate", "{neg_inf}", "--command", "hold"], ["control.lambda4", "-inf", "1/s", "< 0"]),
    ("missing required key", ["info", "{missing}"], ["body2.com_y", "required", " m"]),
    ("impossible geometry (DP)", ["info", "{geometry_dp}"], ["contact.radius", "0.3", " m", "<= 0.28"]),
    ("impossible geometry (Skippy triangle)", ["info", "{geometry_skippy}"],
     ["kine.q10_max", "0.3", " m", "triangle", "< 0.15"]),
    ("impossible geometry (4-bar limits)", ["info", "{bar4}"], ["kine.bar4_Bmin", "3.0", "rad", "kine.bar4_Bmax"]),
    ("profile beyond the battery (model)", ["info", "{profile_batt}"], ["hop.profile[1]", "30", "V", "<= 24"]),
    ("integer key", ["info", "{int_key}"], ["springs.main_n", "2.5", "integer", ">= 1"]),
    ("Gv = 0 design", SIM + ["--set", "contact.radius=0.10553"],
     ["physically unable to balance", "Gv", "contact.radius", "0.10553", " m", "|Gv| >= 2e-5 m"], GV_CHECK),
    ("Gv = 0 design in a sweep", SIM + ["--sweep", "contact.radius=0,0.10553"], ["physically unable to balance"],
     GV_CHECK),
    ("design file of another kind (skippy2d for a DP command)", ["simulate", "{skippy_design}", "--command", "ch5"],
     ["--command", "'ch5'", "hop", "balance"]),
    ("design file of another kind (objective)", ["optimise", "{skippy_design}", "--objective", "tracking"],
     ["--objective tracking", "double_pendulum", "skippy2d"]),
    ("an export's JSON as MODEL", ["info", "{json_model}"], ["skippy_design.json", "not valid TOML"]),
    ("a binary file as MODEL", ["info", "{binary}"], ["binary.toml", "not a model file"]),
    ("a folder as MODEL", ["info", "{DIR}"], ["not a model file"]),
    ("no such model", ["info", "nope"], ["'nope'", "not found", "rolling_dp"]),
    # --- CSV commands and profiles -------------------------------------------------------------------
    ("CSV missing column", ["simulate", DP, "--command", "{csv_missing_col}"], ["c1.csv", "'t,q'", "t,x"]),
    ("CSV one column", ["simulate", DP, "--command", "{csv_one_col}"], ["c2.csv", "missing column 'q'"]),
    ("CSV empty", ["simulate", DP, "--command", "{csv_empty}"], ["c3.csv", "empty file", "'t,q'"]),
    ("CSV header only", ["simulate", DP, "--command", "{csv_header_only}"], ["c4.csv", "0 data row", "at least 2"]),
    ("CSV duplicate times", ["simulate", DP, "--command", "{csv_duplicate}"],
     ["c5.csv:4", "duplicate time", "t = 0.1 s"]),
    ("CSV decreasing times", ["simulate", DP, "--command", "{csv_decreasing}"],
     ["c6.csv:4", "decreasing time", "t = 0.05 s"]),
    ("CSV NaN", ["simulate", DP, "--command", "{csv_nan}"], ["c7.csv:3", "NaN", "q = nan"]),
    ("CSV not from 0", ["simulate", DP, "--command", "{csv_start}"], ["c8.csv:2", "start at 0 s", "0.5 s"]),
    ("CSV text for a number", ["simulate", DP, "--command", "{csv_text}"], ["c9.csv:3", "not a number", "abc"]),
    ("missing CSV", ["simulate", DP, "--command", "gone.csv"], ["gone.csv", "not found", "'t,q'"]),
    ("profile without header V", HOP + ["--profile", "{prof_header}"], ["--profile", "p1.csv", "header line 'V'"]),
    ("profile empty", HOP + ["--profile", "{prof_empty}"], ["--profile", "p2.csv", "'V'"]),
    ("profile NaN", HOP + ["--profile", "{prof_nan}"], ["--profile", "p3.csv", "finite"]),
    ("profile beyond the battery", HOP + ["--profile", "{prof_batt}"], ["--profile", "30", "motor.battery", "24 V"]),
    ("profile of one sample", HOP + ["--profile", "{prof_short}"], ["--profile", ">= 2", "got 1"]),
    # --- options -----------------------------------------------------------------------------------
    ("conflicting: --sweep on skippy2d", HOP + ["--sweep", "contact.radius=0,0.01"], ["--sweep", "skippy2d"]),
    ("conflicting: --profile on a DP model", SIM + ["--profile", "{prof_batt}"], ["--profile", "skippy2d options"]),
    ("conflicting: --reengage time with --landing yield", HOP + ["--reengage", "time", "--landing", "yield"],
     ["--landing yield", "--reengage touchdown"]),
    ("conflicting: skippy2d on the ideal plant", HOP + ["--plant", "ideal"], ["--plant mjx"]),
    ("conflicting: sweep lengths", SIM + ["--sweep", "contact.radius=0,0.02", "--sweep", "control.lambda4=-20"],
     ["--sweep", "same number of values", "[1, 2]"]),
    ("out of range: --imu-latency", SIM + ["--imu-latency", "50"], ["--imu-latency", "50", "ms", "<= 20"]),
    ("out of range: --cx-offset", HOP + ["--cx-offset", "0.5"], ["--cx-offset", "0.5", "m", "0.02"]),
    ("out of range: --duration", HOP + ["--duration", "0.2"], ["--duration", "0.2", "s", ">= 1"]),
    ("out of range: --steps", ["optimise", DP, "--objective", "tracking", "--command", "hold", "--steps", "0"],
     ["--steps", "0", ">= 1"]),
    ("out of range: --max-torque", ["optimise", DP, "--objective", "tracking", "--command", "hold",
                                    "--max-torque", "-1"], ["--max-torque", "-1", "N m", "> 0"]),
    ("out of range: --vary bounds", ["optimise", DP, "--objective", "tracking", "--command", "hold",
                                     "--vary", "contact.radius=0:5"], ["contact.radius", "5", " m", "0.28"]),
    ("out of range: --set", ["export", DP, "--set", "body1.mass=0"], ["body1.mass", "0", "kg", "> 0"]),
    ("unknown option", SIM + ["--frobnicate"], ["unrecognized arguments", "--frobnicate"]),
    ("unknown choice", SIM + ["--plant", "foo"], ["--plant", "'foo'", "'ideal'", "'mjx'"]),
    ("wrong option type", ["optimise", DP, "--objective", "tracking", "--steps", "many"],
     ["--steps", "invalid int value", "'many'"]),
    ("unknown command name", ["simulate", DP, "--command", "ch9"], ["--command", "'ch9'", "ch4", "'t,q'"]),
    ("unknown objective", ["optimise", DP, "--objective", "fastest"], ["--objective", "'fastest'", "tracking"]),
    ("unknown --vary key", ["optimise", DP, "--objective", "tracking", "--command", "hold", "--vary", "body1.colour"],
     ["body1.colour"]),
    ("cem on another objective", ["optimise", DP, "--objective", "tracking", "--command", "hold", "--optimizer", "cem"],
     ["--optimizer cem", "hop", "tracking", "adam or lbfgs"]),
    ("cem with another key varied", ["optimise", SK, "--objective", "hop", "--optimizer", "cem",
                                     "--vary", "springs.ankle_F25"], ["--optimizer cem", "hop.profile", "springs.ankle_F25"]),
    ("cem with starts", ["optimise", SK, "--objective", "hop", "--optimizer", "cem", "--starts", "2"],
     ["--starts 2", "--cem-samples"]),
    ("--cem-samples without cem", ["optimise", SK, "--objective", "hop", "--cem-samples", "16"],
     ["--cem-samples 16", "--optimizer cem"]),
    ("out of range: --cem-samples", ["optimise", SK, "--objective", "hop", "--optimizer", "cem", "--cem-samples", "2"],
     ["--cem-samples", "2", ">= 4"]),
    ("unknown --set key", ["info", DP, "--set", "contact.raduis=0.04"], ["contact.raduis", "unknown key"]),
    ("malformed --set", ["info", DP, "--set", "contact.radius"], ["--set", "key=value"]),
    ("malformed --sweep", SIM + ["--sweep", "contact.radius=a,b"], ["--sweep", "numbers"]),
    ("unknown reproduce part", ["reproduce", "ch9"], ["'ch9'", "ch4", "tables"]),
    ("unknown bench group", ["bench", "--groups", "gpu"], ["--groups", "gpu", "unknown", "dp, skippy"]),
    ("missing required option", ["simulate", DP], ["--command", "--out"]),
    # --- --out ---------------------------------------------------------------------------------------
    ("--out under a file", SIM + ["--out", "{a_file}/run"], ["--out", "not writable", "a_file.txt"]),
    ("--out is a file", ["info", DP, "--out", "{a_file}"], ["--out", "a_file.txt", "not a directory"]),
    ("export --out under a file", ["export", DP, "--out", "{a_file}/fw"], ["--out", "not writable"]),
    ("export into a folder that is not an export", ["export", DP, "--out", "{DIR}/not_export"],
     ["--out", "not_export", "not an earlier export"]),
    ("optimise --out under a file", ["optimise", DP, "--objective", "tracking", "--command", "hold",
                                     "--out", "{a_file}/opt"], ["--out", "not writable"]),
    ("model --xml under a file", ["model", DP, "--xml", "{a_file}/m.xml"], ["--xml", "a_file.txt", "not a directory"]),
]


def _materialise(tmp: Path):
    paths = {}
    for key, (name, text) in FILES.items():
        f = tmp / name
        f.parent.mkdir(parents=True, exist_ok=True)
        (f.write_bytes if isinstance(text, bytes) else f.write_text)(text)
        paths[key] = str(f)
    paths["DIR"] = str(tmp)
    return paths


def _snapshot(d: Path):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad_input")
    return tmp, _materialise(tmp)


@pytest.mark.parametrize("row", CLI, ids=[r[0] for r in CLI])
def test_cli_refuses(row, files, capsys, compile_counter, monkeypatch):
    _, argv, words, *tag = row
    tmp, paths = files
    if tag == [GV_CHECK]:
        from skippy_jax.dp import loop

        def rollout(*a, **k):
            raise AssertionError("the rollout was reached")
        monkeypatch.setattr(loop, "run", rollout)
    argv = [a.format(**paths) for a in argv]
    if "--out" not in argv and argv[0] in ("simulate", "export", "optimise", "reproduce") and "--xml" not in argv \
            and row[0] != "missing required option":
        argv += ["--out", str(tmp / "out")]
    before = _snapshot(tmp)
    with compile_counter as c:
        rc = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err)
    assert lines and lines[-1].startswith("skippy: error: "), err
    assert "Traceback" not in err and "Traceback" not in out
    for w in words:
        assert w in lines[-1], (w, lines[-1])
    assert _snapshot(tmp) == before, "something was written"  # no --out, no temporary sibling, no parent
    if tag != [GV_CHECK]:
        assert c.compiles == 0, f"{c.compiles} XLA compilations before the refusal"


def _api_cases():
    from skippy_jax.app import dp_run, skippy_run
    from skippy_jax.signals import commands as cmds

    p = sj.load(DP)
    cmd = cmds.hold(1e-3, duration=0.1)
    return [
        ("load: unknown override", lambda: sj.load(DP, **{"contact.raduis": 0.04}), ["contact.raduis", "unknown key"]),
        ("load: override out of range", lambda: sj.load(DP, **{"contact.radius": 0.5}),
         ["contact.radius", "0.5", " m", "<= 0.28"]),
        ("load: NaN override", lambda: sj.load(DP, **{"body1.mass": float("nan")}), ["body1.mass", "nan", "not finite"]),
        ("Params.set: unknown key", lambda: p.set("body1.colour", 1.0), ["body1.colour", "unknown key"]),
        ("Params.set: out of range", lambda: p.set("body1.mass", -2.0), ["body1.mass", "-2.0", "kg", "> 0"]),
        ("Params.set: NaN", lambda: p.set("contact.slope", float("nan")), ["contact.slope", "nan", "rad", "not finite"]),
        ("Params.set: wrong type", lambda: p.set("contact.radius", "big"), ["contact.radius", "'big'", "wrong type"]),
        ("Params.set: no section", lambda: p.set("radius", 0.1), ["'radius'", "dotted key"]),
        # cross-key geometry (each key in its own range, the combination impossible)
        ("Params.set: hip stop past q10_ref", lambda: sj.load(SK).set("kine.q10_min", 0.09),
         ["kine.q10_min = 0.09", "hop.q10_ref = 0.048", " m", "> 0.09"]),
        ("Params.set: battery below the profile", lambda: sj.load(SK).set("motor.battery", 5.0),
         ["motor.battery = 5.0", "hop.profile[0]", " V", ">= -5 and <= 5"]),
        ("Params.set: circle above joint 2", lambda: p.set("contact.radius", 0.3),
         ["contact.radius = 0.3", " m", "<= 0.28", "joint 2 would lie below"]),
        ("commands: unknown name", lambda: cmds.get_command("ch9", 1e-3), ["'ch9'", "ch4"]),
        ("commands: bad dt", lambda: cmds.ch5(0.0), ["dt", "0.0", " s", "> 0"]),
        ("commands: bad rise", lambda: cmds.smooth_step(1e-3, rise=0.0), ["rise", "0.0", " s", "> 0"]),
        ("commands: CSV dt", lambda: cmds.load_csv(ROOT / "README.md", -1.0), ["dt", "-1.0", " s", "> 0"]),
        ("dp run: unknown actuation", lambda: dp_run.run(p, cmd, actuation="magnetic"), ["'magnetic'", "torque", "motor"]),
        ("dp run: latency out of range", lambda: dp_run.run(p, cmd, imu_latency_ms=-1.0),
         ["--imu-latency", "-1.0", "ms", ">= 0"]),
        ("skippy run: balance duration", lambda: skippy_run.run_balance(sj.load(SK), duration=100.0),
         ["--duration", "100.0", " s", "<= 60"]),
    ]


API_IDS = ["load: unknown override", "load: override out of range", "load: NaN override", "Params.set: unknown key",
           "Params.set: out of range", "Params.set: NaN", "Params.set: wrong type", "Params.set: no section",
           "Params.set: hip stop past q10_ref", "Params.set: battery below the profile",
           "Params.set: circle above joint 2",
           "commands: unknown name", "commands: bad dt", "commands: bad rise", "commands: CSV dt",
           "dp run: unknown actuation", "dp run: latency out of range", "skippy run: balance duration"]


@pytest.mark.parametrize("name", API_IDS)
def test_api_refuses(name, compile_counter):
    cases = {c[0]: c for c in _api_cases()}
    _, call, words = cases[name]
    with compile_counter as c:
        with pytest.raises(ParamError) as e:
            call()
    msg = str(e.value)
    for w in words:
        assert w in msg, (w, msg)
    assert c.compiles == 0, f"{c.compiles} XLA compilations before the refusal"


def test_the_inventory_has_at_least_40_cases():
    """The issue asks for at least 40 bad inputs across the CLI and the API."""
    assert len(CLI) + len(API_IDS) >= 40 and len(CLI) >= 40
    assert sorted(API_IDS) == sorted(c[0] for c in _api_cases())
