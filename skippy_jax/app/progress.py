"""Progress of a ``skippy simulate`` run on stderr: a tqdm bar over the run's phases.

Design. A run is three phases: ``check`` (load and range-check every option, build the models),
``compile + rollout`` (the jitted rollout: tracing and XLA compilation, then one ``lax.scan``) and
``outputs`` (trajectory.npz, metrics.json, the figure). The bar advances at each phase boundary;
during the middle phase its postfix counts the XLA compilations as JAX reports them
(``jax.monitoring``'s backend-compile duration event, a public API), so a user sees the
compilation (the slow part on CPU) progress and then knows the rest is the rollout itself.
The rollout is not chunked: the Skippy hop/balance rollouts and the DP loops are each one
``lax.scan`` (chunking them into a jitted chunk function carrying the state would need edits inside
skippy/hop.py, skippy/control.py and dp/rollout.py, not done here), so the results are exactly those
of a run without the bar. The bar is on only when stderr is a terminal and ``--quiet`` is not
given; it never writes to stdout (``skippy info --json``-style machine-read output stays clean).
"""

from __future__ import annotations

import contextlib
import sys

import jax
from tqdm import tqdm

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
PHASES = ("check", "compile + rollout", "outputs")


def enabled(quiet: bool, stream=None) -> bool:
    """The bar's default: on for a terminal on stderr, off with ``--quiet`` or when redirected."""
    stream = sys.stderr if stream is None else stream
    return (not quiet) and bool(getattr(stream, "isatty", lambda: False)())


class RunProgress:
    """The phases' bar (``tqdm`` on ``stream``, disabled when ``on`` is False); see the module doc."""

    def __init__(self, desc: str, on: bool, stream=None):
        self.bar = tqdm(total=len(PHASES), desc=desc, file=sys.stderr if stream is None else stream,
                        disable=not on, unit="phase", leave=True,
                        bar_format="{desc}: {n_fmt}/{total_fmt} phases |{bar:20}| {elapsed}{postfix}")
        self.n_compiled = 0
        self.t_compile = 0.0
        self._listening = False
        self.bar.set_postfix_str(PHASES[0])

    def _on_event(self, event: str, duration: float, **kw):
        if event == COMPILE_EVENT:
            self.n_compiled += 1
            self.t_compile += float(duration)
            self.bar.set_postfix_str(f"{PHASES[1]}: {self.n_compiled} XLA compilation(s), "
                                     f"{self.t_compile:.1f} s")

    def begin_rollout(self):
        """Enter the middle phase: count the compilations until :meth:`end_rollout`."""
        self.bar.update(1)
        self.bar.set_postfix_str(f"{PHASES[1]}: tracing")
        if not self._listening:
            jax.monitoring.register_event_duration_secs_listener(self._on_event)
            self._listening = True

    def end_rollout(self):
        self._unlisten()
        self.bar.update(1)
        self.bar.set_postfix_str(f"{PHASES[2]} (compiled {self.n_compiled} in {self.t_compile:.1f} s)")

    @contextlib.contextmanager
    def rollout(self):
        """The middle phase as a ``with`` block."""
        self.begin_rollout()
        try:
            yield self
        finally:
            self._unlisten()
        self.end_rollout()

    def _unlisten(self):
        if self._listening:
            jax.monitoring.unregister_event_duration_listener(self._on_event)
            self._listening = False

    def finish(self):
        """The outputs are written: the last phase done."""
        self.bar.update(len(PHASES) - self.bar.n)
        self.bar.set_postfix_str(f"done (compiled {self.n_compiled} in {self.t_compile:.1f} s)")

    def close(self):
        """End the bar (and the compile listener, also after an error)."""
        self._unlisten()
        self.bar.close()
