"""The ``skippy`` command line.

    skippy info MODEL [--set key=value ...] [--json] [--out DIR]
    skippy model MODEL [--set key=value ...] --xml FILE [--tree]
    skippy simulate MODEL --command NAME|FILE [--plant ideal|mjx] [--controller KIND] [--sweep k=v1,v2] --out DIR
    skippy simulate models/skippy2d.toml --command hop|balance [--reengage touchdown|time] [--cx-offset M] --out DIR
    skippy optimise MODEL --objective NAME [--vary KEY[=LO:HI]]... [--target METRIC=VALUE]... --out DIR
    skippy reproduce ch4|ch5|ch6|ch7|tables --out DIR
    skippy export MODEL [--set key=value ...] --out DIR
    skippy robustness MODEL --command CMD --trials N [--fault NAME=VALUE]... [--seed S] --out DIR

MODEL is a parameter file path or the name of a shipped model (``rolling_dp``). Bad parameters are
reported (key, value, unit, valid range) before anything is compiled, with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from skippy_jax.params import ParamError, load, parse_value, shipped_section


def _overrides(pairs: list[str] | None) -> dict:
    out = {}
    for item in pairs or []:
        if "=" not in item:
            raise ParamError(f"--set {item!r}: expected key=value with a dotted key, e.g. contact.radius=0.04")
        k, v = item.split("=", 1)
        out[k.strip()] = parse_value(v)
    return out


def _load(args):
    return load(args.model, **_overrides(args.set))


def _to_py(x):
    import numpy as np

    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def info_dict(p) -> dict:
    """The ``skippy info`` numbers (DESIGN.md contract keys first)."""
    import jax

    if True:  # the CLI enabled float64 for info (cmd_info): one-off evaluation, printed digits
        p64 = jax.tree_util.tree_map(lambda x: jax.numpy.asarray(x, dtype="float64"), p)
        if p.kind == "double_pendulum":
            from skippy_jax.dp import dynamics as dy
            from skippy_jax.dp.model import build_tree

            tree = build_tree(p64)
            i, rw = jax.jit(lambda pp: (dy.dp_info(tree, pp), dy.rwp_constants(tree, pp)))(p64)
            out = {
                "machine": p.machine,
                "mass": _to_py(i.mass),
                "com": _to_py(i.com),
                "Tc": _to_py(i.Tc),
                "Gv": _to_py(i.Gv),
                "G_omega": _to_py(i.G_omega),
                "lean_q1": _to_py(i.lean_q1),
                "Tc_upright": _to_py(i.Tc_upright),
                "Gv_upright": _to_py(i.Gv_upright),
                "mc": _to_py(i.mc),
                "Y1": _to_py(i.Y1),
                "Y2": _to_py(i.Y2),
                "D": _to_py(i.D),
                "rwp": {"Tc": _to_py(rw.Tc), "G_omega": _to_py(rw.G_omega), "H11": _to_py(rw.H11),
                        "Y1": _to_py(rw.Y1), "Y2": _to_py(rw.Y2)},
                "radius": _to_py(p64.contact.radius),
                "slope": _to_py(p64.contact.slope),
                "units": {"mass": "kg", "com": "m", "Tc": "s", "Gv": "m", "G_omega": "1",
                          "lean_q1": "rad", "mc": "kg m"},
            }
            return out
        if p.kind == "skippy2d":
            from skippy_jax.skippy import info as skippy_info

            return skippy_info.info(p64)
    raise ParamError(f"kind {p.kind!r} has no info")


GV_MIN = 2e-5  # m: below this |Gv| (D = 0, Sec. 6.1.5) the machine cannot balance; the threshold of
# dp/control.py::check_can_balance, which refuses such a design in ``skippy simulate`` (tests check
# that the two agree). rolling_dp: Gv = 0.0218 m at r = 0, 7.2e-6 m at r = 0.1055 m.


def _digits(v, n: int = 6) -> str:
    """A number (or a list of them) to ``n`` significant digits, for people (``--json`` keeps all)."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_digits(x, n) for x in v) + "]"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    return f"{v:.{n}g}"


