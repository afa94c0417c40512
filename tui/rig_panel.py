"""`RigPanel`: the connection and rig status — transport, node, clock, link counters, heartbeat."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rich.text import Text
from textual.widgets import Static

from bench.perf import bus_load, format_bitrate, url_bitrate

# The bus-load figure is the share of a classic CAN bus (the transport URL's bitrate=, else
# 1 Mbit/s) that the frames/s would take as worst-case 8-byte frames (`bench.perf.frame_bits`).
# On the bench's own network transports no CAN bus exists: there it is what the traffic would
# need of one ("would be"); on a real interface it is the load it puts on that bus.
_NOT_A_CAN_BUS = ("virtual", "udp_multicast")
_HEARTBEAT_LATE_S = 0.5
_RATE_WINDOW_S = 1.0
_FAULT_COUNTERS = ("lost", "duplicate", "out_of_order", "resyncs", "resent", "timeouts",
                   "bad_frames", "error_frames")


class RigPanel(Static):
    """Shows the newest rig snapshot (a mapping from `tui.rig_link.RigLink`)."""

    DEFAULT_CSS = """
    RigPanel { border: round $accent; padding: 0 1; height: 13; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__("connecting…", id=id)
        self.border_title = "rig"
        self.status: dict[str, Any] = {}
        """The newest snapshot shown."""
        self.frames_per_s: float | None = None
        """Frames (sent + received) per second between the last two snapshots."""
        self._previous: Mapping[str, Any] | None = None
        self._shown: Text | None = None

    def show_status(self, status: Mapping[str, Any]) -> None:
        """Show a snapshot; frames/s is averaged over about a second of snapshots."""
        previous = self._previous
        if previous is None:
            self._previous = status
        elif status["stamp"] - previous["stamp"] >= _RATE_WINDOW_S:
            self.frames_per_s = (_frames(status) - _frames(previous)) / (status["stamp"] - previous["stamp"])
            self._previous = status
        self.status = {**self.status, **status}
        lines = self._lines()
        if lines != self._shown:  # most snapshots change nothing visible: skip the redraw
            self._shown = lines
            self.update(lines, layout=False)  # fixed height: no re-layout

    def _lines(self) -> Text:
        # Plain lines rather than a Rich table: this is redrawn ten times a second.
        s = self.status
        rows = _Lines()
        state = s.get("state", "no heartbeat")
        age = s.get("heartbeat_age_s")
        late = age is not None and age > _HEARTBEAT_LATE_S
        rows.add_row("rig", f"{s.get('rig', '?')}  via {s.get('transport', '?')}")
        rows.add_row("node", f"{s.get('node', '?')}  protocol {s.get('protocol', '?')}  "
                     f"state " + ("[red]" if state == "FAULT" or late else "[green]") + f"{state}[/]")
        rows.add_row("heartbeat", Text(f"{age:.1f} s ago" if age is not None else "—",
                                       style="red" if late else ""))
        interval = s.get("interval_s")
        rows.add_row("clock", f"{interval * 1e3:g} ms  {s.get('mode', '?')}" if interval else "?")
        tick = s.get("tick")
        rows.add_row("tick", "stopped" if tick is None else str(tick))
        fps = self.frames_per_s
        rows.add_row("frames/s", "—" if fps is None else f"{fps:,.0f}  {_load_text(fps, s.get('transport', ''))}")
        rows.add_row("overruns", str(s.get("overruns", 0)))
        counters = s.get("counters", {})
        rows.add_row("MUX slips", str(counters.get("mux_slips", 0)))
        faults = [f"{k.replace('_', ' ')} {counters[k]}" for k in _FAULT_COUNTERS if counters.get(k)]
        rows.add_row("faults", Text(", ".join(faults) or "none", style="yellow" if faults else ""))
        if s.get("dac") is not None:
            rows.add_row("DAC", " ".join(str(c) for c in s["dac"]))
        elif "dac" in s:
            rows.add_row("DAC", Text(s.get("dac_error", "read back between runs"), style="dim"))
        return rows.text


def _load_text(frames_per_s: float, transport: str) -> str:
    bitrate = url_bitrate(transport)
    load = f"{bus_load(frames_per_s, bitrate):.0%} of a {format_bitrate(bitrate)} CAN bus"
    return f"would be {load}" if transport.partition(":")[0] in _NOT_A_CAN_BUS else f"≈ {load}"


def _frames(status: Mapping[str, Any]) -> int:
    counters = status.get("counters", {})
    return counters.get("frames_tx", 0) + counters.get("frames_rx", 0)


class _Lines:
    """Label/value rows as one `Text` (labels bold, padded to one width)."""

    _LABEL_WIDTH = 10

    def __init__(self) -> None:
        self.text = Text(no_wrap=True, overflow="ellipsis")

    def add_row(self, label: str, value: str | Text) -> None:
        """Append one row; ``value`` may carry Rich markup (a str) or styles (a Text)."""
        if self.text:
            self.text.append("\n")
        self.text.append(label.ljust(self._LABEL_WIDTH), style="bold")
        self.text.append_text(value if isinstance(value, Text) else Text.from_markup(value))
