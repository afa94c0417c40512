"""`play`: send the same command table every cycle and record the response."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.procedures.base import Attachment, CycleData, CyclePlan
from bench.procedures.inputs import load_sampled_motion, motion_attachment, read_table_file
from bench.procedures.spec import ProcedureSpec, path, setting
from drivers.errors import BadValue

if TYPE_CHECKING:
    from bench.session import RigSession
    from bench.start import RunSettings


def tracking_error(command: np.ndarray, response: np.ndarray) -> tuple[list[float], list[float]]:
    """Peak and mean absolute error per axis (command codes) of a response against its command."""
    err = np.abs(command - response)
    return np.round(err.max(axis=0), 3).tolist(), np.round(err.mean(axis=0), 3).tolist()


class Play:
    """Replay ``table`` (codes, shape (n_ticks, n_axes)) for ``cycles`` cycles.

    Args:
        table: the command table, integer codes.
        cycles: how many valid cycles to run.
        inputs: the files it plays (the motion or table file), kept in the run log.
    """

    name = "play"

    def __init__(self, table: np.ndarray, cycles: int, inputs: Sequence[Attachment] = ()) -> None:
        self.inputs = list(inputs)
        self.table = np.asarray(table, dtype=np.int64)
        if self.table.ndim != 2 or len(self.table) == 0:
            raise ValueError("a play table is a non-empty (n_ticks, n_axes) array")
        self.cycles = cycles
        self.completed = 0
        self.last: dict[str, Any] = {}

    def attachments(self) -> list[Attachment]:
        """The files it plays."""
        return list(self.inputs)

    def plan_cycle(self, cycle: int) -> CyclePlan:
        """The same table every cycle."""
        return CyclePlan(table=self.table)

    takes_partial_cycles = True
    """A cycle with a few spoiled samples counts: its errors are over the good ones."""

    def finish_cycle(self, data: CycleData) -> dict[str, Any]:
        """Record the per-axis peak and mean error of the cycle (over its good samples)."""
        good = slice(None) if data.valid is None else data.valid
        peak, mean = tracking_error(data.command[good], data.response[good])
        self.completed += 1
        self.last = {"peak_error": peak, "mean_error": mean}
        return dict(self.last)

    @property
    def done(self) -> bool:
        """After the requested number of valid cycles."""
        return self.completed >= self.cycles

    def result(self) -> dict[str, Any]:
        """Last cycle's errors; ``ok`` once every cycle ran."""
        return {"verdict": "ok" if self.done else "incomplete", **self.last}


@dataclass
class PlayOptions:
    """`bench run play`."""

    cycles: int = setting(3, "valid cycles to run", min=1, max=1_000_000)
    table: Path | None = setting(None, "play a table saved by learn/speedup --save-table instead of the motion",
                                 parse=path, metavar="PATH")


def build(settings: PlayOptions, run: RunSettings, rig: RigSession) -> Play:
    """The motion (or ``--table``) sampled for the rig, played ``cycles`` times."""
    if settings.table is not None:
        if run.param:
            raise BadValue("--param", run.param, "no motion parameters with --table (a saved table plays as it is)")
        table = read_table_file(settings.table, len(rig.profile.axes))
        return Play(table, settings.cycles, motion_attachment(settings.table))
    motion, sampled = load_sampled_motion(run, rig)
    return Play(sampled.codes, settings.cycles, motion_attachment(getattr(motion, "source", None)))


SPEC = ProcedureSpec("play", "send the same command table every cycle and record the response", "",
                     PlayOptions, build)
