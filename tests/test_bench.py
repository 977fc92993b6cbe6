"""``skippy bench --quick``: the JSON's structure, every case finite, the bad-input path.

No speed is asserted here (speed targets live in the benchmark's output, never in tests). What
is compared: the written JSON against the keys the README and DESIGN.md promise (each case's
compile and run times apart, steps/s, the ratio to its group's MuJoCo C anchor measured in the same
run), and every case's outputs against "all finite". Cost: the dp group's compiles (generic MJX
twice, three closed loops, one-step FLOP counts), about a minute on 2 cores; the skippy group
(hop, balance, reverse-mode push: 10-20 minutes of compile on 2 cores) runs only with
``SKIPPY_BENCH_ALL=1``.
"""

import json
import math
import os

import numpy as np
import pytest

from skippy_jax.app import cli

CASE_KEYS = {"group", "what", "batch", "steps", "dtype", "compile_s", "run_s", "steps_per_s", "flops_per_step",
             "finite", "x_mujoco_c", "flop_per_s", "fraction_of_peak"}
DP_CASES = {"mujoco_c_dp", "mjx_dp_default", "mjx_dp_iter1", "ours_dp_ideal", "ours_dp_mjx"}  # --quick
SKIPPY_CASES = {"mujoco_c_skippy", "mjx_skippy_iter1", "mjx_skippy_default", "ours_skippy_hop", "ours_skippy_plant",
                "ours_skippy_balance", "ours_push_forward", "ours_grad_reverse", "ours_grad_forward", "ours_grad_fd"}
SKIPPY_CASES |= {"ours_skippy_hop_planar_compile_alone"}  # the hop's first-call compile, nothing else compiling
SKIPPY_CASES |= {k + "_planar" for k in ("ours_skippy_hop", "ours_skippy_plant", "ours_push_forward", "ours_grad_reverse",
                                         "ours_grad_forward", "ours_grad_fd")}  # the same cases on the planar step


def _run(tmp_path, groups):
    assert cli.main(["bench", "--quick", "--groups", groups, "--out", str(tmp_path)]) == 0
    js = sorted(tmp_path.glob("*-quick.json"))
    mds = sorted(tmp_path.glob("*-quick.md"))
    assert len(js) == 1 and len(mds) == 1 and js[0].stem == mds[0].stem
    assert not list(tmp_path.parent.glob(".bench-*"))  # no temp dir left behind
    return json.loads(js[0].read_text()), mds[0].read_text()


def _check(res, md, names, anchor):
    dv = res["device"]
    assert {"name", "backend", "device_kind", "host_cpu", "host_threads", "jax", "mujoco", "peak_flops"} <= set(dv)
    assert res["quick"] is True
    assert set(res["cases"]) == names
    for name, c in res["cases"].items():
        assert CASE_KEYS <= set(c), (name, CASE_KEYS - set(c))
        assert c["finite"] is True, name  # the case's outputs: every float finite
        for k in ("compile_s", "run_s", "steps_per_s", "x_mujoco_c"):
            assert math.isfinite(c[k]) and c[k] >= 0.0, (name, k, c[k])
        assert f"| {name} |" in md
    assert res["cases"][anchor]["x_mujoco_c"] == 1.0
    return res["cases"]


def test_bench_quick_dp_group(tmp_path):
    """The dp group: MuJoCo C and generic MJX on the rolling DP's plant MJCF, then our closed
    loops (ideal plant with the closed-form H and C, MJX plant) in float32, the product's dtype;
    written beside the skippy group an earlier call left in the same file."""
    from skippy_jax.app import bench

    # a skippy group of an earlier call on this device (cut short), which this dp run must keep
    # beside its own cases (merge_earlier through run_bench; the merge's cases: the test below)
    name = bench.device_info()["name"] + "-quick"
    kept = bench.case("skippy", "earlier", batch=1, steps=1, dtype="float64", compile_s=0.0, run_s=1.0, finite=True)
    (tmp_path / f"{name}.json").write_text(json.dumps(
        {"device": bench.device_info(), "quick": True, "groups": ["skippy"], "complete": False,
         "runs": {"skippy": {"utc": "t0", "complete": False}}, "cases": {"mujoco_c_skippy": kept}}))
    res, md = _run(tmp_path, "dp")
    assert res["cases"].pop("mujoco_c_skippy")["what"] == "earlier" and res["groups"] == ["dp", "skippy"]
    assert res["runs"]["skippy"] == {"utc": "t0", "complete": False} and res["runs"]["dp"]["complete"] is True
    assert res["complete"] is False  # the kept group was cut short, and the file says so
    assert "Group skippy measured t0 (cut short: incomplete)" in md
    cases = _check(res, md, DP_CASES, "mujoco_c_dp")
    for k in ("ours_dp_ideal", "ours_dp_mjx", "mjx_dp_iter1"):
        assert cases[k]["dtype"] == "float32" and cases[k]["flops_per_step"] > 0


