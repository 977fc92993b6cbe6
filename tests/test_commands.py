"""Tests of skippy_jax.signals.commands: smoothness, the thesis's piece parameters, the CSV loader.

References: finite differences of the sampled q (their O(dt^2) error is known), closed forms
(minimum-jerk integrals, v/r), the thesis's numbers for the Ch.5 pieces (Sec. 5.3).
"""

import math

import numpy as np
import pytest

from skippy_jax.signals import commands as C

DT = 1e-3
NAMES = sorted(C.COMMANDS)


def _cumtrapz(x, dt):
    return np.concatenate([[0.0], np.cumsum((x[1:] + x[:-1]) / 2 * dt)])


def _consistency(cmd, dt):
    """How far dq, ddq are from being the derivatives of q, dq.

    Returns (pointwise central difference of q vs dq, integral of dq vs q, integral of ddq vs dq),
    max abs over the run. The integrals (trapezoid) are used for ddq because the minimum-jerk
    pieces have a jump in jerk at their ends, where a central difference of dq has an O(dt) error
    by construction; the trapezoid integral's error stays O(dt^2).
    """
    t, q, dq, ddq = cmd
    e0 = np.max(np.abs((q[2:] - q[:-2]) / (2 * dt) - dq[1:-1]))
    e1 = np.max(np.abs(_cumtrapz(dq, dt) - (q - q[0])))
    e2 = np.max(np.abs(_cumtrapz(ddq, dt) - (dq - dq[0])))
    return np.array([e0, e1, e2])


@pytest.mark.parametrize("name", NAMES)
def test_commands_are_smooth_and_consistent(name):
    """Every registered command: uniform time from 0; dq, ddq are the derivatives of q, dq; no jumps.

    * A central difference of q matches dq to dt^2/6 max|jerk|; the jerk is at most
      60 (pi/2)/0.35^3 = 2.2e3 rad/s^3 (the 0.35 s ramps), so < 4e-4 at dt = 1 ms: tolerance 1e-3.
    * The trapezoid integrals of dq and ddq reproduce q and dq with an error that is < 1e-3 and
      falls by 4x (3.9-4.1) when dt halves: a pure O(dt^2) quadrature error, which an inconsistent
      derivative would not give.
    * The largest sample-to-sample change of q, dq and ddq halves when dt halves (1.8-2.2), as
      for a continuous signal; a jump would not shrink.
    """
    cmd = C.get_command(name, DT)
    t = cmd.t
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), DT, rtol=1e-9)
    assert len(t) == len(cmd.q) == len(cmd.dq) == len(cmd.ddq)
    fine = C.get_command(name, DT / 2)
    e, ef = _consistency(cmd, DT), _consistency(fine, DT / 2)
    assert e[0] < 1e-3 and e[1] < 1e-3 and e[2] < 1e-3, e
    for a, b in zip(e[1:], ef[1:]):
        if a > 1e-12:
            assert 3.9 < a / b < 4.1, (e, ef)
    for a, b in zip(cmd[1:], fine[1:]):
        da, db = np.max(np.abs(np.diff(a))), np.max(np.abs(np.diff(b)))
        if da < 1e-12:  # constant (hold)
            continue
        assert 1.8 < da / db < 2.2, (name, da, db)
    # Starts at rest (the loop starts in equilibrium); ends at rest except the travelling wheel.
    assert abs(cmd.dq[0]) < 1e-12 and abs(cmd.ddq[0]) < 1e-12
    if name != "constant_velocity":
        assert abs(cmd.dq[-1]) < 1e-12 and abs(cmd.ddq[-1]) < 1e-12


