"""Where a run's records go: the small interfaces the runner publishes through.

The runner knows no file format and no screen. It writes every record to one `RunRecord`:
the MCAP run log (`logs.writer.RunLog`), or the console's `tui.feed.FeedLog`, which passes
each record on to the run log and queues it for the screen. What a procedure produces (a
tuned table, a model, a Bode plot) goes to `OutputSink` s after every cycle that has it;
`OutputSaver` is the one that keeps it in a file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from bench.files import write_atomically
from bench.procedures.base import Attachment


class RunRecord(Protocol):
    """A run's record: one method per kind of message (the topics of `logs.schema`)."""

    def sample(self, message: Mapping[str, Any]) -> None:
        """One scan with the command that produced it."""

    def trace(self, message: Mapping[str, Any]) -> None:
        """A procedure's per-cycle arrays."""

    def model(self, message: Mapping[str, Any]) -> None:
        """A procedure's model estimate."""

    def event(self, message: Mapping[str, Any]) -> None:
        """Something that happened: a fault, a stop, an operator action."""

    def bus_stats(self, message: Mapping[str, Any]) -> None:
        """The link's counters at a cycle's end."""

    def cycle(self, message: Mapping[str, Any]) -> None:
        """A cycle's summary."""

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """A file kept with the run (the profile, the motion, a result)."""


class OutputSink(Protocol):
    """Takes what the procedure has produced so far, after every cycle that produced it."""

    def keep(self, output: Attachment) -> None:
        """Keep ``output`` (replacing what was kept before)."""


class OutputSaver:
    """Keeps a procedure's output in a file, rewritten whole after every cycle.

    A run that is stopped or killed still leaves the newest table or model behind, never half
    of one (`bench.files.write_atomically`).

    Args:
        path: the file (``--save-table``, ``--save-model``, ``--bode``).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def keep(self, output: Attachment) -> None:
        """Write ``output``'s bytes to the file."""
        write_atomically(self.path, output.data)
