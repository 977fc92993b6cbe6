"""Motion-command trajectories for the actuated joint, sampled at a given period.

Every command returns a :class:`Command` ``(t, q, dq, ddq)`` of numpy float64 arrays, all of
shape ``(N,)``: time (s, from 0), the command ``q_c`` of the actuated joint (rad; m for Skippy's
q10) and its analytic first and second derivatives (rad/s, rad/s^2; m/s, m/s^2). Commands are
built once, before a rollout, in float64; a rollout casts them to its own dtype.

The pieces are smooth so that ``dq`` and ``ddq`` are analytic and continuous (the leaning input
of eq. 4.19 filters all three):

* ramps are minimum-jerk (quintic) blends ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``, with zero
  velocity and acceleration at both ends; the thesis's "ramps" are given by magnitude and
  duration only, and a minimum-jerk blend of that duration is used for each (its peak velocity is
  1.875 times that of a linear ramp);
* sines are multiplied by an envelope that rises from 0 to 1 (minimum-jerk) over ``fade``
  seconds at the start and falls back over ``fade`` seconds at the end, so that position,
  velocity and acceleration are continuous where the sine meets a hold;
* holds are constants.

The thesis gives its command signals as figures only (Figs. 4.6, 5.2, 6.3, 6.4, ...), whose data
is not in the text: ``ch4``, ``ch5`` and ``ch6`` are plausible reconstructions from the text's
description, documented piece by piece. Named commands are in :data:`COMMANDS`; use
:func:`get_command`. A command file (CSV, header ``t,q``) is read by :func:`load_csv`.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from skippy_jax.params import ParamError

__all__ = [
    "Command",
    "Segment",
    "minimum_jerk",
    "piecewise",
    "hold",
    "smooth_step",
    "constant_velocity",
    "ch4",
    "ch5",
    "ch6",
    "load_csv",
    "COMMANDS",
    "get_command",
]


class Command(NamedTuple):
    """A sampled command (numpy float64 arrays)."""

    t: np.ndarray  # (N,) s, from 0, uniform step dt
    q: np.ndarray  # (N,) rad (m for Skippy's q10)
    dq: np.ndarray  # (N,) rad/s (m/s)
    ddq: np.ndarray  # (N,) rad/s^2 (m/s^2)


# --------------------------------------------------------------------------------------------
# Smooth primitives (work on numpy or jax arrays: only arithmetic and the xp's clip/sin/cos)
# --------------------------------------------------------------------------------------------


def minimum_jerk(tau, xp=np):
    """Minimum-jerk blend ``s(tau)`` and its derivatives w.r.t. ``tau``, clamped to [0, 1].

    ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``: ``s(0) = 0``, ``s(1) = 1``, ``s' = s'' = 0`` at both
    ends (so a ramp built from it is C2). Returns ``(s, ds/dtau, d2s/dtau2)``, dimensionless.
    """
    u = xp.clip(tau, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < 1.0)
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, xp.where(inside, ds, 0.0), xp.where(inside, dds, 0.0)


def _mj_integral(tau):
    """Integral of s over [0, tau] (dimensionless; tau >= 1 continues with slope 1)."""
    u = np.clip(tau, 0.0, 1.0)
    s_int = u**4 * (2.5 - 3.0 * u + u**2)
    return s_int + np.maximum(tau - 1.0, 0.0)


class Segment(NamedTuple):
    """One piece of a piecewise command (see :func:`piecewise`).

    ``kind`` is ``"hold"`` (stay at the current value), ``"ramp"`` (minimum-jerk blend to
    ``target``) or ``"sine"`` (``centre = current value``; ``amplitude`` rad or m, ``frequency``
    Hz, ``fade`` s envelope ramps, ``phase`` rad).
    """

    kind: str
    duration: float  # s
    target: float = 0.0  # ramp: final value, rad (m)
    amplitude: float = 0.0  # sine: amplitude, rad (m)
    frequency: float = 0.0  # sine: Hz
    fade: float = 0.0  # sine: envelope rise/fall time, s
    phase: float = 0.0  # sine: rad


def _sample_times(duration: float, dt: float) -> np.ndarray:
    if not (dt > 0 and math.isfinite(dt)):
        raise ParamError(f"dt = {dt!r} s is not valid: must be finite and > 0")
    if not (duration >= 0 and math.isfinite(duration)):
        raise ParamError(f"duration = {duration!r} s is not valid: must be finite and >= 0")
    n = int(math.floor(duration / dt + 1e-9)) + 1
    return np.arange(n, dtype=np.float64) * dt


def piecewise(segments: Sequence[Segment], dt: float, q0: float = 0.0,
              t_start: float = 0.0, t_end_hold: float = 0.0) -> Command:
    """Sample a sequence of smooth segments: hold ``q0`` for ``t_start`` s, the segments in order,
    then hold the final value for ``t_end_hold`` s.

    Args:
      segments: the pieces (:class:`Segment`), durations in s.
      dt: sample period, s.
      q0: initial value, rad (m).
      t_start, t_end_hold: leading and trailing holds, s.
    """
    pieces = [Segment("hold", t_start)] + list(segments) + [Segment("hold", t_end_hold)]
    total = sum(p.duration for p in pieces)
    t = _sample_times(total, dt)
    q = np.full_like(t, q0)
    dq = np.zeros_like(t)
    ddq = np.zeros_like(t)
    t0, value = 0.0, float(q0)
    for p in pieces:
        if p.duration < 0:
            raise ParamError(f"segment {p} has a negative duration: must be >= 0 s")
        t1 = t0 + p.duration
        after = t >= t1
        if p.kind == "hold":
            pass
        elif p.kind == "ramp":
            if p.duration <= 0:
                raise ParamError(f"ramp segment {p}: duration must be > 0 s")
            tau = (t - t0) / p.duration
            s, ds, dds = minimum_jerk(tau)
            m = (t >= t0) & (t < t1)
            delta = p.target - value
            q[m] = value + delta * s[m]
            dq[m] = delta * ds[m] / p.duration
            ddq[m] = delta * dds[m] / p.duration**2
            value = float(p.target)
        elif p.kind == "sine":
            if p.duration <= 0 or p.frequency <= 0:
                raise ParamError(f"sine segment {p}: duration and frequency must be > 0")
            if not 0 < p.fade <= 0.5 * p.duration:
                raise ParamError(f"sine segment {p}: fade must be in (0, duration/2] s")
            m = (t >= t0) & (t < t1)
            tl = t[m] - t0
            w = 2.0 * math.pi * p.frequency
            # Envelope: up over [0, fade], 1, down over [duration - fade, duration].
            e_up, de_up, dde_up = minimum_jerk(tl / p.fade)
            e_dn, de_dn, dde_dn = minimum_jerk((p.duration - tl) / p.fade)
            e = e_up * e_dn
            de = de_up * e_dn / p.fade - e_up * de_dn / p.fade
            dde = (dde_up * e_dn - 2.0 * de_up * de_dn + e_up * dde_dn) / p.fade**2
            sn, cs = np.sin(w * tl + p.phase), np.cos(w * tl + p.phase)
            a = p.amplitude
            q[m] = value + a * e * sn
            dq[m] = a * (de * sn + e * w * cs)
            ddq[m] = a * (dde * sn + 2.0 * de * w * cs - e * w**2 * sn)
        else:
            raise ParamError(f"segment kind {p.kind!r} is not valid: must be hold, ramp or sine")
        q[after] = value
        dq[after] = 0.0
        ddq[after] = 0.0
        t0 = t1
    return Command(t, q, dq, ddq)


# --------------------------------------------------------------------------------------------
# Simple commands
# --------------------------------------------------------------------------------------------


def hold(dt: float, value: float = 0.0, duration: float = 5.0) -> Command:
    """A constant command ``q_c = value`` for ``duration`` s.

    Skippy's experiment holds the leg command ``q10 = 0.048 m`` (Sec. 7.4): ``hold(dt, 0.048)``.

    Args: dt (s), value (rad or m), duration (s).
    """
    t = _sample_times(duration, dt)
    return Command(t, np.full_like(t, value), np.zeros_like(t), np.zeros_like(t))


def smooth_step(dt: float, amplitude: float = 1.0, t_step: float = 1.0, rise: float = 0.5,
                duration: float = 4.0, q0: float = 0.0) -> Command:
    """A minimum-jerk step from ``q0`` to ``q0 + amplitude`` starting at ``t_step``, ``rise`` s long.

    The smooth stand-in for the step commands of Sec. 4.1's examples; used to test the leaning
    input against the theoretical response (eq. 4.21).

    Args: dt (s), amplitude (rad or m), t_step (s), rise (s, > 0), duration (s, total), q0 (rad or m).
    """
    if rise <= 0:
        raise ParamError(f"smooth_step: rise = {rise} s is out of range: must be > 0")
    t = _sample_times(duration, dt)
    s, ds, dds = minimum_jerk((t - t_step) / rise)
    return Command(t, q0 + amplitude * s, amplitude * ds / rise, amplitude * dds / rise**2)


def constant_velocity(dt: float, v: float = 0.5, r: float = 0.2, t_ramp: float = 1.0,
                      t_start: float = 1.0, duration: float = 10.0,
                      t_stop: float | None = None) -> Command:
    """Travel at a commanded velocity on a wheel (Sec. 6.1.7, Fig. 6.13).

    The position command of q2 is the integral of ``v_cmd / r``: at constant velocity the stick
    is upright, ``dq1 = -dq2``, so ``dq_r = r dq2``. The velocity command rises from 0 to ``v``
    (minimum-jerk, ``t_ramp`` s from ``t_start``) and, if ``t_stop`` is given, falls back to 0
    over ``t_ramp`` s from ``t_stop``. In steady state ``dq = v/r``.

    Args:
      dt: s. v: travel velocity, m/s. r: wheel radius, m (Sec. 6.1.7: 0.2 m).
      t_ramp: velocity ramp time, s (> 0). t_start: s. duration: total, s.
      t_stop: start of the ramp down, s (None: keep going).
    Returns: q in rad, dq in rad/s, ddq in rad/s^2.
    """
    if r <= 0:
        raise ParamError(f"constant_velocity: r = {r} m is out of range: must be > 0")
    if t_ramp <= 0:
        raise ParamError(f"constant_velocity: t_ramp = {t_ramp} s is out of range: must be > 0")
    t = _sample_times(duration, dt)
    w = v / r  # rad/s
    s, ds, _ = minimum_jerk((t - t_start) / t_ramp)
    q = w * t_ramp * _mj_integral((t - t_start) / t_ramp)
    dq = w * s
    ddq = w * ds / t_ramp
    if t_stop is not None:
        if t_stop < t_start + t_ramp:
            raise ParamError(f"constant_velocity: t_stop = {t_stop} s must be >= t_start + t_ramp")
        s2, ds2, _ = minimum_jerk((t - t_stop) / t_ramp)
        q -= w * t_ramp * _mj_integral((t - t_stop) / t_ramp)
        dq -= w * s2
        ddq -= w * ds2 / t_ramp
    return Command(t, q, dq, ddq)


# --------------------------------------------------------------------------------------------
# The thesis trajectories
# --------------------------------------------------------------------------------------------

_PI = math.pi


def ch4(dt: float, t_start: float = 1.0, t_end_hold: float = 2.0) -> Command:
    """RWP crossbar command in the manner of Fig. 4.6 (Sec. 4.5.1) -- an APPROXIMATION.

    The text says only that the crossbar (a symmetric reaction wheel, so ``q2`` is unbounded)
    tracks a command made of fast moves, with a hard stop of the crossbar at about 11.5 s that
    makes the stilts slip. The figure's data is not in the text; this sequence of ramps and sines
    is a plausible stand-in with the same kind of content:

    ===== =================================================== ===========
    piece what                                                duration s
    ===== =================================================== ===========
    1     ramp 0 -> pi/2                                      0.5
    2     hold                                                1.0
    3     ramp pi/2 -> -pi/2                                  0.7
    4     hold                                                1.0
    5     ramp -pi/2 -> 0                                     0.5
    6     hold                                                1.0
    7     sine about 0, amplitude pi/4, 1 Hz, 0.5 s fades     4.0
    8     hold                                                1.0
    9     ramp 0 -> 2 pi (one whole turn of the wheel)        0.8
    10    hold                                                1.5
    11    ramp 2 pi -> 0                                      1.0
    ===== =================================================== ===========

    With the default ``t_start = 1 s`` piece 9 ends, with the hardest stop of the sequence
    (peak deceleration 5.8 * 2 pi/0.8^2 = 57 rad/s^2), at 11.5 s, where Sec. 4.5.1 reports the
    slip. Ramps are minimum-jerk. Units: rad.
    """
    segs = [
        Segment("ramp", 0.5, target=_PI / 2),
        Segment("hold", 1.0),
        Segment("ramp", 0.7, target=-_PI / 2),
        Segment("hold", 1.0),
        Segment("ramp", 0.5, target=0.0),
        Segment("hold", 1.0),
        Segment("sine", 4.0, amplitude=_PI / 4, frequency=1.0, fade=0.5),
        Segment("hold", 1.0),
        Segment("ramp", 0.8, target=2 * _PI),
        Segment("hold", 1.5),
        Segment("ramp", 1.0, target=0.0),
    ]
    return piecewise(segs, dt, 0.0, t_start, t_end_hold)


# Ch.5 pieces, (name, Segment); the names label the pieces for tests and plots.
_CH5_SLOW_AMPLITUDE = 0.75 * _PI  # rad: "nearly the entire range of motion of the upper link"
_CH5_PIECES = [
    ("slow_sine", Segment("sine", 8.0, amplitude=_CH5_SLOW_AMPLITUDE, frequency=0.125, fade=2.0)),
    ("hold1", Segment("hold", 1.0)),
    ("fast_sine_upright", Segment("sine", 3.0, amplitude=_PI / 6, frequency=2.0, fade=0.5)),
    ("hold2", Segment("hold", 1.0)),
    ("ramp1", Segment("ramp", 0.35, target=-_PI / 2)),
    ("hold3", Segment("hold", 1.0)),
    ("ramp2", Segment("ramp", 0.35, target=0.0)),
    ("hold4", Segment("hold", 1.0)),
    ("ramp3", Segment("ramp", 0.35, target=-_PI / 2)),
    ("hold5", Segment("hold", 1.0)),
    ("fast_sine_bent", Segment("sine", 3.0, amplitude=_PI / 6, frequency=2.0, fade=0.5)),
    ("hold6", Segment("hold", 1.0)),
    ("ramp_back", Segment("ramp", 0.7, target=0.0)),
]


def ch5_pieces(t_start: float = 1.0) -> list[tuple[str, float, Segment]]:
    """The Ch.5 pieces as ``(name, start time s, Segment)``, for tests and plot annotations."""
    out, t0 = [], t_start
    for name, seg in _CH5_PIECES:
        out.append((name, t0, seg))
        t0 += seg.duration
    return out


def ch5(dt: float, t_start: float = 1.0, t_end_hold: float = 2.0) -> Command:
    """The whole Ch.5 trajectory of the inverted double pendulum (Sec. 5.3, Fig. 5.2).

    From the text of Sec. 5.3, in order (upper-link angle q2, rad):

    1. a slow sine covering nearly the whole range of the upper link: here amplitude ``3 pi/4``
       (an assumption: the text says only "nearly the entire range"), one cycle of 8 s
       (0.125 Hz) with 2 s fades;
    2. a fast sine about upright: amplitude ``pi/6``, 2 Hz (thesis), 3 s (6 cycles, 0.5 s fades);
    3. three fast ramps of magnitude ``pi/2``, 0.35 s each (thesis): 0 -> -pi/2 -> 0 -> -pi/2,
       1 s holds between;
    4. a fast sine about ``-pi/2`` (the bent configuration): ``pi/6``, 2 Hz (thesis), 3 s;
    5. the slow ramp back to upright, 0.7 s (thesis).

    Holds of 1 s separate the pieces (an assumption, consistent with the figure's ~20 s span).
    The thesis starts tracking at t = 5 s after self-righting; here the robot starts balanced
    and the command starts after ``t_start`` (default 1 s settle; ``t_start = 5`` reproduces the
    thesis's time axis, putting the three ramps at 18.0, 19.35 and 20.7 s, cf. the slip during
    the ramps at 19 s in Sec. 5.3).
    The piece start times are given by :func:`ch5_pieces`.
    """
    return piecewise([s for _, s in _CH5_PIECES], dt, 0.0, t_start, t_end_hold)


def ch6(dt: float, t_start: float = 1.0, t_end_hold: float = 2.0) -> Command:
    """The Ch.6 rolling-contact trajectory: ramps and a ``pi/2``-amplitude sine (Figs. 6.3/6.4).

    The same command for Figs. 6.3, 6.4, 6.7, 6.9, 6.12 and 6.15 (Secs. 6.1.2, 6.1.4, 6.1.6,
    6.1.7, 6.2.4: "the same trajectory"). The text gives "ramps and a sine wave with an amplitude
    of pi/2", three ramps in the physical run (the first at 5 s, Sec. 6.1.6); the timings here
    are chosen (upper-link angle q2, rad):

    ===== =================================================== ===========
    piece what                                                duration s
    ===== =================================================== ===========
    1     ramp 0 -> pi/2                                      0.5
    2     hold                                                1.5
    3     ramp pi/2 -> -pi/2                                  1.0
    4     hold                                                1.5
    5     ramp -pi/2 -> 0                                     0.5
    6     hold                                                1.5
    7     sine about 0, amplitude pi/2, 0.5 Hz, 1 s fades     6.0
    ===== =================================================== ===========

    ``t_start = 1 s`` by default (simulations start upright at rest); ``t_start = 5`` matches the
    physical experiment of Sec. 6.1.6.
    """
    segs = [
        Segment("ramp", 0.5, target=_PI / 2),
        Segment("hold", 1.5),
        Segment("ramp", 1.0, target=-_PI / 2),
        Segment("hold", 1.5),
        Segment("ramp", 0.5, target=0.0),
        Segment("hold", 1.5),
        Segment("sine", 6.0, amplitude=_PI / 2, frequency=0.5, fade=1.0),
    ]
    return piecewise(segs, dt, 0.0, t_start, t_end_hold)


# --------------------------------------------------------------------------------------------
# Command files
# --------------------------------------------------------------------------------------------


def load_csv(path: str | Path, dt: float) -> Command:
    """Read a command file (CSV, header line ``t,q``) and resample it at ``dt``.

    Format (DESIGN.md, "Contracts"): a header line ``t,q``, then one ``t,q`` pair per line: time
    in s starting at 0, strictly increasing, uniform or not; the actuated joint's command in rad
    (m for Skippy's q10). The command is linearly interpolated onto ``0, dt, 2 dt, ... <= t_end``;
    ``dq`` and ``ddq`` are second-order finite differences of the resampled ``q``. Blank lines
    are skipped.

    Raises:
      ParamError (a ``ValueError``; the CLI prints it as one ``skippy: error:`` line, exit status 2):
        naming the file and line for a missing file, a missing/wrong header (and the missing
        column), a row without exactly two numbers, a NaN or infinite value, a first time that is
        not 0, times that do not increase (duplicate or decreasing), or fewer than 2 data rows.
    """
    path = Path(path)
    if not (dt > 0 and math.isfinite(dt)):
        raise ParamError(f"{path}: dt = {dt!r} s is not valid: must be finite and > 0")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = [(i + 1, row) for i, row in enumerate(csv.reader(fh))
                    if row and any(c.strip() for c in row)]
    except FileNotFoundError:
        raise ParamError(f"{path}: command file not found (expected a CSV file with a header line 't,q')") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ParamError(f"{path}: cannot read the command file: {e}") from None
    if not rows:
        raise ParamError(f"{path}: empty file: expected a header line 't,q'")
    line, header = rows[0]
    cols = [c.strip().lower() for c in header]
    if cols != ["t", "q"]:
        gone = [c for c in ("t", "q") if c not in cols]
        what = f" (missing column {' and '.join(repr(c) for c in gone)})" if gone else ""
        raise ParamError(f"{path}:{line}: missing header: expected 't,q', got {','.join(header)!r}{what}")
    ts, qs = [], []
    for line, row in rows[1:]:
        if len(row) != 2:
            raise ParamError(f"{path}:{line}: expected 2 values 't,q', got {len(row)}: {row!r}")
        try:
            tv, qv = float(row[0]), float(row[1])
        except ValueError:
            raise ParamError(f"{path}:{line}: not a number: {','.join(row)!r}") from None
        if not (math.isfinite(tv) and math.isfinite(qv)):
            raise ParamError(f"{path}:{line}: NaN or infinite value: t = {tv}, q = {qv}")
        if not ts and tv != 0.0:
            raise ParamError(f"{path}:{line}: t must start at 0 s, got t = {tv} s")
        if ts and tv <= ts[-1]:
            why = "duplicate time" if tv == ts[-1] else "decreasing time"
            raise ParamError(
                f"{path}:{line}: t is not strictly increasing ({why}): t = {tv} s after t = {ts[-1]} s")
        ts.append(tv)
        qs.append(qv)
    if len(ts) < 2:
        raise ParamError(f"{path}: {len(ts)} data row(s): need at least 2 rows of 't,q'")
    t_src, q_src = np.asarray(ts), np.asarray(qs)
    t = _sample_times(float(t_src[-1]), dt)
    q = np.interp(t, t_src, q_src)
    if len(t) >= 3:
        dq = np.gradient(q, dt, edge_order=2)
        ddq = np.gradient(dq, dt, edge_order=2)
    else:
        dq = np.gradient(q, dt) if len(t) == 2 else np.zeros_like(q)
        ddq = np.zeros_like(q)
    return Command(t, q, dq, ddq)


# --------------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------------

COMMANDS: dict[str, Callable[..., Command]] = {
    "ch4": ch4,
    "ch5": ch5,
    "ch6": ch6,
    "smooth_step": smooth_step,
    "constant_velocity": constant_velocity,
    "hold": hold,
}


def get_command(name: str, dt: float, **kw) -> Command:
    """A named command of :data:`COMMANDS` sampled at ``dt`` (s); ``kw`` go to its function.

    A name ending in ``.csv`` is read with :func:`load_csv`.
    """
    if name.endswith(".csv"):
        return load_csv(name, dt)
    try:
        fn = COMMANDS[name]
    except KeyError:
        raise ParamError(
            f"command {name!r} is not known: must be one of {sorted(COMMANDS)} or a .csv file"
        ) from None
    return fn(dt, **kw)