def test_ch5_pieces_match_the_thesis():
    """Sec. 5.3: pi/2 ramps of 0.35 s (three), 2 Hz pi/6 sines about 0 and about -pi/2, a 0.7 s
    ramp back to upright, a slow sine of nearly the whole range first. Checks the piece table and
    the sampled signal. Piece starts and sine peaks fall on the 1 ms grid and the envelopes are 1
    at the inner peaks, so the sampled extremes equal the amplitudes up to round-off: 1e-9 rad.
    """
    pieces = C.ch5_pieces(t_start=5.0)
    names = [p[0] for p in pieces]
    assert [n for n in names if n.startswith("ramp")] == ["ramp1", "ramp2", "ramp3", "ramp_back"]
    by = {n: (t0, s) for n, t0, s in pieces}
    assert by["slow_sine"][0] == 5.0  # tracking starts at 5 s in Fig. 5.2
    for r in ("ramp1", "ramp2", "ramp3"):
        assert by[r][1].duration == 0.35
    assert by["ramp_back"][1].duration == 0.7 and by["ramp_back"][1].target == 0.0
    for s in ("fast_sine_upright", "fast_sine_bent"):
        assert by[s][1].frequency == 2.0 and by[s][1].amplitude == pytest.approx(math.pi / 6)

    cmd = C.ch5(DT, t_start=5.0)
    t, q = cmd.t, cmd.q

    def window(name):
        t0, s = by[name]
        return (t >= t0 - 1e-9) & (t <= t0 + s.duration + 1e-9)

    def value_at(tt):
        return q[int(round(tt / DT))]

    # Ramps: pi/2 in 0.35 s each, 0 -> -pi/2 -> 0 -> -pi/2, at rest at both ends.
    levels = [0.0, -math.pi / 2, 0.0, -math.pi / 2]
    for i, r in enumerate(("ramp1", "ramp2", "ramp3")):
        t0, s = by[r]
        assert value_at(t0) == pytest.approx(levels[i], abs=1e-12)
        assert value_at(t0 + 0.35) == pytest.approx(levels[i + 1], abs=1e-12)
        assert abs(levels[i + 1] - levels[i]) == pytest.approx(math.pi / 2)
        # Moving during exactly the 0.35 s (minimum-jerk: still at rest at the end points).
        m = window(r)
        assert np.all(np.abs(cmd.dq[m][1:-1]) > 0)
    # Fast sines: amplitude pi/6 about 0 and about -pi/2, 2 Hz (zero crossings of q - centre).
    for name, centre in (("fast_sine_upright", 0.0), ("fast_sine_bent", -math.pi / 2)):
        m = window(name)
        d = q[m] - centre
        np.testing.assert_allclose([d.max(), -d.min()], math.pi / 6, atol=1e-9)
        crossings = np.sum(np.diff(np.sign(d[1:-1])) != 0)
        assert crossings == 2 * 2.0 * by[name][1].duration - 1  # 6 cycles -> 11 inner crossings
    # Slow sine: nearly the whole range, +-3 pi/4, about upright.
    m = window("slow_sine")
    np.testing.assert_allclose([q[m].max(), -q[m].min()], 0.75 * math.pi, atol=1e-9)
    # Ramp back: -pi/2 to 0 in 0.7 s, then the end hold at 0.
    t0, _ = by["ramp_back"]
    assert value_at(t0) == pytest.approx(-math.pi / 2, abs=1e-12)
    assert value_at(t0 + 0.7) == pytest.approx(0.0, abs=1e-12)
    assert np.all(q[t > t0 + 0.7] == 0.0)
    # A 1 s settle by default instead of the thesis's 5 s start.
    assert C.ch5_pieces()[0][1] == 1.0
    np.testing.assert_allclose(C.ch5(DT).q[:1000], 0.0)


def test_ch6_and_ch4_shapes():
    """ch6: ramps to +-pi/2 and a pi/2-amplitude sine (Sec. 6.1.6), starting at rest at 0.
    ch4: moves of the RWP crossbar including a whole turn (2 pi). Extremes fall on the 1 ms grid
    (ramp ends, sine peaks): round-off tolerance 1e-9 rad."""
    c6 = C.ch6(DT)
    np.testing.assert_allclose([c6.q.max(), -c6.q.min()], math.pi / 2, atol=1e-9)
    assert c6.q[0] == 0.0 and c6.q[-1] == pytest.approx(0.0, abs=1e-12)
    c4 = C.ch4(DT)
    np.testing.assert_allclose(c4.q.max(), 2 * math.pi, atol=1e-12)
    assert C.ch6(DT, t_start=5.0).t[-1] == pytest.approx(c6.t[-1] + 4.0)


def test_constant_velocity_steady_state():
    """Sec. 6.1.7: q2 = integral of v_cmd/r; in steady state dq = v/r exactly (2.5 rad/s for
    0.5 m/s on the 0.2 m wheel); q equals the trapezoidal integral of dq to O(dt^2) (1e-6 rad);
    the ramp takes t_ramp; with t_stop it comes back to rest."""
    v, r = 0.5, 0.2
    c = C.constant_velocity(DT, v=v, r=r, t_ramp=1.0, t_start=1.0, duration=6.0)
    steady = c.t >= 2.0
    np.testing.assert_allclose(c.dq[steady], v / r, rtol=1e-14)
    np.testing.assert_allclose(c.ddq[steady], 0.0, atol=1e-12)
    np.testing.assert_allclose(c.dq[c.t <= 1.0], 0.0, atol=1e-14)
    integ = np.concatenate([[0.0], np.cumsum((c.dq[1:] + c.dq[:-1]) / 2 * DT)])
    np.testing.assert_allclose(c.q, integ, atol=1e-6)
    # After the ramp, q grows at v/r from the ramp's half-way point: q(t) = v/r (t - 1.5).
    np.testing.assert_allclose(c.q[steady], v / r * (c.t[steady] - 1.5), atol=1e-12)
    c2 = C.constant_velocity(DT, v=v, r=r, t_ramp=1.0, t_start=1.0, duration=8.0, t_stop=4.0)
    np.testing.assert_allclose(c2.dq[c2.t >= 5.0], 0.0, atol=1e-12)
    np.testing.assert_allclose(c2.q[-1], v / r * 3.0, rtol=1e-12)  # 3 s at full speed in total
    with pytest.raises(ValueError, match="r ="):
        C.constant_velocity(DT, r=0.0)


