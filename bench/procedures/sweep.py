"""`sweep`: stepped-sine frequency response of rig channels, and a factored fit (Vernon ch. 5.2).

The analyser's job on the bench: one cycle per axis and frequency, an open-loop table of
``hold ± amplitude·sin`` on that axis with every other axis held, settling then a whole
number of periods integrated (`bench.control.freqresp`). Cycle 0 starts with a quintic
approach from where the rig stands to the hold codes. After an axis's last frequency its
gain/phase data are fitted by `fit_transfer_function` in the factored form of eqs. 5.12/5.13,
compared as the ZOH equivalent at the sample interval (that is what a sampled test measures).

Alignment: response row i answers command row i one interval later (SPEC §3.4), so the pair
(command row i+1, response row i) is one instant; the measured response is the discrete one
``C(zI − Φ)⁻¹Γ`` of the ZOH plant.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.control.freqresp import (Z95, SinePoint, SineStep, TfFit, fit_transfer_function, natural_frequency_hz,
                                    sine_response, sine_wave, stepped_sine)
from bench.motion import poly_eval, solve_poly
from bench.procedures.base import Attachment, CycleData, CyclePlan
from bench.procedures.inputs import per_axis
from bench.procedures.spec import Figure, ProcedureSpec, Verdict, number, numbers, path, setting, text_value
from bench.session import feedback_columns
from drivers.errors import BadValue

if TYPE_CHECKING:
    from bench.session import RigSession
    from bench.start import RunSettings

APPROACH_S = 1.0


@dataclass(frozen=True)
class SweepSettings:
    """A stepped-sine test.

    Attributes:
        frequencies_hz: frequencies to test, Hz (each nudged onto a whole-period window).
        amplitude: sine amplitude, codes.
        settle_s, settle_periods: settling per frequency, the longer of the two.
        integrate_s, integrate_periods: integration window, the longer of the two.
        orders: fit orders (real poles, quadratic poles, real zeros, quadratic zeros).
        use_phase: fit phase as well as gain.
        max_gain_error_db: peak |fitted − measured| gain (dB, over the points above noise) on
            an axis above which the sweep's verdict is ``poor-fit``.
    """

    frequencies_hz: tuple[float, ...] = tuple(float(f) for f in np.geomspace(0.5, 30.0, 16))
    amplitude: float = 50.0
    settle_s: float = 0.5
    settle_periods: int = 3
    integrate_s: float = 1.0
    integrate_periods: int = 5
    orders: tuple[int, int, int, int] = (1, 1, 0, 0)
    use_phase: bool = True
    max_gain_error_db: float = 3.0


class Sweep:
    """Measure the frequency response of ``axes`` (indices) around ``hold`` (codes per axis).

    Args:
        axis_names: names of every axis of the rig, in order.
        axes: indices of the axes to sweep, in order.
        hold: codes each axis holds while not (or while) swept, the sine's centre.
        start: codes the rig stands at now (the approach starts there).
        interval_s: sample interval, s.
        limits: per axis (min_code, max_code); the sine must stay inside.
        settings: the test.
    """

    name = "sweep"

    def __init__(self, axis_names: Sequence[str], axes: Sequence[int], hold: Sequence[float], start: Sequence[float],
                 interval_s: float, limits: Sequence[tuple[int, int]], settings: SweepSettings | None = None) -> None:
        self.settings = s = settings or SweepSettings()
        self.axis_names, self.axes = tuple(axis_names), tuple(axes)
        self.hold, self.start = np.asarray(hold, float), np.asarray(start, float)
        if not self.axes or any(not 0 <= j < len(axis_names) for j in self.axes):
            raise BadValue("sweep axes", list(axes), f"indices 0..{len(axis_names) - 1}")
        if len(self.hold) != len(axis_names) or len(self.start) != len(axis_names):
            raise BadValue("sweep hold codes", self.hold.tolist(), f"{len(axis_names)} codes, one per axis")
        if not s.amplitude > 0:
            raise BadValue("sweep amplitude", s.amplitude, "codes > 0")
        for j in self.axes:
            lo, hi = limits[j]
            if self.hold[j] - s.amplitude < lo or self.hold[j] + s.amplitude > hi:
                raise BadValue(f"sweep axis {axis_names[j]} hold ± amplitude", (self.hold[j], s.amplitude),
                               f"inside the channel's codes {lo}..{hi}")
        self.interval_s = interval_s
        self.steps: list[SineStep] = stepped_sine(s.frequencies_hz, interval_s, s.settle_s, s.settle_periods,
                                                  s.integrate_s, s.integrate_periods)
        self.points: dict[int, list[SinePoint]] = {j: [] for j in self.axes}
        self.fits: dict[int, TfFit] = {}
        self._lead = self._approach()
        self._messages: list[tuple[str, dict[str, Any]]] = []

    def _approach(self) -> np.ndarray:
        """Cycle 0's lead-in: a rest-to-rest quintic to the hold codes, then held as long again."""
        n = math.ceil(APPROACH_S / self.interval_s)
        t = np.arange(n) * self.interval_s
        rows = [poly_eval(solve_poly(APPROACH_S, {"pos": a, "vel": 0, "acc": 0}, {"pos": b, "vel": 0, "acc": 0}), t)
                for a, b in zip(self.start, self.hold)]
        return np.vstack([np.column_stack(rows), np.tile(self.hold, (n, 1))])

    @property
    def n_cycles(self) -> int:
        """Cycles the whole test takes."""
        return len(self.axes) * len(self.steps)

    def _which(self, cycle: int) -> tuple[int, SineStep]:
        return self.axes[cycle // len(self.steps)], self.steps[cycle % len(self.steps)]

    def plan_cycle(self, cycle: int) -> CyclePlan:
        """The next frequency not yet measured (a spoiled cycle is re-run by the runner under a
        new cycle number, so progress counts measured points, not cycles)."""
        axis, step = self._which(self._done)
        table = np.tile(self.hold, (step.settle + step.integrate + 1, 1))
        table[:-1, axis] = sine_wave(step, self.interval_s, self.settings.amplitude, self.hold[axis])
        if self._done == 0:
            table = np.vstack([self._lead, table])
        return CyclePlan(table=np.rint(table).astype(np.int64))

    @property
    def _done(self) -> int:
        return sum(len(p) for p in self.points.values())

    def finish_cycle(self, data: CycleData) -> dict[str, Any]:
        """Gain and phase of this frequency; the fit after the axis's last one."""
        axis, step = self._which(self._done)
        lead = len(self._lead) if self._done == 0 else 0
        u = data.command[lead + 1:, axis].astype(float)  # command row i+1 …
        y = data.response[lead:-1, axis].astype(float)   # … and response row i are one instant
        window = slice(step.settle - 1, step.settle - 1 + step.integrate)
        point = sine_response(u[window], y[window], step.frequency_hz, self.interval_s)
        self.points[axis].append(point)
        summary = {"axis": self.axis_names[axis], "frequency_hz": round(point.frequency_hz, 4),
                   "gain": round(point.gain, 5), "gain_ci": round(point.gain_ci, 5),
                   "phase_deg": round(math.degrees(point.phase_rad), 3),
                   "phase_ci_deg": round(math.degrees(point.phase_ci_rad), 3)}
        if len(self.points[axis]) == len(self.steps):
            pts = self.points[axis]
            fit = fit_transfer_function([p.frequency_hz for p in pts], [p.response for p in pts],
                                        self.settings.orders, self.settings.use_phase, self.interval_s,
                                        sigma=[p.gain_ci / (Z95 * p.gain) for p in pts])
            self.fits[axis] = fit
            summary["fit"] = fit.tf.as_dict()
            self._messages.append(("model", {"axis": self.axis_names[axis], "fit": self._fit_record(axis)}))
        return summary

    def _fit_record(self, axis: int) -> dict[str, Any]:
        """The fit, with Vernon's gain-error figures over every point (dB²) and the peak |gain
        error| over the points measured above their own 95 % interval (dB), which noise-floor
        points would otherwise dominate."""
        fit = self.fits[axis]
        measured = np.array([p.gain > p.gain_ci for p in self.points[axis]])
        return {"factors": fit.tf.as_dict(), "natural_frequency_hz": natural_frequency_hz(fit.tf),
                "peak_gain_error_sq_db2": fit.peak_gain_error_sq, "sum_gain_error_sq_db2": fit.sum_gain_error_sq,
                "peak_gain_error_db": float(np.max(np.abs(fit.gain_error_db[measured]), initial=0.0)),
                "points_above_noise": int(measured.sum()),
                "phase_error_rms_deg": float(np.degrees(np.sqrt(np.mean(fit.phase_error_rad ** 2)))),
                "evaluations": fit.evaluations}

    def messages(self) -> list[tuple[str, dict[str, Any]]]:
        """Each axis's fit on `/bench/model`, once."""
        out, self._messages = self._messages, []
        return out

    @property
    def done(self) -> bool:
        """When every axis has every frequency (and its fit)."""
        return len(self.fits) == len(self.axes)

    def result(self) -> dict[str, Any]:
        """Per axis: the data, the fitted factors (`FactoredTF.as_dict`), ``gain_error`` (peak
        |fitted − measured| gain over the points above noise, dB) and the natural frequency (Hz)."""
        axes = {}
        for j in self.axes:
            entry: dict[str, Any] = {"points": [
                {"frequency_hz": p.frequency_hz, "gain": p.gain, "gain_ci": p.gain_ci,
                 "phase_deg": math.degrees(p.phase_rad), "phase_ci_deg": math.degrees(p.phase_ci_rad)}
                for p in self.points[j]]}
            if j in self.fits:
                entry.update(self._fit_record(j))
            axes[self.axis_names[j]] = entry
        fitted = [self.axis_names[j] for j in self.axes if j in self.fits]
        worst = {a: axes[a]["peak_gain_error_db"] for a in fitted}
        limit = self.settings.max_gain_error_db
        if not self.done:
            verdict, reason = "incomplete", ""
        elif any(v > limit for v in worst.values()):
            verdict, reason = "poor-fit", ", ".join(f"{a}: peak gain error {v:.2f} dB over {limit:g} dB"
                                                     for a, v in worst.items() if v > limit)
        else:
            verdict, reason = "ok", f"peak gain error within {limit:g} dB on every axis swept"
        return {"verdict": verdict, "verdict_reason": reason, "max_gain_error_db": limit, "axes": axes,
                "factors": {a: axes[a]["factors"] for a in fitted},
                "gain_error": {a: axes[a]["peak_gain_error_db"] for a in fitted},
                "natural_frequency_hz": {a: axes[a]["natural_frequency_hz"] for a in fitted},
                "sample_interval": self.interval_s}

    def bode_png(self) -> bytes:
        """Bode plot (gain dB, phase deg) of every swept axis's data with 95 % bars, and its fit."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax_g, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
        for j in self.axes:
            pts = self.points[j]
            if not pts:
                continue
            f = np.array([p.frequency_hz for p in pts])
            g = np.array([p.gain for p in pts])
            ci = np.array([p.gain_ci for p in pts])
            line = ax_g.errorbar(f, 20 * np.log10(g), yerr=20 / np.log(10) * ci / g, fmt="o", ms=3,
                                 label=f"{self.axis_names[j]} measured")[0]
            ax_p.errorbar(f, np.degrees(np.unwrap([p.phase_rad for p in pts])),
                          yerr=np.degrees([p.phase_ci_rad for p in pts]), fmt="o", ms=3, color=line.get_color())
            if j in self.fits:
                ff = np.geomspace(f.min(), f.max(), 200)
                h = self.fits[j].tf.response(ff, self.interval_s)
                ax_g.semilogx(ff, 20 * np.log10(np.abs(h)), color=line.get_color(), label=f"{self.axis_names[j]} fit")
                ax_p.semilogx(ff, np.degrees(np.unwrap(np.angle(h))), color=line.get_color())
        ax_g.set_ylabel("gain, dB")
        ax_p.set_ylabel("phase, deg")
        ax_p.set_xlabel("frequency, Hz")
        ax_g.set_xscale("log")
        ax_g.legend(fontsize=8)
        for a in (ax_g, ax_p):
            a.grid(True, which="both", alpha=0.3)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        plt.close(fig)
        return buf.getvalue()

    def output(self) -> Attachment | None:
        """The Bode plot, once the sweep is done (``--bode`` and the log's final attachments)."""
        return Attachment("bode.png", self.bode_png(), "image/png") if self.done else None


# --- bench run sweep -----------------------------------------------------------------------------

_DEFAULTS = SweepSettings()
_SINE = "stepped sine (Vernon ch. 5.2)"


@dataclass
class SweepOptions:
    """`bench run sweep`."""

    axis: list[str] | None = setting(None, "axis (DAC name) to sweep, repeatable", parse=text_value, repeat=True,
                                     metavar="NAME", default_text="every axis", group=_SINE)
    freqs: list[float] | None = setting(None, "frequencies", unit="Hz", parse=numbers, metavar="F[,F…]",
                                        default_text="--points log-spaced from --fmin to --fmax", group=_SINE,
                                        min=0.001, max=10_000)
    fmin: float = setting(0.5, "lowest frequency", unit="Hz", group=_SINE, min=0.001, max=10_000)
    fmax: float | None = setting(None, "highest frequency", unit="Hz", parse=number,
                                 default_text="30, or 0.3 × the sample rate if that is lower", group=_SINE,
                                 min=0.001, max=10_000)
    points: int = setting(16, "frequencies between fmin and fmax", group=_SINE, min=1, max=1000)
    amplitude: float = setting(_DEFAULTS.amplitude, "sine amplitude", unit="codes", group=_SINE, above=0, max=65535)
    hold: list[float] | None = setting(None, "codes the axes hold, the sine's centre", parse=numbers,
                                       metavar="C[,C…]", default_text="the profile's safe codes", group=_SINE,
                                       min=0, max=65535)
    settle: float = setting(_DEFAULTS.settle_s, "settling per frequency", unit="s", group=_SINE, min=0, max=600)
    settle_periods: int = setting(_DEFAULTS.settle_periods, "settling per frequency, periods, if longer",
                                  group=_SINE, min=0, max=1000)
    integrate: float = setting(_DEFAULTS.integrate_s, "integration per frequency", unit="s", group=_SINE,
                               min=0.01, max=600)
    integrate_periods: int = setting(_DEFAULTS.integrate_periods,
                                     "integration per frequency, whole periods, if longer", group=_SINE,
                                     min=1, max=1000)
    fit: list[float] = setting([float(v) for v in _DEFAULTS.orders], "fit orders: real poles, quadratic poles, "
                               "real zeros, quadratic zeros", parse=numbers, metavar="RP,CP,RZ,CZ", group=_SINE,
                               min=0, max=10)
    gain_only: bool = setting(False, "fit the gain data only (default: gain and phase)", group=_SINE)
    bode: Path | None = setting(None, "write the Bode plot (PNG) here at the end", parse=path, metavar="PATH",
                                group=_SINE)
    max_gain_error: float = setting(_DEFAULTS.max_gain_error_db, "peak |fit − data| gain error on an axis above "
                                    "which the verdict is poor-fit", unit="dB", min=0, group=_SINE)


def build(options: SweepOptions, run: RunSettings, rig: RigSession) -> Sweep:
    """Sweep the chosen axes about their hold codes, from where the rig's first scan found them."""
    names = [dac.name for dac, _ in rig.profile.axes]
    for name in options.axis or []:
        if name not in names:
            raise BadValue("--axis", name, f"one of {', '.join(names)}")
    orders = tuple(int(v) for v in options.fit)
    if len(orders) != 4 or any(v != o for v, o in zip(options.fit, orders)):
        raise BadValue("--fit", options.fit, "four whole numbers RP,CP,RZ,CZ")
    fmax = options.fmax if options.fmax is not None else min(30.0, 0.3 / rig.iface.interval_s)
    freqs = options.freqs if options.freqs is not None else np.geomspace(options.fmin, fmax, options.points).tolist()
    settings = SweepSettings(tuple(freqs), options.amplitude, options.settle, options.settle_periods,
                             options.integrate, options.integrate_periods, orders, not options.gain_only,
                             max_gain_error_db=options.max_gain_error)
    safe = [float(rig.profile.safe_codes[dac.index]) for dac, _ in rig.profile.axes]
    hold = per_axis(options.hold, len(names), "--hold") if options.hold else safe
    columns = feedback_columns(rig)
    start = [float(rig.first_scan.codes[columns[j]]) for j in range(len(names))]
    axes = [names.index(a) for a in options.axis] if options.axis else list(range(len(names)))
    return Sweep(names, axes, hold, start, rig.iface.interval_s,
                 [(dac.min_code, dac.max_code) for dac, _ in rig.profile.axes], settings)


VERDICTS = (
    Verdict("ok", True, "on every axis swept, the fit's peak |gain error| over the points above noise is within "
            "--max-gain-error"),
    Verdict("poor-fit", False, "an axis's fit misses its measured gain by more than --max-gain-error somewhere"),
)

SPEC = ProcedureSpec("sweep", "stepped-sine frequency response and factored transfer-function fit",
                     "Vernon ch. 5.2", SweepOptions, build, plays_motion=False, saves="bode", verdicts=VERDICTS,
                     figures=(Figure("natural_frequency_hz", "natural frequency", "Hz"),
                              Figure("gain_error", "peak gain error of the fit", "dB"),
                              Figure("max_gain_error_db", "allowed", "dB")))
