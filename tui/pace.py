"""The console's pace for lockstep runs: real time, N ×, or as fast as possible; and a hold.

In lockstep the rig ticks only when the bench sends a DAC frame, so a run is as fast as the
link: a demo learn is over in two seconds, too fast to watch or pause. `PacedInterface`
stands in for the driver's interface during a console run and, before each tick's frame,
asks the `Pacer` to wait until that tick is due at the chosen pace. The same place holds the
run still mid-cycle when the operator pauses: no frame, no tick, the plant waits where it
is. Heartbeats that queue meanwhile are read first on resuming, so the link is not declared
lost. A realtime run is not paced (its node keeps its own clock) and pauses at the cycle
boundary instead.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

PACES: tuple[float | None, ...] = (None, 1.0, 2.0, 5.0, 10.0)
"""The paces offered, in the order F4 steps through them: None is as fast as possible, a
number is simulated seconds per wall-clock second (1.0: real time)."""
_BEHIND_S = 0.25
"""Further behind than this (a slow redraw, a busy machine), the pace starts afresh from now
instead of racing to catch up."""


def pace_label(pace: float | None) -> str:
    """``"as fast as possible"``, ``"real time"`` or ``"5×"``."""
    if pace is None:
        return "as fast as possible"
    return "real time" if pace == 1.0 else f"{pace:g}×"


class Pacer:
    """Spaces lockstep ticks in wall-clock time and holds them while paused (thread-safe).

    Args:
        pace: simulated seconds per wall second, or None for as fast as possible.
        on_hold: called on the rig thread when a hold takes effect (before it waits).
    """

    def __init__(self, pace: float | None = None, on_hold: Callable[[], None] | None = None) -> None:
        self._cond = threading.Condition()
        self._pace = pace
        self._held = False
        self._origin: float | None = None
        self._since_origin = 0
        self.on_hold = on_hold
        """Called on the rig thread when a hold takes effect."""
        self.ticks = 0
        """Ticks paced since `reset` (the current run's)."""
        self.held_at: int | None = None
        """The rig tick at which the newest hold took effect, or None."""

    @property
    def pace(self) -> float | None:
        """The pace now (None: as fast as possible)."""
        return self._pace

    def set_pace(self, pace: float | None) -> None:
        """Change the pace; it applies from the next tick."""
        with self._cond:
            self._pace, self._origin = pace, None
            self._cond.notify_all()

    @property
    def held(self) -> bool:
        """True between `hold` and `release`."""
        return self._held

    def hold(self) -> None:
        """Hold the run before its next tick."""
        with self._cond:
            self._held = True

    def release(self) -> None:
        """Let a held run go on."""
        with self._cond:
            self._held, self._origin = False, None
            self._cond.notify_all()

    def reset(self) -> None:
        """A new run: count its ticks from 0, no hold."""
        with self._cond:
            self._held, self._origin, self.ticks, self.held_at = False, None, 0, None
            self._cond.notify_all()

    def tick(self, interval_s: float, rig_tick: int | None = None) -> None:
        """Wait until the next tick is due (and while held); called on the rig thread before each tick.

        Args:
            interval_s: the sample interval, s.
            rig_tick: the rig's tick now (recorded in `held_at` when a hold takes effect).
        """
        with self._cond:
            if self._held:
                self.held_at = rig_tick
                if self.on_hold is not None:
                    self.on_hold()
                while self._held:
                    self._cond.wait()
            self.ticks += 1
            if self._pace is None:
                return
            now = time.perf_counter()
            if self._origin is None or now - self._due(interval_s) > _BEHIND_S:
                self._origin, self._since_origin = now, 0
            self._since_origin += 1
            wait = self._due(interval_s) - now
            if wait > 0:
                self._cond.wait(wait)  # a pace change or a hold wakes it early: fine either way

    def _due(self, interval_s: float) -> float:
        assert self._origin is not None and self._pace is not None
        return self._origin + self._since_origin * interval_s / self._pace


class PacedInterface:
    """The driver's interface as the console runs it (everything else passed on): each lockstep
    tick paced by a `Pacer`, and each tick's DAC row and scan shown as it comes.

    Args:
        iface: the `drivers.interface` interface of the open rig.
        pacer: the pace and hold, or None (a realtime run: its node keeps the time).
        preview: called with each tick's DAC row and its scan as they come, for the live
            view (the run's validated samples follow at the cycle's end), or None.
    """

    def __init__(self, iface: Any, pacer: Pacer | None,
                 preview: Callable[[Sequence[int], Any], None] | None = None) -> None:
        self._iface, self._pacer, self._preview = iface, pacer, preview

    def __getattr__(self, name: str) -> Any:
        return getattr(self._iface, name)

    def exchange(self, codes: Sequence[int]) -> Any:
        """One closed-loop tick, when it is due."""
        if self._pacer is not None:
            self._pacer.tick(self._iface.interval_s, self._iface.tick)
        scan = self._iface.exchange(codes)
        if self._preview is not None:
            self._preview(codes, scan)
        return scan

    def stream(self, rows: Any, window: int, abort: Callable[[], bool] | None = None) -> Any:
        """A table's ticks, each frame sent when its tick is due.

        The driver asks ``abort`` before each frame it sends (and once more when the window
        is drained), so the pace is taken only when a frame went out since the last ask.
        """
        iface, sent_seen, pacer = self._iface, [-1], self._pacer

        def paced_abort() -> bool:
            sent = iface.counters.frames_tx
            if pacer is not None and sent != sent_seen[0]:
                sent_seen[0] = sent
                pacer.tick(iface.interval_s, iface.tick)
            return abort() if abort is not None else False

        preview = self._preview
        on_scan = None if preview is None else (lambda i, scan: preview(rows[i], scan))
        return iface.stream(rows, window, abort=paced_abort, on_scan=on_scan)