def test_smooth_step_and_hold():
    """smooth_step: q0 before, q0 + A after the rise, monotonic between (closed form
    10 tau^3 - 15 tau^4 + 6 tau^5 at mid-rise = 1/2). hold: Skippy's q10 = 0.048 m (Sec. 7.4)."""
    c = C.smooth_step(DT, amplitude=0.3, t_step=1.0, rise=0.5, duration=2.0, q0=0.1)
    assert np.all(c.q[c.t <= 1.0] == 0.1)
    np.testing.assert_allclose(c.q[c.t >= 1.5], 0.4, atol=1e-15)
    assert np.all(np.diff(c.q) >= 0)
    assert c.q[1250] == pytest.approx(0.25, abs=1e-12)
    h = C.get_command("hold", DT, value=0.048, duration=1.0)
    assert np.all(h.q == 0.048) and np.all(h.dq == 0) and len(h.t) == 1001


def test_registry():
    """get_command knows every name in COMMANDS and rejects an unknown one with the list."""
    assert {"ch4", "ch5", "ch6", "smooth_step", "constant_velocity", "hold"} <= set(C.COMMANDS)
    with pytest.raises(ValueError, match="not known"):
        C.get_command("ch9", DT)
    with pytest.raises(ValueError, match="dt"):
        C.get_command("ch5", 0.0)


# --------------------------------------------------------------------------------------------
# CSV command files
# --------------------------------------------------------------------------------------------


def _write(tmp_path, text, name="cmd.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_load_csv_uniform(tmp_path):
    """A uniform file at the same dt round-trips exactly; dq of a linear ramp is its slope
    (second-order differences are exact on a line)."""
    t = np.arange(0, 1.0 + 1e-9, 0.01)
    q = 0.5 * t
    p = _write(tmp_path, "t,q\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in zip(t, q)))
    c = C.load_csv(p, 0.01)
    np.testing.assert_allclose(c.t, t, atol=1e-12)
    np.testing.assert_allclose(c.q, q, atol=1e-12)
    np.testing.assert_allclose(c.dq, 0.5, atol=1e-9)
    np.testing.assert_allclose(c.ddq, 0.0, atol=1e-6)


def test_load_csv_nonuniform_interpolates(tmp_path):
    """A non-uniform file is linearly interpolated onto the dt grid: compared with numpy.interp
    at the grid points and with hand values at the knots (exact)."""
    p = _write(tmp_path, "t,q\n0,0\n0.3,1.5\n1.0,1.5\n1.2,0\n\n")
    c = C.load_csv(p, 0.1)
    np.testing.assert_allclose(c.t, np.arange(13) * 0.1, atol=1e-12)
    np.testing.assert_allclose(c.q, np.interp(c.t, [0, 0.3, 1.0, 1.2], [0, 1.5, 1.5, 0]),
                               atol=1e-12)
    assert c.q[3] == pytest.approx(1.5) and c.q[1] == pytest.approx(0.5)
    # Header with spaces and a byte-order mark is accepted.
    p2 = _write(tmp_path, "\ufeff t , q \n0,1\n1,2\n", "bom.csv")
    assert C.load_csv(p2, 0.5).q.tolist() == pytest.approx([1.0, 1.5, 2.0])


BAD = {
    "missing_header": ("0,0\n1,1\n", r"cmd\.csv:1: missing header"),
    "wrong_header": ("time,angle\n0,0\n1,1\n", r"cmd\.csv:1: missing header"),
    "non_monotonic": ("t,q\n0,0\n0.5,1\n0.4,2\n", r"cmd\.csv:4: t is not strictly increasing"),
    "repeated_time": ("t,q\n0,0\n0.5,1\n0.5,2\n", r"cmd\.csv:4: t is not strictly increasing"),
    "nan": ("t,q\n0,0\n0.5,nan\n1,2\n", r"cmd\.csv:3: NaN or infinite"),
    "not_from_zero": ("t,q\n0.1,0\n0.5,1\n", r"cmd\.csv:2: t must start at 0"),
    "one_row": ("t,q\n0,0\n", r"cmd\.csv: 1 data row\(s\): need at least 2"),
    "no_rows": ("t,q\n", r"cmd\.csv: 0 data row\(s\)"),
    "not_a_number": ("t,q\n0,0\n0.5,abc\n", r"cmd\.csv:3: not a number"),
    "three_columns": ("t,q\n0,0,1\n", r"cmd\.csv:2: expected 2 values"),
    "empty": ("", r"cmd\.csv: empty file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_load_csv_bad_file(tmp_path, case):
    """Each bad file raises ValueError naming the file, the line and the problem."""
    text, pattern = BAD[case]
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=pattern):
        C.load_csv(p, 0.01)


def test_get_command_reads_csv(tmp_path):
    p = _write(tmp_path, "t,q\n0,0\n1,1\n")
    c = C.get_command(str(p), 0.25)
    np.testing.assert_allclose(c.q, [0, 0.25, 0.5, 0.75, 1.0])
