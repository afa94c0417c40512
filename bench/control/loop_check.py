"""The real closed loop measured from logged reference and output, beside its design (SPEC §14).

A self-tuner's own figures come from its estimated model with the controller designed for
it, so they equal the design by construction. These come from the data alone: the step
figures of the response to the reference's steps (overshoot, 10–90 % rise time, settling
time into a band, steady-state error) and the closed-loop pole pair fitted to the same
samples. Pole placement leaves the plant's zeros in the loop (``y = z^-nk B H / T r``), so the
poles are fitted with that numerator's shape (the estimated B) and a free gain, by output
error (`closed_loop_poles_from`): a plain ARX(2, 2) fit of a loop with more zeros than it has
moves its poles to stand in for them. `design_loop` gives the same figures for the design
itself (``[T/B]₁ z^-nk B / T`` with T from ``desired_poles``), so measured and designed are
computed by one rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal

from drivers.errors import BadValue

from . import _checks
from .poleplace import desired_poles
from .response import step_figures


@dataclass(frozen=True)
class LoopFigures:
    """Step-response figures and closed-loop poles of one loop (measured or designed).

    Attributes:
        overshoot_pct: mean overshoot over the steps, % of the step.
        rise_time_s: mean 10–90 % rise time over the steps, s (None if a step never reaches 90 %).
        settling_time_s: mean time to stay within ``band`` of the new level, s (None if a step
            never settles before the next one).
        steady_state_error_pct: mean |output − reference| over the settled samples, % of the step.
        poles: the closed-loop pole pair (complex), from the ARX(2, 2) fit of r → y.
        steps: how many steps were judged.
    """

    overshoot_pct: float
    rise_time_s: float | None
    settling_time_s: float | None
    steady_state_error_pct: float
    poles: np.ndarray
    steps: int

    def as_dict(self) -> dict[str, object]:
        """Plain JSON: poles as ``[re, im]`` pairs."""
        return {"overshoot_pct": self.overshoot_pct, "rise_time_s": self.rise_time_s,
                "settling_time_s": self.settling_time_s, "steady_state_error_pct": self.steady_state_error_pct,
                "poles": [[float(p.real), float(p.imag)] for p in self.poles], "steps": self.steps}


def _timing(r: np.ndarray, y: np.ndarray, edges: np.ndarray, fs: float,
            band: float) -> tuple[float | None, float | None]:
    """Mean 10–90 % rise time and settling time (s) of the steps at ``edges``."""
    ends = np.append(edges[1:], r.size)
    rises, settles = [], []
    for edge, end in zip(edges, ends):
        before, after = r[edge - 1], r[edge]
        step = after - before
        progress = (y[edge:end] - before) / step
        ten, ninety = np.flatnonzero(progress >= 0.1), np.flatnonzero(progress >= 0.9)
        rises.append((ninety[0] - ten[0]) / fs if ten.size and ninety.size else None)
        outside = np.flatnonzero(np.abs(progress - 1.0) > band)
        last = outside[-1] + 1 if outside.size else 0
        settles.append(last / fs if last < end - edge else None)
    return _mean_or_none(rises), _mean_or_none(settles)


def _mean_or_none(values: list[float | None]) -> float | None:
    """The mean, or None when any step has no value (it never got there)."""
    return None if any(v is None for v in values) else float(np.mean(values))


def period_average(r: np.ndarray, y: np.ndarray, start: int, period: int, copies: int = 3
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``r`` and ``y`` from ``start`` averaged over their whole periods, the mean period repeated
    ``copies`` times: the periodic response adds, measurement noise and quantisation average down.

    Raises:
        BadValue: less than one whole period after ``start``.
    """
    r, y = np.asarray(r, dtype=float), np.asarray(y, dtype=float)
    whole = (r.size - start) // period
    if whole < 1:
        raise BadValue("record after start", r.size - start, f"at least one period of {period} samples")
    mean_y = y[start:start + whole * period].reshape(whole, period).mean(axis=0)
    return np.tile(r[start:start + period], copies), np.tile(mean_y, copies)


