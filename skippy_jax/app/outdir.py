"""Atomic ``--out DIR``: check it before anything runs, write into a temporary sibling, move into place.

Every command that writes results (DESIGN.md: "every ``--out`` is written to a temporary folder
and renamed at the end") goes through :func:`staged`: the results are written into a hidden
temporary folder beside a new ``DIR`` (``.DIR.tmp-XXXX``; inside an existing one,
``DIR/.skippy.tmp-XXXX``) and moved into place only when the command has finished; an error or an interrupt (SIGINT: ``KeyboardInterrupt``) removes the temporary
folder and any parent folders it created, so ``DIR`` is either absent (or as it was) or complete.

A new ``DIR`` is the temporary folder renamed (one atomic ``rename``). An existing ``DIR`` keeps
today's semantics of the commands that write into it (``skippy simulate``, ``info``,
``reproduce``, ``bench``): each written file replaces the file of the same name (``os.replace``,
atomic per file) and files the run did not write stay. ``skippy export`` and ``skippy optimise``
stage their own folders (app/export.py, optimise/run.py) with their own semantics for an existing
``DIR``.

Interrupts. Python turns SIGINT into ``KeyboardInterrupt`` at its next bytecode, but a C
extension running then (XLA's compiler, MuJoCo's model compiler) can clear that pending error,
so the exception alone may never reach the command. :func:`install_sigint` (called by the CLI)
therefore also records the interrupt, and every move into place (:func:`staged`, export's and
optimise's own staging) calls :func:`raise_if_interrupted` first: an interrupted run is never
renamed into place, whatever swallowed the exception.

A SIGINT can also arrive while the garbage collector runs one of its callbacks (JAX registers
``_xla_gc_callback``): the ``KeyboardInterrupt`` raised there cannot propagate, and Python reports
it through ``sys.unraisablehook`` ("Exception ignored in ... Traceback" on stderr; seen once in the
full suite on 2 cores, tests/test_atomic_out.py). :func:`install_sigint` therefore also installs an
unraisable hook that, for a ``KeyboardInterrupt`` after a recorded SIGINT, prints nothing and
delivers the interrupt again to the main thread (``_thread.interrupt_main`` from a timer thread
50 ms later, so that it lands after the callback and the collection have returned): the command stops there as for any
other interrupt. Every other unraisable exception goes to the previous hook unchanged.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import shutil
import sys
import tempfile
import threading
from pathlib import Path

from skippy_jax.params import ParamError

__all__ = ["check_out", "staged", "TMP_TAG", "install_sigint", "raise_if_interrupted"]

TMP_TAG = ".tmp-"  # the temporary folder of DIR is DIR's parent / f".{DIR.name}{TMP_TAG}XXXXXXXX"


_INTERRUPTED = [False]  # set by the SIGINT handler of install_sigint


def _on_sigint(signum, frame):
    _INTERRUPTED[0] = True
    raise KeyboardInterrupt


def _redeliver():
    _thread.interrupt_main(signal.SIGINT)


def _unraisable(u):
    """``sys.unraisablehook`` of :func:`install_sigint` (module doc): a ``KeyboardInterrupt`` that
    could not propagate (a garbage-collector callback) after a recorded SIGINT is delivered again,
    silently; anything else goes to the hook that was there before."""
    if _INTERRUPTED[0] and u.exc_type is not None and issubclass(u.exc_type, KeyboardInterrupt):
        for _ in range(3):  # a SIGINT landing in here (a second one) is taken as the same interrupt
            try:
                t = threading.Timer(0.05, _redeliver)  # after the callback and the collection are over
                t.daemon = True
                t.start()
                return
            except KeyboardInterrupt:
                continue
        return
    (_PREV_HOOK[0] or sys.__unraisablehook__)(u)


_PREV_HOOK = [None]


def install_sigint() -> None:
    """Record SIGINT as well as raising ``KeyboardInterrupt``, and re-deliver one that a
    garbage-collector callback swallowed (module doc). Only where SIGINT has Python's default
    handler: a run started with SIGINT ignored (``cmd &`` in a script) keeps it ignored."""
    _INTERRUPTED[0] = False
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_sigint)
        if sys.unraisablehook is not _unraisable:
            _PREV_HOOK[0] = sys.unraisablehook
            sys.unraisablehook = _unraisable


def raise_if_interrupted() -> None:
    """``KeyboardInterrupt`` if a SIGINT arrived since :func:`install_sigint` (module doc)."""
    if _INTERRUPTED[0]:
        raise KeyboardInterrupt


def check_out(out, flag: str = "--out") -> Path:
    """``out`` as an absolute path, or ParamError when it cannot be written: it exists and is not a
    directory, or its nearest existing ancestor is not a writable directory (a file in the way)."""
    if out is None or str(out).strip() == "":
        raise ParamError(f"{flag} {out!r} is not valid: must be a directory path")
    p = Path(out).expanduser().absolute()
    if p.exists() and not p.is_dir():
        raise ParamError(f"{flag} {str(out)!r} exists and is not a directory: must be a new or existing directory")
    if p.exists():
        if not os.access(p, os.W_OK | os.X_OK):
            raise ParamError(f"{flag} {str(out)!r} is not writable (a directory without write permission)")
        return p
    anc = p.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        raise ParamError(f"{flag} {str(out)!r} is not writable: {str(anc)!r} is not a writable directory")
    return p


def _merge(src: Path, dst: Path):
    """Move every entry of ``src`` into the existing directory ``dst`` (files replace files of the same
    name; folders merge), then remove ``src``."""
    for f in src.iterdir():
        t = dst / f.name
        if f.is_dir() and t.is_dir():
            _merge(f, t)
        else:
            if t.is_dir():
                shutil.rmtree(t)
            os.replace(f, t)
    src.rmdir()


@contextlib.contextmanager
def staged(out, flag: str = "--out"):
    """``with staged(out) as tmp:`` write into ``tmp``; on a normal exit it becomes ``out`` (see the
    module doc); on any exception (KeyboardInterrupt included) nothing is left behind."""
    final = check_out(out, flag)
    created = []
    anc = final.parent
    while not anc.exists():
        created.append(anc)
        anc = anc.parent
    tmp = None
    try:
        if final.exists():  # staged inside it (its parent need not be writable: ``--out .``), merged at the end
            tmp = Path(tempfile.mkdtemp(prefix=f".skippy{TMP_TAG}", dir=final))
        else:
            final.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}{TMP_TAG}", dir=final.parent))
        os.chmod(tmp, 0o755)
        yield tmp
        raise_if_interrupted()
        if final.exists():
            _merge(tmp, final)
        else:
            os.rename(tmp, final)
        tmp = None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            for d in created:  # innermost first
                try:
                    d.rmdir()
                except OSError:
                    break
