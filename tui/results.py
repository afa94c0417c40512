"""`ResultsPanel`: a finished run's final figures, drawn from its result and its cycle summaries.

One reader per procedure picks the figures an engineer looks at first (identify: fit, order,
DC gain, Bode magnitude and phase of the model against the validation data, advice;
selftune: poles and the response against the design; sweep: the frequency response and
fitted modes; mracs: tuned against untuned error; speedup: duration and SP1–SP6 per cycle;
learn: the error per cycle against its bounds). Results grow new figures over time, so every
key is read defensively: what is there is shown, what is not is left out; a procedure with
no reader of its own gets its scalar figures listed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Static

from tui.braille import Series
from tui.cycle_table import format_value
from tui.line_plot import LinePlot
from tui.motion_panel import AXIS_STYLES

DATA_STYLE, MODEL_STYLE = "yellow", "cyan"
_BOOK_KEEPING = {"link", "spoiled", "faults", "injected", "bad_samples_basis", "bad_samples_logged", "log",
                 "verdict_reason", "procedure", "rig", "transport", "wall_s", "cycles", "cycles_attempted", "ticks"}


@dataclass
class Figures:
    """What the panel shows of one run: lines of text and up to two plots (title, series)."""

    lines: list[str] = field(default_factory=list)
    plots: list[tuple[str, list[Series]]] = field(default_factory=list)

    def add(self, label: str, value: Any, unit: str = "") -> None:
        """A ``label: value unit`` line, when the value is there."""
        if value is not None and value != [] and value != {}:
            self.lines.append(f"{label}: {format_value(value)}{' ' + unit if unit else ''}")


def _numbers(values: Any) -> list[float] | None:
    """``values`` as floats when it is a non-empty list of numbers, else None."""
    if not isinstance(values, (list, tuple)) or not values:
        return None
    try:
        return [float(v) if v is not None else math.nan for v in values]
    except (TypeError, ValueError):
        return None


def _db(gains: list[float]) -> np.ndarray:
    return 20 * np.log10(np.maximum(np.asarray(gains, dtype=float), 1e-12))


def _per_cycle(cycles: Sequence[Mapping[str, Any]], key: str) -> list[list[float]]:
    """``key`` of every cycle that has it, as one list per axis (a scalar is one axis)."""
    rows = []
    for c in cycles:
        value = c.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            rows.append([float(value)])
        elif _numbers(value) is not None:
            rows.append(_numbers(value))
    width = min((len(r) for r in rows), default=0)
    return [[r[j] for r in rows] for j in range(width)]


def _axis_series(columns: list[list[float]], axes: Sequence[str], suffix: str = "") -> list[Series]:
    return [Series((axes[j] if j < len(axes) else f"axis {j}") + suffix, col, AXIS_STYLES[j % len(AXIS_STYLES)])
            for j, col in enumerate(columns)]


def _identify(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    f.add("order (na, nb, nk)", result.get("order"))
    f.add("validation fit", result.get("fit_pct"), "%")
    f.add("estimation fit", result.get("fit_pct_estimation"), "%")
    f.add("DC gain", result.get("dc_gain"))
    f.add("frequency-response mismatch", result.get("frequency_mismatch_pct"), "%")
    clock = result.get("clock")
    if isinstance(clock, Mapping):
        f.add("clock", clock.get("reason") or clock.get("verdict"))
    for advice in result.get("advice") or []:
        f.lines.append(f"advice: {advice}")
    response = result.get("frequency_response")
    if isinstance(response, Mapping):
        hz = _numbers(response.get("hz")) or []
        span = f", {hz[0]:.3g}–{hz[-1]:.3g} Hz" if hz else ""
        for what, data_key, model_key, convert in (("magnitude, dB", "data_gain", "model_gain", _db),
                                                   ("phase, °", "data_phase_deg", "model_phase_deg", np.asarray)):
            data, model = _numbers(response.get(data_key)), _numbers(response.get(model_key))
            series = [Series(name, convert(values), style) for name, values, style in
                      (("validation data", data, DATA_STYLE), ("model", model, MODEL_STYLE)) if values]
            if series:
                f.plots.append((f"Bode {what}{span}", series))
    return f


def _poles(poles: Any) -> str | None:
    """``[[re, im], …]`` as ``0.035±0.244j, 0.006`` (a conjugate pair once), or None."""
    if not isinstance(poles, list) or not poles:
        return None
    out: list[str] = []
    for pole in poles:
        re_im = _numbers(pole) if isinstance(pole, list) else [float(pole), 0.0]
        if not re_im or len(re_im) < 2:
            return None
        re, im = re_im[0], re_im[1]
        if im < 0:
            continue  # the conjugate of one already shown
        out.append(f"{re:.4g}±{im:.4g}j" if im > 0 else f"{re:.4g}")
    return ", ".join(out)


def _selftune(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    f.add("model order", result.get("order"))
    # The real loop, measured from the logged r and y, beside its design (the estimate's own
    # closed-loop poles equal the design by construction, so they are not shown).
    f.add("measured from", result.get("measured_from_s"), "s")
    f.add("overshoot, measured / design", _pair(result, "measured_overshoot_pct", "design_overshoot_pct"), "%")
    f.add("rise time 10–90 %, measured / design", _pair(result, "measured_rise_time_s", "design_rise_time_s"), "s")
    f.add("steady-state error, measured", result.get("measured_steady_state_error_pct"), "% of the step")
    f.add("closed-loop poles, measured", _poles(result.get("measured_closed_loop_poles")))
    f.add("closed-loop poles, design", _poles(result.get("design_poles")))
    f.add("ωn rad/s, ζ: measured", result.get("measured_wn_zeta"))
    f.add("ωn rad/s, ζ: design", result.get("design_wn_zeta"))
    f.add("switched on at", result.get("switch_on_s"), "s")
    f.add("restarts", len(result.get("restarts") or []))
    measured = _numbers(result.get("step_response") or result.get("measured_response"))
    design = _numbers(result.get("design_response") or result.get("designed_response"))
    series = [Series(n, v, s) for n, v, s in (("measured", measured, DATA_STYLE), ("design", design, MODEL_STYLE))
              if v]
    if series:
        f.plots.append(("step response: measured / design", series))
    tracking = next((k for k in (cycles[-1] if cycles else {}) if k.startswith("tracking_rms")), None)
    if tracking:
        f.plots.append((f"{tracking} per cycle", _axis_series(_per_cycle(cycles, tracking), ["tracking"])))
    return f


def _pair(result: Mapping[str, Any], first: str, second: str) -> str | None:
    """``"a / b"`` of two figures of ``result`` (a missing one as –), or None when neither is there."""
    a, b = result.get(first), result.get(second)
    if a is None and b is None:
        return None
    return " / ".join("–" if v is None else format_value(v) for v in (a, b))


def _sweep(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    for axis, fit in (result.get("factors") or {}).items():
        if not isinstance(fit, Mapping):
            continue
        f.add(f"{axis} fitted gain", fit.get("gain"))
        f.add(f"{axis} real poles", _numbers(fit.get("real_poles_s")), "s")
        for mode in fit.get("complex_poles") or []:
            if isinstance(mode, Mapping):
                f.lines.append(f"{axis} mode: {format_value(mode.get('wn_hz'))} Hz, ζ {format_value(mode.get('zeta'))}")
    for label, key in (("natural frequency", "natural_frequency_hz"), ("fit gain error", "gain_error")):
        value = result.get(key)
        if isinstance(value, Mapping):
            for axis, v in value.items():
                f.add(f"{axis} {label}", v, "Hz" if key == "natural_frequency_hz" else "")
    gains, phases = [], []
    for j, (axis, data) in enumerate((result.get("axes") or {}).items()):
        points = data.get("points") if isinstance(data, Mapping) else None
        if not points:
            continue
        style = AXIS_STYLES[j % len(AXIS_STYLES)]
        hz = [p.get("frequency_hz") for p in points]
        f.lines.append(f"{axis}: {len(points)} frequencies, {min(hz):.3g}–{max(hz):.3g} Hz")
        gains.append(Series(axis, _db([p.get("gain", math.nan) for p in points]), style))
        phases.append(Series(axis, [p.get("phase_deg", math.nan) for p in points], style))
    if gains:
        f.plots += [("frequency response: gain, dB", gains), ("frequency response: phase, °", phases)]
    return f


def _mracs(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    f.add("tuning", result.get("tuning"))
    tuned, untuned = _numbers(result.get("tuned_peak_error")), _numbers(result.get("untuned_peak_error"))
    for j, axis in enumerate(axes):
        if tuned and untuned and j < min(len(tuned), len(untuned)):
            f.lines.append(f"{axis}: peak error tuned {tuned[j]:g} / untuned {untuned[j]:g} codes")
    f.add("model-following peak error", result.get("model_peak_error"), "codes")
    for key, label in (("tuned_peak_error", " tuned"), ("untuned_peak_error", " untuned")):
        columns = _per_cycle(cycles, key)
        if columns:
            f.plots.append((f"peak error per cycle:{label}, codes", _axis_series(columns, axes)))
    return f


def _speedup(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    f.add("chosen duration", result.get("chosen_duration"), "s")
    f.add("stop reason", result.get("stop_reason"))
    f.add("final peak error", result.get("final_peak_error"), "codes")
    for c in cycles[-4:]:
        sp = "  ".join(f"{k.upper()} {format_value(c[k])}" for k in (f"sp{i}" for i in range(1, 7))
                       if c.get(k) is not None)
        if "duration_s" in c or sp:
            f.lines.append(f"cycle {c.get('cycle')}: {format_value(c.get('duration_s', ''))} s  {sp}")
    durations = _per_cycle(cycles, "duration_s")
    if durations:
        f.plots.append(("duration per cycle, s", _axis_series(durations, ["duration"])))
    sp6 = _per_cycle(cycles, "sp6")
    if sp6:
        f.plots.append(("SP6 per cycle", _axis_series(sp6, axes)))
    return f


def _learn(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    f.add("cycles to tune", result.get("cycles_to_tune"))
    for label, key in (("final peak error, tuned window", "final_peak_error_tuned_window"),
                       ("final peak error, whole cycle", "final_peak_error_whole_cycle"),
                       ("final mean error", "final_mean_error"), ("bounds", "bounds")):
        f.add(label, result.get(key), "codes")
    bounds = _numbers(result.get("bounds")) or _numbers(cycles[-1].get("bounds") if cycles else None)
    peaks = _per_cycle(cycles, "peak_error")
    if peaks:
        series = _axis_series(peaks, axes)
        if bounds:
            series += [Series(f"bound {axes[j] if j < len(axes) else j}", [b] * len(peaks[0]), "red")
                       for j, b in enumerate(bounds[:len(peaks)])]
        f.plots.append(("peak error per cycle against the bounds, codes", series))
    return f


def _scalars(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    f = Figures()
    for key, value in result.items():
        if key in _BOOK_KEEPING or key == "verdict" or isinstance(value, Mapping):
            continue
        if not isinstance(value, list) or len(value) <= 4:
            f.add(key, value)
    peaks = _per_cycle(cycles, "peak_error")
    if peaks:
        f.plots.append(("peak error per cycle, codes", _axis_series(peaks, axes)))
    return f


READERS: dict[str, Callable[[Mapping[str, Any], Sequence[Mapping[str, Any]], Sequence[str]], Figures]] = {
    "identify": _identify, "selftune": _selftune, "sweep": _sweep, "mracs": _mracs, "speedup": _speedup,
    "learn": _learn,
}
"""Procedure → what its results panel shows; any other procedure gets its scalar figures."""


def figures_of(result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]], axes: Sequence[str]) -> Figures:
    """The figures of a finished run (its result, its cycle summaries, the rig's axis names)."""
    good = [c for c in cycles if c.get("verdict") not in ("repeat", "aborted")]
    figures = READERS.get(str(result.get("procedure")), _scalars)(result, good, axes)
    head = f"{result.get('procedure', 'run')}: {result.get('verdict')}, {result.get('cycles', 0)} cycles"
    figures.lines[:0] = [head] + ([str(result["verdict_reason"])] if result.get("verdict_reason") else [])
    return figures


class ResultsPanel(Vertical):
    """The newest finished run's figures: a text column and up to two plots.

    Args:
        axes: axis names of the rig.
    """

    DEFAULT_CSS = """
    ResultsPanel { height: 3fr; border: round $accent; display: none; }
    ResultsPanel.-shown { display: block; }
    ResultsPanel #result-figures { width: 1fr; height: 1fr; padding: 0 1; }
    ResultsPanel #result-plots { width: 1fr; }
    ResultsPanel LinePlot { min-height: 5; }
    """

    def __init__(self, axes: Sequence[str], *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.axes = list(axes)
        self.border_title = "result"
        self.figures: Figures | None = None
        """What is shown now (None before the first run ends)."""

    def compose(self) -> ComposeResult:
        """The figures and two plots side by side."""
        with Horizontal():
            yield Static("", id="result-figures")
            with Vertical(id="result-plots"):
                yield LinePlot("", "", id="result-plot-0")
                yield LinePlot("", "", id="result-plot-1")

    def show(self, result: Mapping[str, Any], cycles: Sequence[Mapping[str, Any]]) -> None:
        """Show a finished run's figures (its result and its cycle summaries)."""
        self.figures = figures_of(result, cycles, self.axes)
        self.border_title = f"result: {result.get('procedure', 'run')}"
        self.query_one("#result-figures", Static).update("\n".join(self.figures.lines))
        for j in range(2):
            plot = self.query_one(f"#result-plot-{j}", LinePlot)
            title, series = self.figures.plots[j] if j < len(self.figures.plots) else ("", [])
            plot.border_title = title
            plot.display = bool(series)
            plot.plot(series)
        self.add_class("-shown")

    def hide(self) -> None:
        """Fold away (a new run started)."""
        self.remove_class("-shown")