def info_warnings(out: dict) -> list[str]:
    """Warnings on ``skippy info``'s numbers: |Gv| < GV_MIN (a machine that cannot balance)."""
    gv = out.get("Gv")
    if isinstance(gv, (int, float)) and abs(gv) < GV_MIN:
        return [f"|Gv| = {abs(gv):.3g} m < {GV_MIN:g} m: D = 0 at the balanced reference, the machine is "
                f"physically unable to balance (Sec. 6.1.5); skippy simulate refuses this design "
                f"(contact.radius = {_digits(out.get('radius'))} m)"]
    return []


def cmd_info(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # the application's choice, not the library's
    p = _load(args)
    out = info_dict(p)
    warns = info_warnings(out)
    if p.kind == "double_pendulum":
        out["can_balance"] = not warns
    out["warnings"] = warns
    for w in warns:
        print(f"warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{p.machine} ({p.source})")
        for k in ("mass", "com", "Tc", "Gv", "G_omega", "lean_q1"):
            if k in out:
                print(f"  {k:8s} = {_digits(out[k])}  {out.get('units', {}).get(k, '')}")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        path = Path(args.out, "metrics.json")
        path.write_text(json.dumps(out, indent=2))
        # stdout is the JSON document under --json: say it on stderr then
        print(f"wrote {Path(_shown(args), 'metrics.json')} (all keys, full precision)", file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_model(args) -> int:
    from skippy_jax.app import outdir

    xml_dir = outdir.check_out(Path(args.xml).expanduser().absolute().parent, "--xml")  # refused before building
    if Path(args.xml).is_dir():
        raise ParamError(f"--xml {args.xml!r} is a directory: must be a file path")
    p = _load(args)
    if p.kind == "double_pendulum":
        from skippy_jax.dp.model import plant_xml, tree_xml

        xml = tree_xml(p) if args.tree else plant_xml(p)
    else:
        from skippy_jax.skippy import model as skippy_model

        if args.tree:
            xml = skippy_model.skippy_tree_xml(p)
        else:
            from skippy_jax.skippy import plant as skippy_plant  # the MJX plant with the closed loops (equality constraints)

            xml = skippy_plant.skippy_plant_xml(p)
    import mujoco

    mujoco.MjModel.from_xml_string(xml)  # refuse to write an MJCF MuJoCo cannot load
    xml_dir.mkdir(parents=True, exist_ok=True)
    tmp = xml_dir / f".{Path(args.xml).name}{outdir.TMP_TAG}{os.getpid()}"
    try:
        tmp.write_text(xml)
        os.replace(tmp, args.xml)  # atomic: never a half-written MJCF
    finally:
        tmp.unlink(missing_ok=True)
    print(f"wrote {args.xml} ({'tree' if args.tree else 'plant'} model of {p.machine}); "
          f"view it with: python -m mujoco.viewer --mjcf={args.xml}")
    return 0


def _sweep(items):
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ParamError(f"--sweep {item!r}: expected key=v1,v2,... e.g. contact.radius=0,0.02,0.04")
        k, v = item.split("=", 1)
        vals = [parse_value(x) for x in v.split(",")]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in vals):
            raise ParamError(f"--sweep {k} = {v!r}: values must be numbers")
        out[k.strip()] = [float(x) for x in vals]
    n = {len(v) for v in out.values()}
    if len(n) > 1:
        raise ParamError(f"--sweep: all swept keys need the same number of values, got {sorted(n)}")
    return out


def cmd_simulate(args) -> int:
    p = _load(args)
    sweep = _sweep(args.sweep)
    for k in sweep:  # validate every swept value like a --set, before compiling
        for v in sweep[k]:
            load(args.model, **{**_overrides(args.set), k: v})
    from skippy_jax.app import progress

    prog = progress.RunProgress(f"skippy simulate {p.machine}", progress.enabled(args.quiet))
    try:
        if p.kind == "skippy2d":
            return _simulate_skippy(args, p, prog)
        return _simulate_dp(args, p, sweep, prog)
    finally:
        prog.close()


def _simulate_dp(args, p, sweep, prog) -> int:
    from skippy_jax.app import dp_run as S

    if (args.profile or args.reengage or args.cx_offset or args.duration is not None or args.t_off is not None
            or args.ankle_rate is not None or args.landing is not None or args.t_land is not None
            or args.yield_gain is not None or args.yield_damping is not None):
        raise ParamError("--profile, --reengage, --t-off, --cx-offset, --duration, --ankle-rate, --landing, --t-land, "
                         "--yield-gain and --yield-damping are skippy2d options "
                         f"(model {p.machine!r} is a double pendulum)")
    if args.imu_latency is None:
        args.imu_latency = 0.0
    args.plant = args.plant or "ideal"
    args.actuation = args.actuation or "torque"
    cmd = S.load_command(args.command, float(p.sim.control_dt))
    prog.begin_rollout()
    tr, m, info = S.run(p, cmd, plant=args.plant, controller=args.controller, actuation=args.actuation,
                        sweep=sweep or None, imu_latency_ms=args.imu_latency, imu_offset=args.imu_offset)
    prog.end_rollout()
    md = S.write_outputs(args.out, p, tr, m, info)
    prog.finish()
    keys = ("rms_error", "max_error", "max_abs_torque", "max_abs_voltage", "max_abs_q1", "balanced", "diverged",
            "within_limits")
    print(json.dumps({k: md[k] for k in keys if k in md}))
    print(f"wrote {_shown(args)}/trajectory.npz, metrics.json, tracking.png")
    return 0


def _simulate_skippy(args, p, prog) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # the application's choice (the hop is tuned in float64)
    from skippy_jax.app import skippy_run as K

    if args.command not in K.COMMANDS:  # before reloading in float64 (a design file of another kind)
        raise ParamError(f"--command {args.command!r} is unknown for skippy2d: must be one of "
                         f"{', '.join(K.COMMANDS)}")
    if args.sweep:
        raise ParamError("--sweep is not supported for skippy2d yet (the hop is one rollout)")
    if args.plant not in (None, "mjx") or args.actuation not in (None, "motor") or args.controller:
        raise ParamError("skippy2d runs on --plant mjx with --actuation motor and its own balance "
                         "controller (Sec. 7.4); leave --plant/--actuation/--controller at their defaults")
    p = _load(args)  # reload after enabling float64
    lat = 5.0 if args.imu_latency is None else args.imu_latency
    ankle_rate = (args.ankle_rate or "measured") == "measured"
    prog.begin_rollout()
    if args.command == "hop":
        prof = K.load_profile(args.profile) if args.profile else None
        # None: the model's [hop] value (run_hop / HopConfig.from_params)
        tr, m, info = K.run_hop(p, profile=prof, reengage=args.reengage or "touchdown", t_off=args.t_off,
                                t_total=args.duration, landing=args.landing, t_land=args.t_land, yield_gain=args.yield_gain,
                                yield_damping=args.yield_damping,
                                imu_latency_ms=lat, cx_offset=args.cx_offset, ankle_rate=ankle_rate)
        keys = ("v_takeoff", "vz_liftoff", "apex_ballistic", "apex_measured", "t_touchdown", "flight_time",
                "rebalanced", "fell", "max_toe_after_landing", "max_abs_voltage", "max_abs_voltage_cmd", "max_residual",
                "diverged", "within_limits")
        png = "hop.png"
    elif args.command == "balance":
        tr, m, info = K.run_balance(p, duration=10.0 if args.duration is None else args.duration,
                                    imu_latency_ms=lat, cx_offset=args.cx_offset, ankle_rate=ankle_rate)
        keys = ("balanced", "diverged", "within_limits", "max_q4_error", "max_residual", "max_abs_voltage",
                "max_abs_voltage_cmd", "final_cxo",
                "final_cx_error",
                "final_q10_error")
        png = "balance.png"
    else:
        raise ParamError(f"--command {args.command!r} is unknown for skippy2d: must be one of "
                         f"{', '.join(K.COMMANDS)}")
    prog.end_rollout()
    md = K.write_outputs(args.out, p, tr, m, info)
    prog.finish()
    print(json.dumps({k: md[k] for k in keys}))
    print(f"wrote {_shown(args)}/trajectory.npz, metrics.json, {png}")
    return 0


def cmd_export(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # the application's choice: float64 golden vectors
    from skippy_jax.app.export import export

    doc = export(args.model, args.out, _overrides(args.set))
    rows = ", ".join(f"{k} {v['rows']}" for k, v in doc["golden"].items())
    print(f"wrote {args.out}: include/skippy_design.h ({len(doc['constants'])} constants, "
          f"{len(doc['arrays'])} arrays), skippy_design.json, src/, golden/ ({rows} rows), "
          f"test_golden.c, Makefile; run: make -C {args.out} test")
    return 0


def cmd_robustness(args) -> int:
    """``skippy robustness``: Monte Carlo under thesis Ch. 3's faults (skippy_jax.app.robustness);
    the faults, trials and seed are checked before anything compiles."""
    import jax

    from skippy_jax.app import progress
    from skippy_jax.app import robustness as R

    p = _load(args)
    faults = R.parse_faults(args.fault, p.kind)
    R.check_trials(args.trials)
    if p.kind == "skippy2d":
        jax.config.update("jax_enable_x64", True)  # the application's choice (the hop is tuned in float64)
        p = _load(args)
    prog = progress.RunProgress(f"skippy robustness {p.machine}", progress.enabled(args.quiet))
    try:
        doc = R.run_robustness(p, args.command, args.trials, faults, args.out, seed=args.seed, plant=args.plant,
                               duration=args.duration, observer=args.offset_observer, progress=prog)
        prog.finish()
    finally:
        prog.close()
    for name, g in doc["groups"].items():
        lo, hi = g["ci95"]
        fails = ", ".join(f"{k} {v}" for k, v in g["failures"].items() if v)
        print(f"{name:16s} {g['successes']:6d}/{g['n']:<6d} success {g['success_rate']:6.1%} "
              f"[{lo:.1%}, {hi:.1%}]" + (f"  ({fails})" if fails else ""))
    print(f"wrote {_shown(args)}/metrics.json, trials.csv, outcomes.png ({doc['elements']} rollouts in "
          f"{doc['seconds']:.1f} s on {doc['devices']} {doc['device']} device(s))")
    return 0


def cmd_reproduce(args) -> int:
    from skippy_jax.experiments.reproduce import reproduce

    reproduce(args.parts, args.out)
    print(f"wrote {_shown(args)}/summary.md")
    return 0


def cmd_bench(args) -> int:
    from skippy_jax.app.bench import run_bench

    res = run_bench(args.out, quick=args.quick, groups=tuple(args.groups.split(",")))
    print(Path(res["files"][1]).read_text())
    print("wrote " + ", ".join(str(f).replace(str(args.out), str(_shown(args))) for f in res["files"]))
    return 0


def cmd_optimise(args) -> int:
    """``skippy optimise``: every choice checked before anything compiles (skippy_jax.optimise.run)."""
    import jax

    jax.config.update("jax_enable_x64", True)  # the application's choice: gradients through long rollouts
    from skippy_jax.optimise import run as R

    cem = args.optimizer == "cem"
    if args.cem_samples is not None and not cem:
        raise ParamError(f"--cem-samples {args.cem_samples}: only with --optimizer cem (its candidates per iteration)")
    if args.steps is None:
        args.steps = R.CEM_STEPS if cem else 50
    if args.cem_samples is None:
        args.cem_samples = R.CEM_SAMPLES
    for flag, v, lo, hi in (("--steps", args.steps, 1, 100000), ("--starts", args.starts, 1, 4096),
                            ("--robust", args.robust, 0, 10000), ("--cem-samples", args.cem_samples, 4, 4096)):
        if not (lo <= v <= hi):
            raise ParamError(f"{flag} = {v} is out of range: must be >= {lo} and <= {hi}")
    if args.max_torque is not None and not (0 < args.max_torque <= 50):
        raise ParamError(f"--max-torque = {args.max_torque:g} N m is out of range: must be > 0 and <= 50")
    pareto = None
    if args.pareto:
        pareto = tuple(x.strip() for x in args.pareto.split(","))
        if len(pareto) != 2 or not all(pareto):
            raise ParamError(f"--pareto {args.pareto!r}: expected two objective names A,B")
    if args.along is not None and pareto is None:
        raise ParamError(f"--along {args.along}: only with --pareto A,B (the key held at each point of the front)")
    options = {"command": args.command, "plant": args.plant, "robust": args.robust, "pareto": pareto,
               "along": args.along, "max_torque": args.max_torque, "actuation": args.actuation}
    prep = R.prepare(args.model, args.objective, vary=args.vary or (), targets=args.target or (),
                     overrides=_overrides(args.set), options=options)
    if pareto is not None and cem:
        raise ParamError("--pareto runs its batched L-BFGS; --optimizer cem is for the hop objective alone")
    from skippy_jax.app import progress

    if pareto is not None:
        R.run_pareto(prep, args.out, steps=args.steps, argv=args.argv)
        return 0
    R.run_optimise(prep, args.out, optimizer=args.optimizer, steps=args.steps, n_starts=args.starts,
                   seed=args.seed, argv=args.argv, cem_samples=args.cem_samples,
                   progress=False if args.quiet else (progress.enabled(False) or "log"))
    return 0


# the shipped skippy2d hop's landing defaults, for the help text (read from the model file: never stale)
_HOP = shipped_section("skippy2d", "hop")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="skippy", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(sp):
        sp.add_argument("model", help="parameter file (models/*.toml) or shipped model name")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a dotted key of the model file (repeatable)")

    sp = sub.add_parser("info", help="physical properties at the reference configuration")
    common(sp)
    sp.add_argument("--json", action="store_true", help="print JSON (keys mass, com, Tc, Gv, G_omega, lean_q1)")
    sp.add_argument("--out", help="also write DIR/metrics.json")
    sp.set_defaults(func=cmd_info)

    sp = sub.add_parser("model", help="write the plant's (or --tree: the controller's) MJCF")
    common(sp)
    sp.add_argument("--xml", required=True, help="output MJCF file")
    sp.add_argument("--tree", action="store_true", help="the controller's kinematic tree instead of the plant")
    sp.set_defaults(func=cmd_model)

    sp = sub.add_parser("simulate", help="closed-loop run: trajectory.npz, metrics.json, tracking.png")
    common(sp)
    sp.add_argument("--command", required=True, help="ch4, ch5, ch6, smooth_step, constant_velocity, hold or a "
                    "CSV file (t,q); skippy2d: hop, balance")
    sp.add_argument("--plant", choices=("ideal", "mjx"), default=None, help="default: ideal (skippy2d: mjx)")
    sp.add_argument("--controller", choices=("rwp", "point", "rolling", "slope"), default=None,
                    help="default: the machine's own")
    sp.add_argument("--actuation", choices=("torque", "motor"), default=None,
                    help="default: torque (skippy2d: motor)")
    sp.add_argument("--imu-latency", type=float, default=None, metavar="MS",
                    help="IMU latency, ms, 0-20 (4-5.6 on the robot; default 0, skippy2d 5)")
    sp.add_argument("--imu-offset", type=float, default=0.0, metavar="RAD",
                    help="constant IMU offset on q1, rad (switches the balance-offset observer on)")
    sp.add_argument("--cx-offset", type=float, default=0.0, metavar="M",
                    help="skippy2d: CoM-estimate offset, m (removed by the CoM observer, Sec. 7.3)")
    sp.add_argument("--profile", metavar="CSV", help="skippy2d hop: voltage samples over the push (header V)")
    sp.add_argument("--reengage", choices=("touchdown", "time"), default=None,
                    help="skippy2d hop: controller back on at the detected touchdown (default) or after a set time")
    sp.add_argument("--t-off", type=float, default=None, metavar="S",
                    help="skippy2d hop with --reengage time: controller back on this long after the push ends "
                         "(default: the model's hop.t_off, 0.20 s)")
    sp.add_argument("--duration", type=float, default=None, metavar="S",
                    help="skippy2d: simulated time (hop: the model's hop.t_total, 6 s; balance 10 s)")
    sp.add_argument("--landing", choices=("yield", "none"), default=None,
                    help="skippy2d hop: the landing phase after the touchdown: the servo yields the hip "
                         "by the ankle's deflection for --t-land, then the controller (default with "
                         "--reengage touchdown), or none (the controller at once; the only choice with time)")
    sp.add_argument("--t-land", type=float, default=None, metavar="S", help="skippy2d hop: landing phase, s (default: the model's hop.t_land, "
                    f"{_HOP['t_land']:g}; main springs hop.t_land_main_springs, {_HOP['t_land_main_springs']:g})")
    sp.add_argument("--yield-gain", type=float, default=None, metavar="M_S_PER_RAD",
                    help="skippy2d hop: landing nut speed per rad of ankle deflection, (m/s)/rad (default: the "
                         f"model's hop.yield_gain, {_HOP['yield_gain']:g}; main springs hop.yield_gain_main_springs, "
                         f"{_HOP['yield_gain_main_springs']:g})")
    sp.add_argument("--yield-damping", type=float, default=None, metavar="M_S_PER_RAD_S",
                    help="skippy2d hop: landing nut speed per ankle rate, (m/s)/(rad/s) (default: the model's "
                         f"hop.yield_damping, {_HOP['yield_damping']:g}; main springs hop.yield_damping_main_springs, "
                         f"{_HOP['yield_damping_main_springs']:g})")
    sp.add_argument("--ankle-rate", choices=("measured", "zero"), default=None,
                    help="skippy2d: the balance law's ankle rate q5': the AksIM-2's (default) or 0 as in "
                         "eq. 7.1 (unstable on Table 7.2's ankle spring: see skippy_control)")
    sp.add_argument("--sweep", action="append", metavar="KEY=V1,V2,...",
                    help="batch over values of a dotted key (one vmapped call)")
    sp.add_argument("--quiet", action="store_true",
                    help="no progress bar on stderr (it is shown only when stderr is a terminal)")
    sp.add_argument("--out", required=True)
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("export", help="firmware export: C header, JSON, C sources, golden vectors, make test")
    common(sp)
    sp.add_argument("--out", required=True, help="output directory (written to a temporary folder, then renamed)")
    sp.set_defaults(func=cmd_export)

    sp = sub.add_parser("optimise", help="co-design by gradient (optax): design.toml, metrics.json, history.csv, "
                        "convergence.png")
    common(sp)
    sp.add_argument("--objective", required=True, help="tracking (double pendulums); hop, hop_height (skippy2d)")
    sp.add_argument("--vary", action="append", metavar="KEY[=LO:HI]",
                    help="a model key to optimise, with bounds (repeatable; an array key means every element, "
                         "key[i] one; default: the objective's natural variables and sane bounds)")
    sp.add_argument("--target", action="append", metavar="METRIC=VALUE", help="a target of the objective (repeatable)")
    sp.add_argument("--command", default=None, help="tracking: the command to track (ch4, ch5, ch6, smooth_step, "
                    "... or a CSV file t,q)")
    sp.add_argument("--plant", choices=("ideal", "mjx"), default=None, help="the plant of the rollouts")
    sp.add_argument("--actuation", choices=("torque", "motor"), default=None, help="tracking: default torque")
    sp.add_argument("--max-torque", type=float, default=None, metavar="NM",
                    help="tracking, torque mode: the joint-torque limit, N m (default: actuator.slip_torque)")
    sp.add_argument("--optimizer", choices=("adam", "lbfgs", "cem"), default="adam",
                    help="adam, lbfgs: optax, by gradient; cem: the hop objective's cross-entropy search over whole "
                         "hops (landing included; with --robust N each candidate is scored over N perturbed hops; "
                         "--steps its iterations)")
    sp.add_argument("--cem-samples", type=int, default=None, metavar="N",
                    help="--optimizer cem: candidates per iteration, one vmapped call of N x max(1, --robust) hops "
                         "(default 32)")
    sp.add_argument("--steps", type=int, default=None,
                    help="most optimiser steps, or CEM iterations (it stops on convergence; default 50, cem 8)")
    sp.add_argument("--starts", type=int, default=1, help="starts, one vmapped call (start 0: the model's values)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--robust", type=int, default=0, metavar="N", help="average over N perturbed copies")
    sp.add_argument("--pareto", default=None, metavar="A,B", help="a Pareto front between two objectives")
    sp.add_argument("--along", default=None, metavar="KEY=LO:HI[:N]",
                    help="with --pareto: the epsilon-constraint front, KEY held at N values from LO to HI "
                         "(default 5), the first objective optimised at each (else weighted sums)")
    sp.add_argument("--quiet", action="store_true", help="no progress on stderr (a bar on a terminal, otherwise one line a step)")
    sp.add_argument("--out", required=True)
    sp.set_defaults(func=cmd_optimise)

    sp = sub.add_parser("robustness", help="Monte Carlo under the thesis's sensor faults and model errors: "
                        "metrics.json, trials.csv, outcomes.png")
    common(sp)
    sp.add_argument("--command", required=True, help="double pendulums: a command (smooth_step, hold, ch5, ... or a "
                    "CSV t,q); skippy2d: hop or balance")
    sp.add_argument("--trials", type=int, required=True, help="trials per fault group (one vmapped call)")
    sp.add_argument("--fault", action="append", metavar="NAME=VALUE",
                    help="a fault and its size (repeatable; default: the thesis's set): " + ", ".join(
                        "encoder_dropout (x Table 3.2), knock (g), encoder_noise (rad RMS), missed_counts "
                        "(1/turn), imu_latency (ms extra), imu_offset (rad), imu_drift (rad/s), mass (1), "
                        "com (m), spring_f25 (1), friction (x no-load friction), battery_sag (ohm)".split(", ")))
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--plant", choices=("ideal", "mjx"), default=None, help="double pendulums: default ideal")
    sp.add_argument("--duration", type=float, default=None, metavar="S",
                    help="the run's duration, s (default: the command's; skippy2d hop: hop.t_total, balance 3)")
    sp.add_argument("--offset-observer", choices=("auto", "on", "off"), default="auto",
                    help="double pendulums: the balance-offset observer (auto: on with imu_offset or imu_drift)")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.add_argument("--out", required=True, help="output directory (written to a temporary folder, then renamed)")
    sp.set_defaults(func=cmd_robustness)

    sp = sub.add_parser("reproduce", help="the thesis's tables and figures with summary.md")
    sp.add_argument("parts", nargs="+", help="ch4 ch5 ch6 ch7 tables")
    sp.add_argument("--out", required=True)
    sp.set_defaults(func=cmd_reproduce)

    sp = sub.add_parser("bench", help="throughput beside its anchors (MuJoCo C, generic MJX) in one run: "
                        "OUT/<device>.json and .md")
    sp.add_argument("--quick", action="store_true", help="tiny batches and horizons (a CPU check, minutes)")
    sp.add_argument("--groups", default="dp,skippy", help="comma-separated: dp, skippy (each with its anchors)")
    sp.add_argument("--out", default="bench", help="output directory (default: bench)")
    sp.set_defaults(func=cmd_bench)
    return ap


class _Parser(argparse.ArgumentParser):
    """argparse's usage errors as one ``skippy: error: ...`` line (exit status 2), as every bad input."""

    def error(self, message):
        self.print_usage(sys.stderr)
        where = self.prog.removeprefix("skippy").strip()
        self.exit(2, f"skippy: error: {where + ': ' if where else ''}{message}\n")


# app/export.py and optimise/run.py stage their own --out; app/bench.py writes each file atomically
# after every case (a run cut by a time limit keeps what it measured) beside the earlier run of the
# other group that it keeps (bench.merge_earlier reads it from --out)
_SELF_STAGED = ("export", "optimise", "bench")


def _shown(args) -> str:
    """The --out DIR to name in messages (``args.out`` is its temporary folder while a command runs)."""
    return getattr(args, "out_final", args.out)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # a usage error (printed by _Parser.error) or --help
        return e.code if isinstance(e.code, int) else 2
    args.argv = list(sys.argv[1:] if argv is None else argv)  # provenance (skippy optimise)
    from skippy_jax.app import outdir

    outdir.install_sigint()
    try:
        out = getattr(args, "out", None)
        if out is not None and args.cmd not in _SELF_STAGED:  # written into a temporary sibling, moved at the end
            args.out_final = out
            with outdir.staged(out) as tmp:
                args.out = str(tmp)
                return args.func(args)
        if out is not None:
            outdir.check_out(out)  # refused before anything compiles
        return args.func(args)
    except ParamError as e:
        print(f"skippy: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # the staged --out is already removed (outdir.staged, on the way out). Exit at once with
        # 130: a normal interpreter exit after a SIGINT sometimes ended the process by the signal
        # instead (exit status -2 after this message, measured 2-3 of 6 runs on a loaded 2-core
        # machine: the interpreter's finalization re-raises it), which a caller reads as a crash
        print("skippy: interrupted: nothing written to --out", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)


if __name__ == "__main__":
    sys.exit(main())
