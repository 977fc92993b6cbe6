"""Test numerics are set here, never by the library at import time (STYLE.md habit 11).

Tests run in float64: the comparisons against Pinocchio, MuJoCo C, finite differences and
closed forms need it. Rollout tests that check the float32 product path say so explicitly.
"""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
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


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def compile_counter():
    return CompileCounter()