@pytest.mark.skipif(os.environ.get("SKIPPY_BENCH_ALL") != "1",
                    reason="the skippy group compiles for 10-20 min on 2 cores; SKIPPY_BENCH_ALL=1 runs it")
def test_bench_quick_skippy_group(tmp_path):
    """The skippy group (float64): anchors, balance, hop, plant alone, push and its gradient three
    ways, each on both plant steps (mjx.step and the planar step); reverse mode and forward mode agree (both exact derivatives: 1e-9 of the largest
    component), central differences within 1e-3 (h = 1e-4 V, as tests/test_hop.py measures)."""
    res, md = _run(tmp_path, "skippy")
    cases = _check(res, md, SKIPPY_CASES, "mujoco_c_skippy")
    for sfx in ("", "_planar"):
        assert cases["ours_grad_forward" + sfx]["max_rel_diff_vs_reverse"] < 1e-9
        assert cases["ours_grad_fd" + sfx]["max_rel_diff_vs_reverse"] < 1e-3
    assert res["hop_breakdown"] and all(v["flops"] > 0 for v in res["hop_breakdown"].values())


def test_bench_rejects_unknown_group(tmp_path, capsys):
    """A bad --groups value: the error line names it and the valid ones, exit status 2, before
    anything is compiled or written."""
    assert cli.main(["bench", "--quick", "--groups", "dp,gpu", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "skippy: error:" in err and "gpu" in err and "dp, skippy" in err
    assert not (tmp_path / "b").exists()


def test_host_push_case_runs_on_the_cpu_device():
    """The GPU runs' ``ours_push_forward_host_cpu`` (the planar push built and run on
    ``jax.devices("cpu")``), here on the CPU: a 10-step push, finite, on the CPU device, its
    step count what the case says. Its speed is the benchmark's business, not this test's."""
    import jax

    from skippy_jax.app import bench

    with jax.enable_x64(True):
        c = bench.host_push_case(10, 0.01, 1)
    assert c["finite"] is True and c["steps"] == 10 and c["batch"] == 1 and c["dtype"] == "float64"
    assert "cpu" in c["device"].lower() and c["run_s"] > 0.0


def test_gpu_profile_variant_specs():
    """experiments.gpu_profile's NAME[@BATCH][:parts] specs: the parsed batch, parts and file tag;
    an unknown name or part raises, naming the spec (pure parsing, nothing compiled)."""
    from experiments.gpu_profile import parse_spec

    assert parse_spec("planar") == ("planar", None, ("push", "plant", "hop"), "planar")
    assert parse_spec("planar_f32@65536:hop") == ("planar_f32", 65536, ("hop",), "planar_f32_b65536_hop")
    assert parse_spec("planar:push+hop") == ("planar", None, ("push", "hop"), "planar_push_hop")
    for bad in ("planarr", "planar:flight", "planar@x"):
        with pytest.raises(ValueError, match="variant spec"):
            parse_spec(bad)


def test_hlo_sources_names_the_package_line():
    """experiments.gpu_profile.hlo_sources (a trace's kernels -> source lines) on a module compiled
    here: every fusion of a jitted physics.planar.rotate is attributed to rotate's own lines in
    physics/planar.py (read from the module's stack-frame tables), keyed as a trace names kernels."""
    import inspect

    import jax
    import jax.numpy as jnp

    from experiments.gpu_profile import hlo_sources
    from skippy_jax.physics import planar as PL

    c = jax.jit(PL.rotate).lower(jnp.ones(8), jnp.ones((8, 2))).compile()
    src = hlo_sources(c.as_text())
    lines, first = inspect.getsourcelines(PL.rotate)
    assert src, "no fusion found"
    for name, where in src.items():
        assert "." not in name
        f, _, rest = where.partition(":")
        assert f == "physics/planar.py" and "(rotate)" in rest, where
        assert first <= int(rest.split()[0]) < first + len(lines), where


def test_float32_push_stays_within_1e_4_of_float64():
    """The float32 rows of the GPU bench (DESIGN: float32 for rollouts) rest on float32 holding the
    physics: the whole default push (``push_rollout``, planar step, 1200 steps at 0.2 ms, the
    profile's 11 samples) in float32 against float64, the take-off CoM velocity. Float32's
    round-off (eps 1.2e-7) accumulated over 1200 contact steps: measured 3.4e-6 relative on an
    H100 (run16) and ~1e-5 on this CPU earlier; tolerance 1e-4. Also that float32 stays float32
    (no constant promotes the push to float64)."""
    import jax
    import jax.numpy as jnp

    import skippy_jax as sj
    from skippy_jax.skippy import control as SC
    from skippy_jax.skippy import hop as H
    from skippy_jax.skippy import plant as SP

    out = {}
    with jax.enable_x64(True):  # the start: the float64 static equilibrium, rounded for float32
        p64 = sj.load("models/skippy2d.toml")
        ref = SC.reference_state(SP.build_skippy_plant(p64, step="planar"), p64, SC.REFERENCE_Q10).d
        ref = jax.tree_util.tree_map(np.asarray, ref)
    for dt, x64 in ((jnp.float32, False), (jnp.float64, True)):
        with jax.enable_x64(x64):
            p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dt), p64)
            plant = SP.build_skippy_plant(p, step="planar")
            d0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dt) if np.issubdtype(x.dtype, np.floating)
                                        else jnp.asarray(x), ref)
            prof = jnp.asarray(H.DEFAULT_PROFILE, dt)
            v = jax.jit(lambda x: H.push_rollout(plant, p, x, d0, H.DEFAULT_T_PUSH, 0.0).vcom[1])(prof)
            out[dt] = v
    assert out[jnp.float32].dtype == jnp.float32
    v32, v64 = float(out[jnp.float32]), float(out[jnp.float64])
    assert abs(v64 - 1.0) < 0.05
    assert abs(v32 - v64) / abs(v64) < 1e-4, (v32, v64)
    print(f"float32 push vz {v32:.7f} against float64 {v64:.7f} m/s: {abs(v32 - v64) / v64:.1e} relative")