def closed_loop_poles_from(r: np.ndarray, y: np.ndarray, numerator: np.ndarray, guess: np.ndarray,
                           skip: int = 0) -> np.ndarray:
    """The pole pair of ``y = g·numerator/(1 + t1 z⁻¹ + t2 z⁻²) r`` best fitting ``y`` (output error).

    Args:
        r, y: reference and output records.
        numerator: the loop's numerator shape, delay zeros first (``z^-nk B``); its gain is fitted.
        guess: ``[t1, t2]`` to start from (the design's).
        skip: leading samples left out of the error (the filter's start-up).
    """
    shape = np.asarray(numerator, dtype=float) / np.sum(numerator)
    r, y = np.asarray(r, dtype=float), np.asarray(y, dtype=float)

    def residual(p: np.ndarray) -> np.ndarray:
        return (scipy.signal.lfilter(p[2] * shape, np.r_[1.0, p[:2]], r) - y)[skip:]

    fit = scipy.optimize.least_squares(residual, np.r_[guess, 1.0 + np.sum(guess)])
    return np.roots(np.r_[1.0, fit.x[:2]])


def natural_frequency_and_damping(poles: np.ndarray, fs: float) -> tuple[float, float]:
    """ωn (rad/s) and ζ of a discrete pole pair mapped back by ``s = fs·ln z`` (the slower pole's
    pair when both are real)."""
    z = complex(np.asarray(poles, dtype=complex)[np.argmax(np.abs(poles))])
    if z == 0:
        return float("inf"), 1.0
    s = np.log(z) * fs
    return float(abs(s)), float(-s.real / abs(s))


def measure_loop(r: np.ndarray, y: np.ndarray, fs: float, start: int = 0, band: float = 0.05,
                 settled: int = 5, nk: int = 1, period: int | None = None, b: np.ndarray | None = None,
                 guess: np.ndarray | None = None) -> LoopFigures:
    """The loop's figures from reference ``r`` and output ``y`` (same units), judged from ``start``.

    Args:
        r: reference, piecewise constant (square wave or step).
        y: measured output, same length.
        fs: sample rate, Hz.
        start: first sample judged (skip the switch-on transient here).
        band: settling band, a fraction of the step.
        settled: samples before each next step averaged for the steady-state error.
        nk: delay of the r → y fit, samples (the loop's computation and input delay).
        period: a periodic reference's period, samples: the record from ``start`` is first
            averaged over its whole periods (`period_average`), as Groves averaged his
            square-wave responses; None judges every step of the raw record.
        b: the plant's B (``[b0, b1, …]``), the zeros the loop keeps (default: none, ``b = [1]``).
        guess: ``[t1, t2]`` the pole fit starts from (default: a pair at 0.5).

    Raises:
        BadValue: no whole step after ``start``, or data that do not determine the fit.
    """
    r, y = np.asarray(r, dtype=float), np.asarray(y, dtype=float)
    fs = _checks.positive("sample rate fs", fs)
    if period is not None:
        r, y = period_average(r, y, start, period)
        start = 1
    steps = step_figures(r, y, start=start, settled=settled)
    sizes = np.abs(r[steps.edges] - r[steps.edges - 1])
    rise, settle = _timing(r, y, steps.edges, fs, band)
    numerator = np.r_[np.zeros(nk), 1.0 if b is None else np.asarray(b, dtype=float)]
    poles = closed_loop_poles_from(r[start:], y[start:], numerator,
                                   np.array([-1.0, 0.25]) if guess is None else np.asarray(guess, dtype=float),
                                   skip=period or 0)
    return LoopFigures(overshoot_pct=float(np.mean(steps.overshoot_pct)), rise_time_s=rise, settling_time_s=settle,
                       steady_state_error_pct=float(np.mean(100.0 * np.abs(steps.steady_state_error) / sizes)),
                       poles=poles, steps=int(steps.edges.size))


def design_loop(r: np.ndarray, wn: float, zeta: float, fs: float, start: int = 0, band: float = 0.05,
                settled: int = 5, nk: int = 1, period: int | None = None, b: np.ndarray | None = None
                ) -> LoopFigures:
    """The same figures for the design: ``r`` through ``[T/B]₁ z^-nk B/T``, T from `desired_poles`."""
    t = np.r_[1.0, desired_poles(wn, zeta, fs)]
    b = np.array([1.0]) if b is None else np.asarray(b, dtype=float)
    num = np.r_[np.zeros(nk), b] * t.sum() / b.sum()
    designed = scipy.signal.lfilter(num, t, np.asarray(r, dtype=float))
    figures = measure_loop(r, designed, fs, start, band, settled, nk, period, b, t[1:])
    # The designed poles are exact; say so rather than refit them.
    return LoopFigures(figures.overshoot_pct, figures.rise_time_s, figures.settling_time_s,
                       figures.steady_state_error_pct, np.roots(t), figures.steps)


