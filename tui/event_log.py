"""`EventLog`: faults, operator actions and state changes as they happen."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from rich.text import Text
from textual.widgets import RichLog

_STYLES = {"fault": "yellow", "warning": "yellow", "estop": "bold red", "error": "red", "stop": "bold", "start": "green",
           "connected": "green"}


class EventLog(RichLog):
    """One line per event: wall time, run time (s) when the event came from a run, kind, message."""

    DEFAULT_CSS = """
    EventLog { height: 9; border: round $panel-lighten-2; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id, wrap=True, markup=False, max_lines=2000)
        self.border_title = "events"
        self.kinds: list[str] = []
        """The kind of every event shown, in order (for tests and summaries)."""

    def add_event(self, event: Mapping[str, Any]) -> None:
        """Append one event (``t`` may be None for console events)."""
        kind = str(event.get("kind", "?"))
        self.kinds.append(kind)
        t = event.get("t")
        line = Text(time.strftime("%H:%M:%S "), style="dim")
        line.append(f"{t:9.2f} s " if isinstance(t, (int, float)) else " " * 12, style="dim")
        line.append(f"{kind:<12}", style=_STYLES.get(kind, "cyan"))
        line.append(str(event.get("message", "")))
        self.write(line)
