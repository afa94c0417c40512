"""`CycleTable`: one row per cycle summary, with a column for every field any cycle reported.

Not a `DataTable`: a growing DataTable changes its virtual size with every row, and in
Textual that re-lays out the whole screen — about as costly as everything else the console
draws during a run, and the rig thread waits for the GIL meanwhile. This widget has a fixed
size and draws the rows that fit, following the newest; ↑/↓, PgUp/PgDn, Home/End scroll
back through the run (the full record is the log's ``/bench/cycle``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from rich.console import RenderableType
from rich.text import Text
from textual.binding import Binding
from textual.widget import Widget

from tui.units import ErrorUnits

_FIRST = ("cycle", "verdict", "ticks")
_SKIPPED = {"first_tick", "t", "faults"}
_VERDICT_STYLES = {"repeat": "yellow", "aborted": "red", "diverged": "red"}


def format_value(value: Any) -> str:
    """A summary field as a short cell (lists joined, floats to 4 significant digits)."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return " ".join(format_value(v) for v in value)
    return str(value)


class CycleTable(Widget, can_focus=True):
    """The cycles of the current run; columns appear as the procedure reports new fields.

    Tracking-error columns (the procedure's ``error_fields``) are in the axes' units or in
    codes, as `units` says; the header names the unit.
    """

    DEFAULT_CSS = """
    CycleTable { height: 1fr; border: round $panel-lighten-2; text-wrap: nowrap; text-overflow: ellipsis; }
    CycleTable:focus { border: round $accent; }
    """
    BINDINGS = [
        Binding("up", "scroll_rows(-1)", "Earlier", show=False),
        Binding("down", "scroll_rows(1)", "Later", show=False),
        Binding("pageup", "scroll_rows(-10)", "Page up", show=False),
        Binding("pagedown", "scroll_rows(10)", "Page down", show=False),
        Binding("home", "scroll_rows(-1000000)", "First", show=False),
        Binding("end", "scroll_rows(1000000)", "Newest", show=False),
    ]

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.border_title = "cycles"
        self.keys: list[str] = []
        """The summary fields shown, in column order."""
        self.summaries: list[Mapping[str, Any]] = []
        """Every cycle's summary, in order."""
        self.units = ErrorUnits()
        """How the error columns are shown."""
        self.last_row: int | None = None
        """Index of the bottom row shown, or None to follow the newest."""

    @property
    def row_count(self) -> int:
        """Cycles in the table."""
        return len(self.summaries)

    def reset(self, units: ErrorUnits | None = None) -> None:
        """Empty the table for a new run (whose error fields and units are ``units``)."""
        self.keys, self.summaries, self.last_row = [], [], None
        self.units = units or self.units
        self._show_range()
        self.refresh()

    def add_cycles(self, summaries: list[Mapping[str, Any]]) -> None:
        """Append rows, adding columns for fields not seen yet."""
        for summary in summaries:
            self.keys += [k for k in dict.fromkeys((*_FIRST, *summary)) if k not in self.keys
                          and k not in _SKIPPED and not k.startswith("_")]
            self.summaries.append(summary)
        if summaries:
            self._show_range()
            self.refresh()

    def show_units(self, in_units: bool) -> None:
        """Error columns in the axes' units (True) or in codes."""
        self.units = replace(self.units, in_units=in_units)
        self.refresh()

    def cells(self, index: int) -> list[str]:
        """The cells of cycle ``index`` as shown, one per column."""
        summary = self.summaries[index]
        return [format_value(self.units.shown(k, summary.get(k, ""))) for k in self.keys]

    def action_scroll_rows(self, delta: int) -> None:
        """Scroll by ``delta`` rows; scrolling past the newest follows new cycles again."""
        newest = len(self.summaries) - 1
        bottom = (newest if self.last_row is None else self.last_row) + delta
        self.last_row = None if bottom >= newest else max(bottom, min(self._visible_rows() - 1, newest))
        self._show_range()
        self.refresh()

    def _window(self) -> tuple[int, int]:
        stop = len(self.summaries) if self.last_row is None else self.last_row + 1
        return max(stop - self._visible_rows(), 0), stop

    def on_resize(self) -> None:
        """Keep the row range in the border right after a resize."""
        self._show_range()

    def _show_range(self) -> None:
        start, stop = self._window()
        self.border_subtitle = f"{start + 1}–{stop} of {len(self.summaries)}" if self.summaries else ""

    def _visible_rows(self) -> int:
        return max(self.content_size.height - 1, 1)  # one line for the header

    def render(self) -> RenderableType:
        """The header and the rows that fit, ending at the newest (or where the operator scrolled).

        Columns are laid out here rather than by a Rich ``Table``, which costs ten times more
        to measure and render at every refresh.
        """
        if not self.keys:
            return Text("no cycles yet", style="dim")
        start, stop = self._window()
        shown = [self.cells(i) for i in range(start, stop)]
        headers = [f"{key} [{unit}]" if (unit := self.units.label(key)) else key for key in self.keys]
        widths = [max(len(header), *(len(row[i]) for row in shown)) for i, header in enumerate(headers)]
        verdict = self.keys.index("verdict")
        text = Text("  ".join(header.ljust(w) for header, w in zip(headers, widths)), style="bold", no_wrap=True)
        for row in shown:
            line = "  ".join(cell.ljust(w) for cell, w in zip(row, widths))
            text.append("\n").append(line, style=_VERDICT_STYLES.get(row[verdict], ""))
        return text