@dataclass(frozen=True)
class Tolerance:
    """How far the measured loop may be from its design and still be on design.

    Attributes:
        overshoot_pct: |measured − designed| overshoot, percentage points.
        rise_time_rel: |measured − designed| rise time, a fraction of the designed one.
        steady_state_error_pct: measured steady-state error, % of the step (the caller raises
            it to what the actuator's resolution allows, `with_floor`).
        wn_rel: |measured − designed| ωn of the closed-loop pole pair, a fraction of the design's.
        zeta: |measured − designed| ζ of the pair.
    """

    overshoot_pct: float = 10.0
    rise_time_rel: float = 0.5
    steady_state_error_pct: float = 5.0
    wn_rel: float = 0.25
    zeta: float = 0.15

    def with_floor(self, steady_state_error_pct: float) -> Tolerance:
        """The same, with the steady-state error allowed at least ``steady_state_error_pct``."""
        return Tolerance(self.overshoot_pct, self.rise_time_rel,
                         max(self.steady_state_error_pct, steady_state_error_pct), self.wn_rel, self.zeta)

    def as_dict(self) -> dict[str, float]:
        """Plain JSON."""
        return {"overshoot_pct": self.overshoot_pct, "rise_time_rel": self.rise_time_rel,
                "steady_state_error_pct": self.steady_state_error_pct, "wn_rel": self.wn_rel, "zeta": self.zeta}


def off_design(measured: LoopFigures, designed: LoopFigures, tolerance: Tolerance, fs: float) -> list[str]:
    """Each figure out of tolerance, in words (empty: on design)."""
    out = []
    if abs(measured.overshoot_pct - designed.overshoot_pct) > tolerance.overshoot_pct:
        out.append(f"overshoot {measured.overshoot_pct:.1f} % against the design's {designed.overshoot_pct:.1f} % "
                   f"(± {tolerance.overshoot_pct:g} points)")
    if measured.rise_time_s is None or designed.rise_time_s is None:
        out.append("a step never rose to 90 %")
    elif abs(measured.rise_time_s - designed.rise_time_s) > tolerance.rise_time_rel * designed.rise_time_s:
        out.append(f"rise time {1e3 * measured.rise_time_s:.1f} ms against the design's "
                   f"{1e3 * designed.rise_time_s:.1f} ms (± {100 * tolerance.rise_time_rel:g} %)")
    if measured.steady_state_error_pct > tolerance.steady_state_error_pct:
        out.append(f"steady-state error {measured.steady_state_error_pct:.1f} % of the step "
                   f"(over {tolerance.steady_state_error_pct:g} %)")
    wn, zeta = natural_frequency_and_damping(measured.poles, fs)
    wn_design, zeta_design = natural_frequency_and_damping(designed.poles, fs)
    if abs(wn - wn_design) > tolerance.wn_rel * wn_design or abs(zeta - zeta_design) > tolerance.zeta:
        out.append(f"closed-loop poles at ωn {wn:.0f} rad/s, ζ {zeta:.2f} against the design's "
                   f"{wn_design:.0f} rad/s, "
                   f"{zeta_design:.2f} (± {100 * tolerance.wn_rel:g} %, ± {tolerance.zeta:g})")
    return out


LIMIT_CYCLE_SHARE_PCT, LIMIT_CYCLE_SWITCHES = 10.0, 5
"""A limit cycle: late in the reference's levels, the control at a limit in more than 10 % of the
measured samples, switching sides within a level at least 5 times. Default mill selftune runs,
seeds 0–2: 0–0.4 % and no switch; the same with the estimator frozen and the valve degraded at
1.5 s (``--converge-tol 1e-2 --error-floor 1e6 --fault plant-change:kgap=100,valve_wn_hz=15,
valve_zeta=0.1,tick=300``): 18–34 % and 11–32 switches. The demo's loop driven at ±4 V saturates
on each step (0 % late), at ±8 V it stays on the limit the reference asks beyond (100 %, no
switch): neither is a limit cycle."""


