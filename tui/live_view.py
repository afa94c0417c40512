"""`LiveView`: command, response and error of each axis over the current cycle."""

from __future__ import annotations

import numpy as np
from textual.app import ComposeResult
from textual.containers import Vertical

from drivers.profile import AdcChannel, DacChannel
from tui.braille import Series
from tui.line_plot import LinePlot

COMMAND_STYLE, RESPONSE_STYLE, ERROR_STYLE = "cyan", "yellow", "red"


class LiveView(Vertical):
    """Two plots per axis: command with response, and the error (command − response).

    Traces are in the axis's engineering units through the profile's calibrations (the
    command through its DAC channel's, the response through its feedback channel's), or in
    codes when `in_units` is off.

    Args:
        axes: the profile's axes, each a DAC channel and the ADC channel that measures it.
    """

    DEFAULT_CSS = """
    LiveView { width: 1fr; }
    LiveView .error { height: 1fr; }
    LiveView .track { height: 2fr; }
    """

    def __init__(self, axes: list[tuple[DacChannel, AdcChannel]], *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.axes = list(axes)
        """The axes plotted, in column order."""
        self.cycle: int | None = None
        """The cycle shown."""
        self.in_units = True
        """Engineering units (True) or codes (False)."""
        self._samples: list[tuple[list[int], list[int]]] = []

    @property
    def shown_ticks(self) -> int:
        """Ticks of `cycle` on the plots (the cycle under way fills as its ticks come)."""
        return len(self._samples)

    def unit(self, j: int) -> str:
        """The unit the traces of axis ``j`` are drawn in."""
        return (self.axes[j][0].unit or "units") if self.in_units else "codes"

    def compose(self) -> ComposeResult:
        """A tracking plot and an error plot per axis."""
        for j, (dac, _) in enumerate(self.axes):
            yield LinePlot(f"{dac.name}: command / response, {self.unit(j)}", "waiting for a cycle",
                           id=f"live-track-{j}", classes="track")
            yield LinePlot(f"{dac.name}: error, {self.unit(j)}", "", id=f"live-error-{j}", classes="error")

    def toggle_units(self) -> None:
        """Switch between engineering units and codes, and redraw."""
        self.in_units = not self.in_units
        for j, (dac, _) in enumerate(self.axes):
            self.query_one(f"#live-error-{j}", LinePlot).border_title = f"{dac.name}: error, {self.unit(j)}"
            self.query_one(f"#live-track-{j}", LinePlot).border_title = (
                f"{dac.name}: command / response, {self.unit(j)}")
        if self._samples and self.cycle is not None:
            self.show_samples(self.cycle, self._samples)

    def show_samples(self, cycle: int, samples: list[tuple[list[int], list[int]]]) -> None:
        """Plot the samples of ``cycle`` so far (rows of command and response codes per axis)."""
        self.cycle, self._samples = cycle, samples
        command = np.array([c for c, _ in samples], dtype=float).reshape(len(samples), -1)
        response = np.array([r for _, r in samples], dtype=float).reshape(len(samples), -1)
        for j, (dac, adc) in enumerate(self.axes):
            if j >= command.shape[1]:
                break
            wanted, got = command[:, j], response[:, j]
            if self.in_units:
                wanted, got = dac.cal.to_value(wanted), adc.cal.to_value(got)
            track = self.query_one(f"#live-track-{j}", LinePlot)
            track.border_title = f"{dac.name}: command / response, {self.unit(j)}, cycle {cycle}"
            track.plot([Series("command", wanted, COMMAND_STYLE), Series("response", got, RESPONSE_STYLE)])
            self.query_one(f"#live-error-{j}", LinePlot).plot([Series("error", wanted - got, ERROR_STYLE)])
