"""Test numerics are set here, never by the library at import time (STYLE.md habit 11).

Tests run in float64: the comparisons against Pinocchio, MuJoCo C, finite differences and
closed forms need it. Rollout tests that check the float32 product path say so explicitly.
"""
import os

# XLA's CPU fusion emitters (the MLIR ones, on by default) spend ~30 % more CPU time compiling
# these programs than the classic emitters (measured: 165 -> 116 s user on four MJX tests); the
# suite is compile-bound on 2 cores, the results agree to round-off. Appended unless set.
# LLVM at -O0 (xla_backend_optimization_level=0): the suite's programs are compiled once and run
# for short horizons, so compiling them cheaply wins (measured on the Skippy torso-mass derivative
# test: 53 -> 40 s user); no fast-math either way, so the numbers are the same to round-off.
_FLAGS = ("--xla_force_host_platform_device_count=1", "--xla_cpu_use_fusion_emitters=false",
          "--xla_backend_optimization_level=0")
os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", "")] + [
    f for f in _FLAGS if f.split("=")[0] not in os.environ.get("XLA_FLAGS", "")]).strip()
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


class CompileCounter:
    """Counts XLA backend compilations (and jaxpr traces) while active, through JAX's public
    monitoring events (``/jax/core/compile/backend_compile_duration``), not private APIs."""

    COMPILE = "/jax/core/compile/backend_compile_duration"
    TRACE = "/jax/core/compile/jaxpr_trace_duration"

    def __init__(self):
        self.compiles = 0
        self.traces = 0
        self._on = False
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, name, secs, **kw):
        if self._on:
            self.compiles += name == self.COMPILE
            self.traces += name == self.TRACE

    def __enter__(self):
        self.compiles = self.traces = 0
        self._on = True
        return self

    def __exit__(self, *exc):
        self._on = False


import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import pytest  # noqa: E402

_CACHE_ENV = "SKIPPY_TEST_JAX_CACHE"


def pytest_configure(config):
    """One persistent XLA compilation cache per test run, shared by the xdist workers.

    The same program is compiled once per run, not once per worker or once per ``jax.jit``
    wrapper: a test that rebuilds a closure compiling to the same XLA program (same HLO, same
    flags), or the other worker running the same Skippy reference state, reads the cache. The
    directory is new for every run (made here by the controller, inherited by the workers through
    the environment, removed at the end), so every program is still compiled once from scratch:
    nothing is carried between runs. A ``JAX_COMPILATION_CACHE_DIR`` already set is kept.
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        path = os.environ["JAX_COMPILATION_CACHE_DIR"]
    else:
        if not hasattr(config, "workerinput") and _CACHE_ENV not in os.environ:
            os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="skippy-jax-test-xla-")
            config._skippy_cache_owner = True
        path = os.environ.get(_CACHE_ENV)
    if path:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# Test files by their measured cost (s of one worker, 2-core CPU, SKIPPY_TEST_PROFILE, 2026-12-21): xdist's
# loadfile hands files out in collection order, so the heaviest go first and the light ones fill
# in at the end (with pytest-xdist's own order, by test count, the 4-test but heaviest
# test_optimise_hop came last and one core idled for minutes). Files not listed go after these.
_FILE_COST = {"test_hop": 256, "test_skippy_control": 166, "test_optimise_hop": 150, "test_plants": 131,
              "test_skippy_plant": 108, "test_sharding": 85, "test_skippy_traced": 60, "test_bench": 59,
              "test_thesis_ch6": 54, "test_optimise": 53, "test_motor_loop": 48, "test_controller": 45,
              "test_faults": 36, "test_newuser": 36, "test_springs": 32, "test_export": 30, "test_planar": 27,
              "test_skippy_ideal": 24, "test_skippy_design": 23, "test_filters": 22}


def pytest_collection_modifyitems(session, config, items):
    def cost(item):
        return -_FILE_COST.get(item.path.stem, 0)

    items.sort(key=cost)  # stable: the order within a file and among unlisted files is kept


def pytest_unconfigure(config):
    if getattr(config, "_skippy_cache_owner", False):
        shutil.rmtree(os.environ.pop(_CACHE_ENV), ignore_errors=True)


class _Profile:
    """``SKIPPY_TEST_PROFILE=DIR``: per test, its wall and CPU time, the XLA compile seconds and
    the compilation-cache hits, a JSON line per test in one file per worker (a diagnostic of
    where the suite's time goes)."""

    def __init__(self, out):
        self.out, self.cur = out, None
        jax.monitoring.register_event_duration_secs_listener(self._dur)
        jax.monitoring.register_event_listener(self._event)

    def _dur(self, name, secs, **kw):
        if self.cur is not None:
            if name == CompileCounter.COMPILE:
                self.cur["compile_s"] += secs
                self.cur["compiles"] += 1
            elif name == CompileCounter.TRACE:
                self.cur["trace_s"] += secs
            elif name == "/jax/compilation_cache/compile_time_saved_sec":
                self.cur["saved_s"] += secs

    def _event(self, name, **kw):
        if self.cur is not None and name == "/jax/compilation_cache/cache_hits":
            self.cur["cache_hits"] += 1

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item, nextitem):
        self.cur = {"test": item.nodeid, "compile_s": 0.0, "compiles": 0, "trace_s": 0.0, "cache_hits": 0,
                    "saved_s": 0.0}
        t0, c0 = time.perf_counter(), time.process_time()
        yield
        self.cur["wall_s"] = time.perf_counter() - t0
        self.cur["cpu_s"] = time.process_time() - c0
        os.makedirs(self.out, exist_ok=True)
        wid = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(os.path.join(self.out, f"profile-{wid}-{os.getpid()}.jsonl"), "a") as f:
            f.write(json.dumps(self.cur) + "\n")  # one line per test, written as it ends
        self.cur = None


def pytest_sessionstart(session):
    out = os.environ.get("SKIPPY_TEST_PROFILE")
    if out and not session.config.pluginmanager.hasplugin("dsession"):  # a worker, or no xdist
        session.config.pluginmanager.register(_Profile(out), "skippy-profile")


@pytest.fixture(scope="session")
def compile_counter():
    return CompileCounter()