@dataclass(frozen=True)
class LimitCycle:
    """How a control signal sat on its limits while the reference held still: the sign of a limit cycle.

    A loop whose linear part is unstable cannot diverge on a rig whose command is bounded: the
    command runs into one limit, then the other, and the loop oscillates at the size the
    limits allow. A fit of r → y sees a bounded response there, so this is measured on u —
    over the second half of each reference level only (`late_in_level`), and a switch is one
    within such a half: a stable loop may saturate answering a large step (or stay on a limit
    the reference asks beyond), but does not swing from limit to limit while the reference
    holds still.

    Attributes:
        share_pct: samples with the control at either limit, % of those judged.
        switches: times it went from one limit to the other within a level (consecutive limit
            samples of one level's second half on opposite sides).
        samples: samples judged.
    """

    share_pct: float
    switches: int
    samples: int

    def holds(self, share_pct: float = LIMIT_CYCLE_SHARE_PCT, switches: int = LIMIT_CYCLE_SWITCHES) -> bool:
        """A limit cycle: at a limit in more than ``share_pct`` % of the samples, switching at least
        ``switches`` times."""
        return self.share_pct > share_pct and self.switches >= switches


def late_in_level(r: np.ndarray) -> np.ndarray:
    """For each sample of ``r``: the number of its constant level when it lies in that level's
    second half (from half way between one change of ``r`` and the next, or the record's end,
    to that change), else −1."""
    r = np.asarray(r, dtype=float)
    bounds = np.r_[0, np.flatnonzero(np.diff(r) != 0) + 1, r.size]
    level = np.full(r.size, -1)
    for number, (first, end) in enumerate(zip(bounds[:-1], bounds[1:])):
        level[(first + end) // 2:end] = number
    return level


def limit_cycle(u: np.ndarray, u_min: float, u_max: float, within: float = 0.0,
                levels: np.ndarray | None = None) -> LimitCycle:
    """`LimitCycle` figures of the control ``u`` against its limits ``u_min`` < ``u_max`` (same units).

    Args:
        within: how close to a limit counts as at it (an actuator that applies whole DAC codes
            applies a limit as the code nearest it: half a code's worth).
        levels: per sample, the reference level it is judged in, −1 for a sample not judged
            (`late_in_level`); default: every sample, one level.
    """
    u = np.asarray(u, dtype=float)
    if not u_min < u_max:
        raise BadValue("control limits", (u_min, u_max), "u_min < u_max")
    levels = np.zeros(u.size, dtype=int) if levels is None else np.asarray(levels)
    judged = levels >= 0
    if not np.isfinite(u_max - u_min):  # an unbounded control has no limits to cycle between
        return LimitCycle(share_pct=0.0, switches=0, samples=int(judged.sum()))
    close = within + 1e-9 * (u_max - u_min)
    side = np.where(u >= u_max - close, 1, np.where(u <= u_min + close, -1, 0))
    at_limit = judged & (side != 0)
    hits, hit_levels = side[at_limit], levels[at_limit]
    switches = int(np.sum((hits[1:] != hits[:-1]) & (hit_levels[1:] == hit_levels[:-1])))
    samples = int(judged.sum())
    return LimitCycle(share_pct=100.0 * hits.size / max(samples, 1), switches=switches, samples=samples)


def oscillation_figures(from_model: np.ndarray, interval_s: float, model_hz: float) -> dict[str, list[float] | float]:
    """Per axis: the RMS of ``from_model`` (response − model, codes) above twice the model's
    natural frequency ``model_hz``, and the growth of its peak from the motion's first third to
    its last (a loop that oscillates or diverges leaves the model with energy the model cannot
    have, and more and more of it)."""
    above = min(2.0 * model_hz, 0.45 / interval_s)
    sos = scipy.signal.butter(2, above, "highpass", fs=1.0 / interval_s, output="sos")
    high = scipy.signal.sosfiltfilt(sos, from_model, axis=0) if len(from_model) > 12 else from_model * 0
    first, _, last = np.array_split(np.abs(from_model), 3, axis=0)
    early, late = first.max(axis=0), last.max(axis=0)
    return {"oscillation_above_hz": above, "oscillation_rms": np.round(np.sqrt(np.mean(high ** 2, axis=0)), 2).tolist(),
            "error_growth": np.round(late / np.maximum(early, 1.0), 2).tolist(),
            "late_peak_from_model": np.round(late, 1).tolist()}
