"""Atomic ``--out`` (issue 11, deliverable 5; app/outdir.py): an interrupted run leaves nothing
half-written; a finished run into an existing folder keeps today's semantics.

What is compared: the file system after the run against what the contract says must be there
(DESIGN.md: "every ``--out`` is written to a temporary folder and renamed at the end"): no
``DIR`` and no temporary sibling ``.DIR.tmp-*`` after SIGINT; the files of a run into an existing
``DIR`` replacing their namesakes while a file the run did not write stays. No tolerances.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from skippy_jax.app import outdir

ROOT = Path(__file__).resolve().parent.parent


def _leftovers(parent: Path, name: str):
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}"))


# The child starts through this launcher, which gives SIGINT the state an interactive shell leaves
# (default action, not blocked) and then execs the CLI: a signal mask and an ignored disposition
# are inherited through fork and exec, and a test worker's may differ from a terminal's (in the
# full suite on 2 cores the child once ran to exit 0 with the SIGINT never taken, which a blocked
# or ignored SIGINT does). A launcher rather than preexec_fn: no fork of the multithreaded worker.
_LAUNCH = ("import os, signal, sys; signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
           "signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.executable, [sys.executable] + sys.argv[1:])")


def test_sigint_leaves_nothing(tmp_path):
    """One subprocess: ``skippy simulate rolling_dp --command hold`` (the 5 s hold, ideal plant:
    a short DP run) into --out; once its temporary folder exists (it is made before the model is
    loaded and the rollout compiled, and the compile takes seconds here: the subprocess gets no
    compilation cache) it gets SIGINT. It must exit non-zero (130: interrupted), with neither
    DIR nor the temporary folder left."""
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if "CACHE" not in k}
    env.update(PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", _LAUNCH, "-m", "skippy_jax.app.cli", "simulate", "rolling_dp", "--command", "hold",
                             "--quiet", "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not _leftovers(tmp_path, "run"):
            assert proc.poll() is None, f"the run ended before its temporary folder was seen: {proc.communicate()}"
            assert time.monotonic() - t0 < 120, "no temporary folder after 120 s"
            time.sleep(0.05)
        time.sleep(0.5)  # into the model build / compile
        assert proc.poll() is None, "the run finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0, err
    assert proc.returncode == 130 and "skippy: error" not in err and "interrupted" in err, (proc.returncode, err)
    assert "Traceback" not in err, err
    assert not out.exists()
    assert _leftovers(tmp_path, "run") == []


def test_staged_keeps_existing_folder_semantics(tmp_path):
    """outdir.staged into an existing DIR (what ``skippy simulate/info/reproduce/bench`` do): the
    run's files replace their namesakes, a file it did not write stays (as before staging); an
    interrupt inside leaves DIR as it was and no temporary folder (staged inside DIR); a new nested DIR is made by one
    rename and an interrupted one leaves none of its new parent folders."""
    d = tmp_path / "res"
    d.mkdir()
    (d / "metrics.json").write_text("old")
    (d / "notes.txt").write_text("mine")
    with outdir.staged(d) as tmp:
        assert tmp.parent == d and tmp.name.startswith(".skippy.tmp-")  # inside an existing DIR
        (tmp / "metrics.json").write_text("new")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "a.csv").write_text("1")
    assert (d / "metrics.json").read_text() == "new" and (d / "notes.txt").read_text() == "mine"
    assert (d / "sub" / "a.csv").read_text() == "1" and _leftovers(tmp_path, "res") == []
    assert sorted(x.name for x in d.iterdir()) == ["metrics.json", "notes.txt", "sub"]
    with pytest.raises(KeyboardInterrupt):
        with outdir.staged(d) as tmp:
            (tmp / "metrics.json").write_text("half")
            raise KeyboardInterrupt
    assert (d / "metrics.json").read_text() == "new" and _leftovers(tmp_path, "res") == []
    assert sorted(x.name for x in d.iterdir()) == ["metrics.json", "notes.txt", "sub"]
    with pytest.raises(KeyboardInterrupt):
        with outdir.staged(tmp_path / "a" / "b" / "c") as tmp:
            assert tmp.parent == tmp_path / "a" / "b" and tmp.name.startswith(".c.tmp-")
            raise KeyboardInterrupt
    assert not (tmp_path / "a").exists()
    with outdir.staged(tmp_path / "a" / "b" / "c") as tmp:
        (tmp / "x").write_text("1")
    assert (tmp_path / "a" / "b" / "c" / "x").read_text() == "1"


def test_swallowed_interrupt_is_not_moved_into_place(tmp_path):
    """A SIGINT whose ``KeyboardInterrupt`` something swallowed (a C extension clearing the pending
    error, simulated here by an ``except KeyboardInterrupt: pass``) must still keep the run out of
    place: :func:`outdir.install_sigint` records it and :func:`outdir.staged` raises on the way
    out, leaving neither DIR nor its temporary folder. Compared: the file system after the block."""
    import signal as _signal

    old = _signal.getsignal(_signal.SIGINT)
    _signal.signal(_signal.SIGINT, _signal.default_int_handler)
    try:
        outdir.install_sigint()
        d = tmp_path / "res"
        with pytest.raises(KeyboardInterrupt):
            with outdir.staged(d) as tmp:
                (tmp / "metrics.json").write_text("{}")
                try:
                    os.kill(os.getpid(), _signal.SIGINT)
                    time.sleep(0.2)
                except KeyboardInterrupt:
                    pass  # swallowed, as an extension might
        assert not d.exists()
        assert _leftovers(tmp_path, "res") == []
        outdir.install_sigint()  # a new command starts uninterrupted
        with outdir.staged(d) as tmp:
            (tmp / "metrics.json").write_text("{}")
        assert (d / "metrics.json").exists()
    finally:
        _signal.signal(_signal.SIGINT, old)
        outdir._INTERRUPTED[0] = False


_GC_CHILD = """
import gc, signal, sys, time
from skippy_jax.app import outdir
outdir.install_sigint()
fired = []
def cb(phase, info):  # a SIGINT taken inside a garbage-collector callback, as JAX's _xla_gc_callback once did
    if phase == "start" and not fired:
        fired.append(1)
        signal.raise_signal(signal.SIGINT)
        for _ in range(3):
            pass
gc.callbacks.append(cb)
class Bad:
    def __del__(self):
        raise ValueError("an unrelated unraisable error")
try:
    gc.collect()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 10:
        time.sleep(0.01)
    print("not interrupted")
except KeyboardInterrupt:
    print("interrupted in the main code")
outdir._INTERRUPTED[0] = False
Bad() and None
"""


def test_sigint_in_a_gc_callback_is_redelivered_quietly():
    """The cause of a failure of test_sigint_leaves_nothing (once, full suite on 2 cores): the SIGINT
    landed in JAX's garbage-collector callback, where ``KeyboardInterrupt`` cannot propagate, and
    Python printed "Exception ignored ... Traceback". Reproduced deterministically in a child: a gc
    callback takes a SIGINT. After outdir.install_sigint the interrupt must reach the main code
    (well inside the 10 s loop) with nothing on stderr about it, while an unrelated unraisable
    error (a ``__del__`` raising, after the interrupt is cleared) still reaches Python's hook."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", _LAUNCH, "-c", _GC_CHILD], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "interrupted in the main code", (r.stdout, r.stderr)
    assert "KeyboardInterrupt" not in r.stderr and "_on_sigint" not in r.stderr, r.stderr
    assert "an unrelated unraisable error" in r.stderr, r.stderr