def test_bench_merges_the_other_groups_earlier_run(tmp_path):
    """``merge_earlier``: a run of one group keeps the other group's cases from the same device's
    earlier file (the two groups measured in two calls, each under the device's per-call limit),
    and only then: another device's file, a --quick file for a full run, or a file without the
    per-group ``runs`` stamp contributes nothing. The kept group's ratio stays against its own
    anchor (``finish`` on the merged result: 4e6 / 2e6 = 2 exactly), the re-run group's cases are
    not carried over. Pure dictionaries, nothing compiled."""
    from skippy_jax.app import bench

    dev = {"name": "gpu-x-16t", "peak_flops": {"float32": None, "float64": None}, "device_kind": "X", "backend": "gpu",
           "host_cpu": "Y", "host_threads": 16, "jax": "0", "mujoco": "0"}

    def c(group, sps):
        return bench.case(group, "w", batch=1, steps=1, dtype="float64", compile_s=0.0, run_s=1.0, finite=True) | {
            "steps_per_s": sps}

    earlier = {"device": dev, "quick": False, "groups": ["dp", "skippy"], "complete": True,
               "runs": {"dp": {"utc": "t0", "complete": True}, "skippy": {"utc": "t0", "complete": True}},
               "cases": {"mujoco_c_dp": c("dp", 1e6), "ours_dp_ideal": c("dp", 9e6),
                         "mujoco_c_skippy": c("skippy", 2e6), "ours_skippy_hop_planar": c("skippy", 4e6)},
               "hop_breakdown": {"stage": {"flops": 1.0, "bytes": 1.0}}}
    path = tmp_path / "gpu-x-16t.json"
    path.write_text(json.dumps(earlier))
    now = {"device": dev, "quick": False, "groups": ["dp"], "complete": False, "cases": {},
           "runs": {"dp": {"utc": "t1", "complete": False}}}
    m = bench.merge_earlier(now, path)
    assert set(m["cases"]) == {"mujoco_c_skippy", "ours_skippy_hop_planar"}  # dp is re-measured, not kept
    assert m["runs"] == {"skippy": {"utc": "t0", "complete": True}, "dp": {"utc": "t1", "complete": False}}
    assert m["groups"] == ["dp", "skippy"] and m["hop_breakdown"] == earlier["hop_breakdown"]
    assert now["cases"] == {}  # the argument is not modified
    m["cases"]["mujoco_c_dp"] = c("dp", 5e5)
    fin = bench.finish(m)
    assert fin["cases"]["ours_skippy_hop_planar"]["x_mujoco_c"] == 2.0 and fin["cases"]["mujoco_c_dp"]["x_mujoco_c"] == 1.0
    assert "Group skippy measured t0" in bench.markdown(fin)
    for bad in ({**earlier, "device": {**dev, "name": "other"}}, {**earlier, "quick": True},
                {k: v for k, v in earlier.items() if k != "runs"}):
        path.write_text(json.dumps(bad))
        assert bench.merge_earlier(now, path) is now
    path.write_text("{not json")
    assert bench.merge_earlier(now, path) is now
    assert bench.merge_earlier(now, tmp_path / "missing.json") is now
