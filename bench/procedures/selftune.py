"""`selftune`: the pole-placement self-tuning controller closing one rig loop (SPEC §7.3, Groves §4).

The runner's closed-loop path calls :meth:`Selftune.control` once per tick with the newest
scan; the procedure reads the feedback, passes reference and measurement to the library's
:class:`~bench.control.SelfTuner` (estimator from the first sample, switch-on after a
settling time or convergence, jacketing, control limits and rate), and returns the code for
the loop's input. Each cycle is ``cycle_ticks`` ticks: one `/bench/cycle` summary, one
`/bench/trace` of r, y and u, and `/bench/model` records for the ticks where something
happened (switch-on, convergence, restart…) and for the last tick of the cycle.

Values are deviations from ``offset``, the operating point, in the units of the channels (µm
on the mill). The control is the code nearest to the tuner's u; on the mill that is 4.9 µm
per DAC code, so the quantisation is part of the loop, and the tuner is told the applied value.

A lost or slipped scan spoils the cycle (the runner logs it as repeated) but not the loop's
time: the runner hands the tuner the previous scan again for that tick, and the reference
carries on where it was.

Figures (:meth:`result`) are taken from ``evaluate_after_s`` after switch-on, or after the last
restart of the estimator when the jacketing restarted it: a square-wave response is averaged
over its whole periods first (the periodic part adds, noise and disturbances average down) and
its overshoot compared with the designed response ``[T/B]₁ z⁻¹B/T r`` of the estimated B; the
steady-state error is the mean over every step. ``restarts`` says when and why the estimator
restarted and when it converged again; ``segments`` has the figures of each stretch, switch-on
to the first restart (the loop before a plant change), and so on to the end.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.signal

from bench.control import SelfTuner, SelfTunerConfig, Tick, desired_poles, reference_waveform, step_figures
from bench.control.loop_check import (LIMIT_CYCLE_SHARE_PCT, LIMIT_CYCLE_SWITCHES, Tolerance, design_loop,
                                      late_in_level, limit_cycle, measure_loop,
                                      natural_frequency_and_damping, off_design)
from bench.control.references import Reference
from bench.procedures.base import Attachment, CycleData, CyclePlan
from bench.procedures.inputs import LoopOptions, hold_codes, loop_axis
from bench.procedures.spec import Figure, ProcedureSpec, Verdict, number, setting
from drivers.errors import BadValue
from drivers.profile import AdcChannel, DacChannel
from drivers.scan import Scan

if TYPE_CHECKING:
    from bench.session import RigSession
    from bench.start import RunSettings


@dataclass(frozen=True)
class SelftuneSettings:
    """Settings of `Selftune`; the defaults are Groves's (§4.3.1, App. B8).

    Attributes:
        tuner: the self-tuner's settings (model order, design, estimator, jacketing, limits);
            its ``u_min``/``u_max`` are deviations from ``offset``, and are narrowed to the
            input channel's code limits and to ``u_range``.
        reference: waveform (``square``, ``sine``, ``prbs``, ``noise``, ``step``).
        amplitude: reference level (units of the loop).
        hz: frequency of the square wave and sine (Hz).
        step_at_s: time of the step (s).
        duration_s: length of the run (s).
        cycle_s: length of one cycle, the unit of logging and of a stop (s).
        offset: operating point the loop works about (units).
        evaluate_after_s: settling allowed after switch-on before the response is judged (s).
        seed: seed of the noise reference.
        u_range: the control is kept within ± this many reference amplitudes of the offset
            (Groves §4.3.1, §5.2: watch the control signal, an estimate on its way can ask for
            far more than the loop can take); ``None``: only the channel's and the tuner's limits.
    """

    tuner: SelfTunerConfig = field(default_factory=SelfTunerConfig)
    reference: str = "square"
    amplitude: float = 10.0
    hz: float = 4.0
    step_at_s: float = 0.5
    duration_s: float = 4.0
    cycle_s: float = 0.5
    offset: float = 0.0
    evaluate_after_s: float = 1.0
    seed: int = 0
    u_range: float | None = 10.0

    def __post_init__(self) -> None:
        for what in ("duration_s", "cycle_s"):
            value = getattr(self, what)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise BadValue(what, value, "a positive number of seconds")
        for what in ("offset", "evaluate_after_s", "step_at_s"):
            value = getattr(self, what)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BadValue(what, value, "a finite number")
        if self.evaluate_after_s < 0 or self.step_at_s < 0:
            raise BadValue("evaluate_after_s / step_at_s", (self.evaluate_after_s, self.step_at_s), "≥ 0 s")
        if self.u_range is not None and (isinstance(self.u_range, bool) or not isinstance(self.u_range, (int, float))
                                         or not math.isfinite(self.u_range) or self.u_range <= 0):
            raise BadValue("u_range", self.u_range, "a positive number of reference amplitudes, or None")


def _pairs(z: np.ndarray) -> list[list[float]]:
    """Complex numbers as ``[re, im]`` pairs (JSON has no complex)."""
    return [[float(p.real), float(p.imag)] for p in np.asarray(z, dtype=complex)]


class Selftune:
    """The self-tuning loop from ``dac`` (the control) to ``feedback`` (the measurement).

    Args:
        settings: reference, duration and the tuner's settings.
        dac: the input channel (an axis of the rig).
        feedback: the measured output channel.
        feedback_column: index of ``feedback`` in `Scan.values`.
        sample_hz: the rig's sample rate (Hz); must be the tuner's ``fs``.
        hold_codes: the code of every axis (one per axis); the loop's axis is overwritten.
        axis: index of ``dac`` among the rig's axes.

    Raises:
        BadValue: a reference the rig cannot play, an offset outside the channel, a sample
            rate that is not the tuner's.
    """

    name = "selftune"

    def __init__(self, settings: SelftuneSettings, dac: DacChannel, feedback: AdcChannel, feedback_column: int,
                 sample_hz: float, hold_codes: list[int], axis: int = 0) -> None:
        s = settings
        if not math.isclose(sample_hz, s.tuner.fs, rel_tol=1e-6):
            raise BadValue("self-tuner fs", s.tuner.fs, f"the rig's sample rate {sample_hz:g} Hz")
        self.settings, self.dac, self.feedback, self.axis = s, dac, feedback, axis
        self.fs = float(sample_hz)
        self._column = feedback_column
        self.total_ticks = max(1, round(s.duration_s * self.fs))
        self.cycle_ticks = max(1, round(s.cycle_s * self.fs))
        self.r = reference_waveform(s.reference, self.total_ticks, fs=self.fs, amplitude=s.amplitude, hz=s.hz,
                                    step_at=round(s.step_at_s * self.fs), seed=s.seed)
        # The tuner's limits, narrowed to what the channel can take about the offset.
        lo, hi = (v - s.offset for v in dac.value_range)
        if not lo < 0 < hi:
            raise BadValue(f"offset on {dac.name}", s.offset,
                           f"inside the channel's range {lo + s.offset:g}..{hi + s.offset:g} {dac.unit}")
        if self.r.min() < lo or self.r.max() > hi:
            # A reference beyond the channel is clipped every tick and the run "tracks" nothing.
            raise BadValue(f"reference offset ± amplitude on {dac.name}", f"{s.offset:g} ± {s.amplitude:g} {dac.unit}",
                           f"within the channel's range {lo + s.offset:.4g}..{hi + s.offset:.4g} {dac.unit}: "
                           f"set --offset and --amplitude in {dac.unit}")
        u_min, u_max = max(s.tuner.u_min, lo), min(s.tuner.u_max, hi)
        if s.u_range is not None:
            # On the mill ±10 amplitudes is ±100 µm for the ±10 µm wave, the error at which the
            # servo valve reaches its 50 mA. Without it an estimate still on its way (just after
            # switch-on or a restart) can ask for the DAC's 2 mm; the valve saturates, the linear
            # estimate learns the rate limit as gain, and such runs were seen to stay wild.
            span = s.u_range * abs(s.amplitude)
            u_min, u_max = max(u_min, -span), min(u_max, span)
        # The tuner regresses on the value the DAC applies, not the one it asked for: half a
        # code (2.4 µm on the mill) of error in every u is input noise the estimator cannot see.
        self.tuner = SelfTuner(replace(s.tuner, u_min=u_min, u_max=u_max), actuator=self._applied)
        self.design_poles = np.roots(np.r_[1.0, desired_poles(s.tuner.wn, s.tuner.zeta, self.fs)])
        self.tolerance = Tolerance()
        """How far the measured loop may be from the design and be ``on-design``."""
        self._hold = np.asarray(hold_codes, dtype=np.int64)
        self.k = 0
        """Ticks run so far."""
        n = self.total_ticks
        self.y, self.u, self.e = np.zeros(n), np.zeros(n), np.zeros(n)
        self.closed = np.zeros(n, dtype=bool)
        self._events: dict[str, int] = {}
        self._ticks: list[Tick] = []  # this cycle's ticks, for the model messages
        self._cycle_start = 0
        self._messages: list[tuple[str, dict[str, Any]]] = []
        self.restarts: list[float] = []
        """Times (s) the jacketing restarted the estimator (degraded performance)."""
        self._converged_ticks: list[int] = []

    # --- the procedure protocol ------------------------------------------------------------
    def plan_cycle(self, cycle: int) -> CyclePlan:
        """The next ``cycle_ticks`` ticks (fewer at the end), closed loop."""
        self._cycle_start = self.k
        return CyclePlan(ticks=min(self.cycle_ticks, self.total_ticks - self.k), control=self.control)

    def control(self, i: int, scan: Scan) -> np.ndarray:
        """One tick: the measurement of ``scan`` in, the codes of every axis out."""
        k = self.k
        y = float(scan.values[self._column]) - self.settings.offset
        tick = self.tuner.step(float(self.r[k]), y)
        code = self._code(tick.u)
        self.y[k], self.e[k], self.closed[k] = y, tick.prediction_error, tick.closed_loop
        self.u[k] = tick.u
        for event in tick.events:
            self._events[event.value] = self._events.get(event.value, 0) + 1
            if event.value == "restart":
                self.restarts.append(k / self.fs)
            elif event.value == "converged":
                self._converged_ticks.append(k)
        self._ticks.append(tick)
        self.k += 1
        codes = self._hold.copy()
        codes[self.axis] = code
        return codes

    def _code(self, u: float) -> int:
        """The DAC code nearest to control u (a deviation from the offset)."""
        return int(np.clip(np.rint(self.dac.cal.to_code(u + self.settings.offset)), self.dac.min_code,
                           self.dac.max_code))

    def _applied(self, u: float) -> float:
        """The control the DAC applies when asked for u: the value of the nearest code."""
        return float(self.dac.cal.to_value(self._code(u))) - self.settings.offset

    def finish_cycle(self, data: CycleData) -> dict[str, Any]:
        """Summarise the cycle and queue its trace and model records."""
        span = slice(self._cycle_start, self.k)
        r, y, u = self.r[span], self.y[span], self.u[span]
        last = self._ticks[-1] if self._ticks else None
        summary: dict[str, Any] = {
            "closed_loop": bool(self.closed[span].any()),
            f"tracking_rms_{self.feedback.unit}": float(np.sqrt(np.mean((y - r) ** 2))) if y.size else 0.0,
            "prediction_error_rms": float(np.sqrt(np.mean(self.e[span] ** 2))) if y.size else 0.0,
            "peak_u": float(np.max(np.abs(u))) if u.size else 0.0,
            "events": dict(self._events),
        }
        if last is not None:
            summary.update({"p_trace": last.p_trace, "frozen": last.frozen})
        t0 = self._cycle_start / self.fs
        self._messages = [("trace", {"t0": t0, "r": r.tolist(), "y": y.tolist(), "u": u.tolist(),
                                     "closed_loop": self.closed[span].astype(int).tolist(), "unit": self.dac.unit})]
        self._messages += [("model", self._model_record(t)) for t in self._ticks if t.events or t is last]
        self._ticks = []
        return summary

    def messages(self) -> list[tuple[str, dict[str, Any]]]:
        """This cycle's trace and model records; drained once."""
        out, self._messages = self._messages, []
        return out

    @property
    def done(self) -> bool:
        """After ``duration_s``."""
        return self.k >= self.total_ticks

    def result(self) -> dict[str, Any]:
        """Switch-on time, response figures, the measured loop beside its design, and the verdict.

        ``closed_loop_poles`` are the estimated model's with the controller designed for it
        (equal to the design by construction); ``measured`` is the real loop's, from r and y
        alone (`bench.control.loop_check`), judged from ``measured_from_s`` — the first reference
        step ``evaluate_after_s`` after switch-on (or the last restart), which skips the
        switch-on transient as Groves did by judging the response only once the loop had
        settled. ``on-design`` needs every figure of ``measured`` within ``tolerance`` of
        ``designed``.
        """
        tuner = self.tuner
        out: dict[str, Any] = {"ticks_run": self.k, "events": dict(self._events), "restarts_s": list(self.restarts),
                               "restarts": self._restart_records(), "design_poles": _pairs(self.design_poles),
                               "tolerance": self.tolerance.as_dict()}
        if tuner.switch_on_tick is None or tuner.controller is None:
            verdict = "not-switched-on" if self.done else "incomplete"
            return {"verdict": verdict, "verdict_reason": "the loop never switched on: no controller was designed"
                    if self.done else "", "switch_on_s": None,
                    "overshoot_pct": None, f"steady_state_error_{self.feedback.unit}": None,
                    "closed_loop_poles": [], **out}
        poles = tuner.closed_loop_poles()
        dominant = poles[:2]
        error = max(float(np.min(np.abs(self.design_poles - p))) for p in dominant)
        c = tuner.controller
        out.update({
            "switch_on_s": tuner.switch_on_tick / self.fs,
            "switch_on_tick": tuner.switch_on_tick,
            "closed_loop_poles": _pairs(poles),
            "dominant_pole_error": error,
            "order": [tuner.config.na, tuner.config.nb, tuner.config.nk],
            "design_order": list(tuner.design_order),
            "a": tuner.a.tolist(), "b": tuner.b.tolist(),
            "controller": {"f": c.f.tolist(), "g": c.g.tolist(), "h": c.h.tolist(), "condition": c.condition,
                           "residual": c.residual},
            "peak_u": float(np.max(np.abs(self.u[: self.k]))) if self.k else 0.0,
            "peak_du": float(np.max(np.abs(np.diff(self.u[: self.k])))) if self.k > 1 else 0.0,
            **self.figures(self._starts()[-1], self.k, detail=True),
            "segments": self._segments(),
        })
        if not self.done:
            return {"verdict": "incomplete", **out}
        verdict, reason, check = self._judge_measured()
        return {"verdict": verdict, "verdict_reason": reason, **out, **check}

    def _judge_measured(self) -> tuple[str, str, dict[str, Any]]:
        """The verdict on the real loop: its figures from r and y beside the design's."""
        s, cfg = self.settings, self.tuner.config
        edges = np.flatnonzero(np.diff(self.r[: self.k]) != 0) + 1
        after = self._starts()[-1] + round(s.evaluate_after_s * self.fs)
        later = edges[edges >= after]
        if s.reference not in ("square", "step") or later.size == 0:
            return "off-design", f"no reference step after {after / self.fs:g} s to measure the loop on", {}
        start = int(later[0]) - 1  # the sample before the step: its level is the step's start
        # The DAC moves in whole codes: a steady-state error within half a code of output is
        # as close as the loop can get (4.9 µm a code on the mill, 24 % of its 20 µm step).
        code = abs(float(self.dac.cal.to_value(1)) - float(self.dac.cal.to_value(0)))
        tolerance = self.tolerance.with_floor(100.0 * 0.5 * code / (2.0 * abs(s.amplitude)) if s.amplitude else 0.0)
        r, y = self.r[: self.k], self.y[: self.k]
        period = round(self.fs / s.hz) if s.reference == "square" else None
        try:
            b, t = self.tuner.b, desired_poles(cfg.wn, cfg.zeta, self.fs)
            measured = measure_loop(r, y, self.fs, start=start, nk=cfg.nk, period=period, b=b, guess=t)
            designed = design_loop(r, cfg.wn, cfg.zeta, self.fs, start=start, nk=cfg.nk, period=period, b=b)
        except BadValue as exc:
            return "off-design", f"the loop could not be measured: {exc}", {}
        check = {"measured_from_s": (start + 1) / self.fs, "averaged_over_periods": period is not None,
                 "measured": measured.as_dict(),
                 "designed": designed.as_dict(),
                 "measured_overshoot_pct": measured.overshoot_pct, "design_overshoot_pct":
                 designed.overshoot_pct, "measured_rise_time_s": measured.rise_time_s,
                 "design_rise_time_s": designed.rise_time_s,
                 "measured_settling_time_s": measured.settling_time_s,
                 "measured_steady_state_error_pct": measured.steady_state_error_pct,
                 "measured_closed_loop_poles": _pairs(measured.poles),
                 "measured_wn_zeta": list(natural_frequency_and_damping(measured.poles, self.fs)),
                 "design_wn_zeta": [cfg.wn, cfg.zeta], "tolerance": tolerance.as_dict()}
        judged = slice(start + 1, self.k)
        cycling = limit_cycle(self.u[judged], cfg.u_min, cfg.u_max, within=0.5 * code, levels=late_in_level(r[judged]))
        check["control_at_limits_pct"] = round(cycling.share_pct, 2)
        check["control_limit_switches"] = cycling.switches
        if cycling.holds():
            return "unstable", (f"a limit cycle: the control at its limits in {cycling.share_pct:.1f} % of the "
                                f"{cycling.samples} samples late in each reference level from "
                                f"{(start + 1) / self.fs:g} s, switching between them {cycling.switches} times"), check
        if np.any(np.abs(measured.poles) >= 1.0):
            return "unstable", (f"measured closed-loop poles {np.round(measured.poles, 3).tolist()} on or outside "
                                "the unit circle"), check
        misses = off_design(measured, designed, tolerance, self.fs)
        if misses:
            return "off-design", "; ".join(misses), check
        return "on-design", (f"measured overshoot {measured.overshoot_pct:.1f} %, "
                             f"rise {1e3 * measured.rise_time_s:.1f} ms, "
                             f"steady-state error {measured.steady_state_error_pct:.1f} % and poles within tolerance "
                             "of the design"), check

    def output(self) -> Attachment | None:
        """The model as ``model.json`` (None before there is one)."""
        model = self.model()
        return None if model is None else Attachment("model.json", (json.dumps(model, indent=2) + "\n").encode(),
                                                     "application/json")

    def model(self) -> dict[str, Any] | None:
        """The final estimate as plain JSON (the ``--save-model`` file), or None before switch-on."""
        tuner = self.tuner
        if tuner.controller is None:
            return None
        cfg = tuner.config
        return {"kind": "arx", "source": "selftune",
                "convention": "A(z^-1) y(t) = z^-nk B(z^-1) u(t), A = 1 + a1 z^-1 + ..., B = b0 + b1 z^-1 + ...",
                "order": [cfg.na, cfg.nb, cfg.nk], "a": tuner.a.tolist(), "b": tuner.b.tolist(),
                "sample_hz": self.fs, "offset": self.settings.offset,
                "input": {"channel": self.dac.name, "unit": self.dac.unit},
                "output": {"channel": self.feedback.name, "unit": self.feedback.unit},
                "controller": {"f": tuner.controller.f.tolist(), "g": tuner.controller.g.tolist(),
                               "h": tuner.controller.h.tolist(), "wn": cfg.wn, "zeta": cfg.zeta}}

    # --- figures ---------------------------------------------------------------------------
    def _model_record(self, tick: Tick) -> dict[str, Any]:
        record = tick.as_record()
        controller = {key: record.pop(key) for key in ("f", "g", "h", "condition")}
        if controller["f"] is not None:
            record["controller"] = controller
        return record

    def _starts(self) -> list[int]:
        """Ticks from which a controller was being (re)learnt: switch-on, then every restart."""
        return [self.tuner.switch_on_tick] + [r.tick for r in self.tuner.restarts]

    def _restart_records(self) -> list[dict[str, Any]]:
        """Every restart: when, why (the monitor's figures) and when the estimate converged again."""
        unit, out = self.feedback.unit, []
        for restart in self.tuner.restarts:
            again = next((k for k in self._converged_ticks if k > restart.tick), None)
            out.append({"tick": restart.tick, "at_s": restart.tick / self.fs,
                        "why": "degraded performance: a re-fit of the model would remove "
                               f"{100 * restart.explained_share:.0f} % of the prediction error",
                        "explained_share": restart.explained_share, f"prediction_error_rms_{unit}": restart.rms_error,
                        "reconverged_s": None if again is None else again / self.fs})
        return out

    def _segments(self) -> list[dict[str, Any]]:
        """The figures of each stretch run by one (re)learnt controller: switch-on to the first restart, …"""
        starts = self._starts()
        ends = [*starts[1:], self.k]
        return [{"from_s": since / self.fs, "to_s": end / self.fs, **self.figures(since, end, detail=False)}
                for since, end in zip(starts, ends)]

    def figures(self, since: int, end: int, detail: bool = False) -> dict[str, Any]:
        """Response figures of the loop from tick ``since`` + ``evaluate_after_s`` to tick ``end``.

        Overshoot (%) of the square wave averaged over whole periods, or of the step;
        steady-state error (units) averaged over the steps; tracking RMS (units). A stretch that
        ends before the run does is judged up to its last whole step. ``detail`` adds the
        comparison with the designed response, which uses the current estimate (so is only
        meaningful for the stretch it controls).
        """
        s = self.settings
        start = since + round(s.evaluate_after_s * self.fs)
        unit = self.feedback.unit
        out: dict[str, Any] = {"evaluated_from_s": start / self.fs, "overshoot_pct": None,
                               f"steady_state_error_{unit}": None}
        if end < self.k and s.reference in ("square", "step"):
            # A stretch cut by a restart ends with its last whole step.
            edges = np.flatnonzero(np.diff(self.r[:end]) != 0) + 1
            end = int(edges[-1]) if edges.size else end
        r, y = self.r[:end], self.y[:end]
        if start >= end - 2:
            return out
        out[f"tracking_rms_{unit}"] = float(np.sqrt(np.mean((y[start:] - r[start:]) ** 2)))
        if s.reference == "square":
            period = round(self.fs / s.hz)
            first = -(-start // period) * period  # the first whole period after start
            cycles = (end - first) // period
            if cycles >= 1:
                mean_y = y[first : first + cycles * period].reshape(cycles, period).mean(axis=0)
                ref = r[first : first + period]
                # Two copies so that the step at the period boundary is judged too; the first
                # two steps are the period's two.
                steps = step_figures(np.tile(ref, 2), np.tile(mean_y, 2), start=1).overshoot_pct[:2]
                out.update({"overshoot_pct": float(np.mean(steps)), "averaged_periods": int(cycles)})
                if detail:
                    design = self._designed(r)[first : first + period]
                    out.update({"overshoot_steps_pct": steps.tolist(),
                                "designed_overshoot_pct": float(np.mean(
                                    step_figures(np.tile(ref, 2), np.tile(design, 2), start=1).overshoot_pct[:2])),
                                f"response_vs_design_rms_{unit}": float(np.sqrt(np.mean((mean_y - design) ** 2)))})
        if s.reference in ("square", "step"):
            try:
                figures = step_figures(r, y, start=start)
            except BadValue:
                return out
            out[f"steady_state_error_{unit}"] = float(np.mean(figures.steady_state_error))
            if s.reference == "step":
                out["overshoot_pct"] = float(figures.overshoot_pct[0])
        return out

    def _designed(self, r: np.ndarray) -> np.ndarray:
        """``[T/B]₁ z⁻¹B/T r`` with the estimated B: the response the design asks for."""
        cfg = self.tuner.config
        b = np.concatenate((np.zeros(cfg.nk), self.tuner.b))
        t = np.r_[1.0, desired_poles(cfg.wn, cfg.zeta, self.fs)]
        gain = b.sum()
        if gain == 0:
            return np.zeros_like(r)
        return scipy.signal.lfilter(b * t.sum() / gain, t, r)


# --- bench run selftune --------------------------------------------------------------------------

_DEFAULTS, _TUNER = SelftuneSettings(), SelfTunerConfig()
_REFERENCE = "reference and run (SPEC §7.3)"
_SELF_TUNER = "self-tuner (Groves §4, App. B8)"


@dataclass
class SelftuneOptions(LoopOptions):
    """`bench run selftune`."""

    reference: str = setting(_DEFAULTS.reference, "reference waveform", choices=tuple(r.value for r in Reference),
                             group=_REFERENCE)
    amplitude: float = setting(_DEFAULTS.amplitude, "reference level, units of the loop", group=_REFERENCE,
                               above=0, max=1e6)
    hz: float = setting(_DEFAULTS.hz, "square-wave / sine frequency", unit="Hz", group=_REFERENCE, min=0.01, max=1000)
    step_at: float = setting(_DEFAULTS.step_at_s, "time of the step", unit="s", group=_REFERENCE, min=0, max=3600)
    duration: float = setting(_DEFAULTS.duration_s, "run length", unit="s", group=_REFERENCE, min=0.1, max=3600)
    cycle: float = setting(_DEFAULTS.cycle_s, "length of one logged cycle", unit="s", group=_REFERENCE,
                           min=0.01, max=3600)
    evaluate_after: float = setting(_DEFAULTS.evaluate_after_s, "settling after switch-on (or a restart) before "
                                    "the response is judged", unit="s", group=_REFERENCE, min=0, max=3600)
    na: int = setting(_TUNER.na, "A coefficients", group=_SELF_TUNER, min=1, max=10)
    nb: int = setting(_TUNER.nb, "B coefficients", group=_SELF_TUNER, min=1, max=10)
    nk: int = setting(_TUNER.nk, "input delay", unit="samples", group=_SELF_TUNER, min=1, max=20)
    wn: float = setting(_TUNER.wn, "desired natural frequency", unit="rad/s", group=_SELF_TUNER, min=0.001, max=1e5)
    zeta: float = setting(_TUNER.zeta, "desired damping ratio", group=_SELF_TUNER, above=0, max=10)
    lam: float = setting(_TUNER.lam, "RLS forgetting factor", group=_SELF_TUNER, min=0.5, max=1)
    p0: float = setting(_TUNER.p0, "initial and reset covariance", group=_SELF_TUNER, min=1e-9, max=1e12)
    plain_rls: bool = setting(False, "plain RLS instead of the UD-factorised form", group=_SELF_TUNER)
    trace_max: float | None = setting(_TUNER.trace_max, "covariance trace bound", parse=number, default_text="none",
                                      group=_SELF_TUNER, above=0, max=1e15)
    kucera_tol: float = setting(_TUNER.kucera_tol, "Kucera common-factor tolerance (0 skips it)",
                                group=_SELF_TUNER, min=0, max=1)
    max_condition: float = setting(_TUNER.max_condition, "refuse syntheses worse conditioned than this",
                                   group=_SELF_TUNER, min=1, max=1e20)
    settle_samples: int = setting(_TUNER.settle_samples, "switch on at this sample (0.5 s at 200 Hz at the "
                                  "default; -1 = only on convergence)", group=_SELF_TUNER, min=-1, max=1_000_000)
    converge_tol: float | None = setting(_TUNER.converge_tol, "relative change of θ over the window that counts "
                                         "as converged", parse=number, default_text="none: off", group=_SELF_TUNER,
                                         above=0, max=1)
    converge_window: int = setting(_TUNER.converge_window, "samples of the convergence test", min=1,
                                   group=_SELF_TUNER, max=100_000)
    no_freeze: bool = setting(False, "keep estimating after convergence", group=_SELF_TUNER)
    monitor_window: int = setting(_TUNER.monitor_window, "samples over which the performance monitor weighs the "
                                  "prediction error after convergence (1 s at 200 Hz at the default)", min=2,
                                  group=_SELF_TUNER, max=100_000)
    restart_share: float = setting(_TUNER.restart_share, "restart when a re-fit of the model would remove more "
                                   "than this share of the prediction error over the monitor window",
                                   group=_SELF_TUNER, above=0, below=1)
    restart_inflation: float = setting(_TUNER.restart_inflation, "a restart multiplies the estimator covariance "
                                       "by this (0 resets it to --p0 instead)", group=_SELF_TUNER, min=0, max=1e6)
    error_floor: float = setting(_TUNER.error_floor, "RMS prediction error never counted as degraded, units",
                                 group=_SELF_TUNER, min=0, max=1e6)
    theta_limit: float = setting(_TUNER.theta_limit, "|θ| beyond this is a diverging estimate", group=_SELF_TUNER,
                                 above=0, max=1e12)
    jump_threshold: float | None = setting(_TUNER.jump_threshold, "a jump in y larger than this resets the "
                                           "covariance, units", parse=number, default_text="none", group=_SELF_TUNER,
                                           above=0, max=1e6)
    u_range: float = setting(_DEFAULTS.u_range, "keep the control within ± this many reference amplitudes of the "
                             "offset (0 = only the channel's limits and --u-min/--u-max)", group=_SELF_TUNER,
                             min=0, max=1000)
    u_min: float = setting(_TUNER.u_min, "lowest control, units about the offset (default: the channel's limit)",
                           group=_SELF_TUNER, finite=False)
    u_max: float = setting(_TUNER.u_max, "highest control (default: the channel's limit)", group=_SELF_TUNER,
                           finite=False)
    du_max: float | None = setting(_TUNER.du_max, "largest control change per sample", parse=number,
                                   default_text="none", group=_SELF_TUNER, above=0, max=1e6)


def build(options: SelftuneOptions, run: RunSettings, rig: RigSession) -> Selftune:
    """The self-tuner on the ``channel`` loop at the rig's sample rate (seeded by the run's seed)."""
    index, dac, feedback, column = loop_axis(options.channel, rig)
    sample_hz = 1.0 / rig.iface.interval_s
    o = options
    if o.reference == Reference.STEP.value and o.step_at >= o.duration:
        raise BadValue("--step-at", o.step_at, f"a time within the run, below --duration {o.duration:g} s")
    tuner = SelfTunerConfig(
        na=o.na, nb=o.nb, nk=o.nk, fs=sample_hz, wn=o.wn, zeta=o.zeta, lam=o.lam, p0=o.p0, ud=not o.plain_rls,
        trace_max=o.trace_max, kucera_tol=o.kucera_tol or None, max_condition=o.max_condition,
        settle_samples=None if o.settle_samples == -1 else o.settle_samples, converge_window=o.converge_window,
        converge_tol=o.converge_tol, freeze_when_converged=not o.no_freeze, monitor_window=o.monitor_window,
        restart_share=o.restart_share, restart_inflation=o.restart_inflation or None, error_floor=o.error_floor,
        theta_limit=o.theta_limit, jump_threshold=o.jump_threshold, u_min=o.u_min, u_max=o.u_max, du_max=o.du_max)
    settings = SelftuneSettings(tuner=tuner, reference=o.reference, amplitude=o.amplitude, hz=o.hz,
                                step_at_s=o.step_at, duration_s=o.duration, cycle_s=o.cycle, offset=o.offset,
                                evaluate_after_s=o.evaluate_after, seed=run.seed, u_range=o.u_range or None)
    return Selftune(settings, dac, feedback, column, sample_hz, hold_codes(rig), index)


_TOLERANCE = Tolerance()
VERDICTS = (
    Verdict("on-design", True, "the real loop measured from the logged r and y, from the first reference step "
            "--evaluate-after s after switch-on, matches the design (ωn, ζ at the sample rate): overshoot within "
            f"{_TOLERANCE.overshoot_pct:g} points, 10–90 % rise time within {100 * _TOLERANCE.rise_time_rel:g} %, "
            f"steady-state error ≤ {_TOLERANCE.steady_state_error_pct:g} % of the step or half a DAC code, and "
            f"the closed-loop pole pair fitted to r → y (output error, the estimated B's zeros) at ωn within "
            f"{100 * _TOLERANCE.wn_rel:g} % and ζ within {_TOLERANCE.zeta:g} of the design's"),
    Verdict("off-design", False, "the loop switched on and is stable, but a measured figure is outside that "
            "tolerance (or there is no step to measure it on)"),
    Verdict("not-switched-on", False, "the tuner never switched the controller on"),
    Verdict("unstable", False, "a fitted closed-loop pole on or outside the unit circle, or a limit cycle: over "
            "the measured samples in the second half of each reference level (a stable loop has settled off its "
            f"limits there) the control at its limits in more than {LIMIT_CYCLE_SHARE_PCT:g} % of them, switching "
            f"from one limit to the other within a level at least {LIMIT_CYCLE_SWITCHES} times"),
)

SPEC = ProcedureSpec("selftune", "pole-placement self-tuning control of a rig loop", "Groves ch. 4",
                     SelftuneOptions, build, plays_motion=False, saves="save_model", verdicts=VERDICTS,
                     figures=(Figure("switch_on_s", "switched on at", "s"),
                              Figure("measured_from_s", "measured from", "s"),
                              Figure("measured_overshoot_pct", "overshoot, measured", "%"),
                              Figure("design_overshoot_pct", "overshoot, design", "%"),
                              Figure("measured_rise_time_s", "rise time 10–90 %, measured", "s"),
                              Figure("design_rise_time_s", "rise time 10–90 %, design", "s"),
                              Figure("measured_settling_time_s", "settling time (5 %), measured", "s"),
                              Figure("measured_steady_state_error_pct", "steady-state error, measured",
                                     "% of the step"),
                              Figure("measured_closed_loop_poles", "closed-loop poles, measured (z)"),
                              Figure("design_poles", "closed-loop poles, design (z)"),
                              Figure("measured_wn_zeta", "ωn (rad/s), ζ of the loop, measured"),
                              Figure("design_wn_zeta", "ωn (rad/s), ζ, design")))
