"""`ConvergenceView`: each valid cycle's error (or other per-cycle figure) across the run; the newest SP6 or model."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Static

from tui.braille import Series
from tui.cycle_table import format_value
from tui.line_plot import LinePlot
from tui.motion_panel import AXIS_STYLES
from tui.units import ErrorUnits

# The per-axis error field plotted, in order of preference: procedures report some of these.
ERROR_KEYS = ("rms_error", "peak_error", "mean_error")
_SHOWN_MODEL_KEYS = 6
SPOILED = ("repeat", "aborted")
"""Verdicts the runner gives cycles a fault spoiled: no procedure data, nothing to plot."""


def error_key(summary: Mapping[str, Any]) -> str | None:
    """The per-cycle figure of a summary to plot across the run.

    A per-axis error list (a preferred one, else any ``*error*`` list); else a single figure
    the procedure reports each cycle: an error or RMS (selftune's tracking and prediction
    error), else a fit (identify's ``fit_pct``), else a gain (sweep's, per frequency).
    """
    for key in ERROR_KEYS:
        if isinstance(summary.get(key), (list, tuple)):
            return key
    lists = [k for k, v in summary.items() if "error" in k and isinstance(v, (list, tuple))]
    if lists:
        return lists[0]
    numbers = [k for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    for wanted in ("error", "rms", "fit_pct", "gain"):
        found = next((k for k in numbers if wanted in k and not k.endswith("_ci")), None)
        if found:
            return found
    return None


class ConvergenceView(Vertical):
    """Per-cycle error per axis (valid cycles only), with the newest SP6 and model coefficients.

    Args:
        axes: axis names.
    """

    DEFAULT_CSS = """
    ConvergenceView { height: 1fr; }
    ConvergenceView #model { height: auto; max-height: 4; color: $text-muted; padding: 0 1; }
    """

    def __init__(self, axes: list[str], *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.axes = list(axes)
        """Axis names."""
        self.key: str | None = None
        """The summary field plotted."""
        self.history: list[list[float]] = []
        """That field of every valid cycle so far, per axis, as reported (codes for an error)."""
        self.units = ErrorUnits()
        """How an error field is drawn: in the axes' units or in codes."""

    def compose(self) -> ComposeResult:
        """The convergence plot and the model line."""
        yield LinePlot("error per cycle", "no valid cycle yet", id="convergence-plot")
        yield Static("", id="model")

    def reset(self, units: ErrorUnits | None = None) -> None:
        """Forget the previous run (the next one's error fields and units are ``units``)."""
        self.key, self.history = None, []
        self.units = units or self.units
        self.query_one("#convergence-plot", LinePlot).plot([])
        self.query_one("#model", Static).update("")

    def add_cycles(self, summaries: list[Mapping[str, Any]]) -> None:
        """Add the valid cycles' errors (drawn by the next `redraw`)."""
        for summary in summaries:
            if summary.get("verdict") in SPOILED:
                continue
            self.key = self.key or error_key(summary)
            value = summary.get(self.key) if self.key else None
            if isinstance(value, (list, tuple)):
                self.history.append([float(v) for v in value])
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                self.history.append([float(value)])
            if "sp6" in summary:
                self.query_one("#model", Static).update(f"SP6 {format_value(summary['sp6'])}")

    def redraw(self) -> None:
        """Draw the history so far."""
        if not self.history:
            return
        plot = self.query_one("#convergence-plot", LinePlot)
        unit = self.units.label(self.key) if self.key else ""
        plot.border_title = f"{self.key} per cycle" + (f", {unit}" if unit else "")
        columns = list(zip(*(self.units.shown(self.key, row) for row in self.history)))
        plot.plot([Series(self.axes[j] if j < len(self.axes) else f"axis {j}", col, AXIS_STYLES[j % len(AXIS_STYLES)])
                   for j, col in enumerate(columns)])

    def show_units(self, in_units: bool) -> None:
        """Draw an error field in the axes' units (True) or in codes."""
        self.units = replace(self.units, in_units=in_units)
        self.redraw()

    def show_model(self, message: Mapping[str, Any]) -> None:
        """Show the newest model estimate's fields (coefficients, covariance trace …)."""
        fields = [(k, v) for k, v in message.items() if k not in ("t", "cycle")][:_SHOWN_MODEL_KEYS]
        self.query_one("#model", Static).update("model  " + "  ".join(f"{k} {format_value(v)}" for k, v in fields))
