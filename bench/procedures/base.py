"""What a procedure is to the runner (SPEC §7): per-cycle state, no bus, no files.

A procedure says what each cycle needs (`plan_cycle`) and learns from what came back
(`finish_cycle`); the runner does the I/O, enforces limits, handles faults and logs. That
split lets a procedure be unit-tested by feeding it arrays, with no rig at all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from drivers.scan import Scan


@dataclass(frozen=True)
class CyclePlan:
    """What the next cycle needs.

    Attributes:
        table: open-loop command codes, shape (n_ticks, n_axes), streamed pipelined; or None.
        ticks: for a closed-loop cycle, how many ticks to run.
        control: for a closed-loop cycle, ``control(i, scan) -> codes per axis`` at tick i,
            given the newest scan; the runner exchanges one tick at a time.
    """

    table: np.ndarray | None = None
    ticks: int = 0
    control: Callable[[int, Scan], Any] | None = None


@dataclass(frozen=True)
class CycleData:
    """What came back from one completed cycle.

    Attributes:
        cycle: cycle number (attempts counted from 0).
        command: codes sent, shape (n_ticks, n_axes).
        response: each axis's feedback on the command's code scale, shape (n_ticks, n_axes):
            the feedback ADC codes themselves where DAC and ADC share a calibration (the
            robot), else converted through both calibrations (the mill's −1 V/mm reference
            against its −2 V/mm position channel), so ``command − response`` is the error.
            Row i is the scan that answers command row i (one interval later) — except in a
            realtime closed loop, where row i is the scan of the tick command i is latched
            at, so it answers command i − 1 (a sampled loop's one-interval computation delay).
        adc: every scanned channel's codes, shape (n_ticks, n_channels).
        first_tick: the newest scan's tick when the cycle began; command row 0 is latched at
            it in lockstep, at the tick after it in realtime.
        interval_s: sample interval, s.
    """

    cycle: int
    command: np.ndarray
    response: np.ndarray
    adc: np.ndarray
    first_tick: int
    interval_s: float
    extra: dict[str, Any] = field(default_factory=dict)


class Procedure(Protocol):
    """The runner's view of a procedure."""

    name: str

    def plan_cycle(self, cycle: int) -> CyclePlan:
        """The command for cycle ``cycle``."""

    def finish_cycle(self, data: CycleData) -> dict[str, Any]:
        """Update from a completed, valid cycle; returns the cycle summary fields to log."""

    @property
    def done(self) -> bool:
        """True when the procedure has nothing more to do (converged, reached its goal)."""

    def result(self) -> dict[str, Any]:
        """Fields for the run's result (and ``--json``): at least ``verdict``."""


# Optional, looked up by the runner and `bench run`: ``messages() -> list[(kind, message)]``
# with kind ``"trace"`` (per-cycle arrays, `/bench/trace`) or ``"model"`` (estimates and
# controller, `/bench/model`), drained after every valid cycle; ``attachments()`` and
# ``final_attachments()`` -> list[(name, bytes, media type)], written into the log at the
# start (inputs such as the motion file) and at the end of a run (a tuned table, a model).
