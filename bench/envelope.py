"""The command envelope of a rig: its profile's code range, velocity and acceleration limits.

Enforced like a servo controller's interlock, twice over (the rig's node clamps to the
range a third time, whatever reaches it):

- **Before a run** (`check_motion`, `check_table`): a motion or command table that leaves
  the range, or is faster or harsher than the profile's ``max_velocity`` /
  ``max_acceleration``, is refused with one line naming the axis, the row and the figure
  against the limit. The figures are `bench.motion.feasibility`'s, the check ``bench motion
  check`` makes: a motion is judged by its laws' own derivatives; a table of codes has none,
  so it is given derivatives by differences (`table_as_motion`). A motion's steps between
  segments are not in its laws' derivatives (``mill-prbs`` holds, then steps 10 codes in a
  sample); the same motion saved and replayed as a table is judged by its steps. A test that
  must go past the limits says so (``--allow-beyond-limits``); the run then records what it
  broke.
- **While a closed loop runs** (`CommandLimiter`): each tick's codes, as the controller
  computed them, are held within the range and to a slew rate of `CLOSED_LOOP_SLEW_FACTOR` ×
  ``max_velocity`` per tick. Limiting is counted; limiting that persists (`PERSISTENT_TICKS`
  ticks in a row on one axis) is no transient the loop rides through but a loop that wants
  what the rig must not do, and stops the run safely (`EnvelopeStop`).

Pure: no I/O; the runner logs and stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.motion.feasibility import feasibility
from bench.motion.motion import SampledMotion, SegmentSpan
from drivers.errors import BadValue, BenchError
from drivers.profile import RigProfile

MIN_TABLE_ROWS = 3
"""A command table shorter than this is no motion: one row has no velocity, two no
acceleration, and the runner's cycle checks need three samples (`bench.validation`)."""
DIFFERENCE_SPAN_S = 0.05
"""Time over which a table's acceleration is taken from its codes, s. Codes are whole
numbers, so each one-code step of a slow ramp is a jump of velocity of one code per interval:
over one interval of the robot's 10 ms that alone is 10⁴ codes/s², 6 × its vertical axis's
limit. Over 50 ms the quantisation is 40 times smaller (below 0.15 of every shipped limit)
while a step or a burst of a few samples still counts in full."""
CLOSED_LOOP_SLEW_FACTOR = 20.0
"""A closed loop's slew limit, in multiples of the profile's ``max_velocity`` (a motion's
limit). A controller's command leads the response it wants (it pre-compensates the plant's
lag), so it moves faster than any motion the rig could follow: the shipped loops' designs ask
for up to 9.8 × ``max_velocity`` in one tick (selftune on the mill at 5 ms; MRACS on the demo
rig 7.1 × at 5 ms, 2.4 × at 15 ms). Twice the most a sound design asked for still turns a
runaway's full-scale jump into a ramp of a tenth of the range per tick (the mill: 82 of 818 codes)."""
PERSISTENT_TICKS = 50
"""Consecutive limited ticks on one axis that stop a closed-loop run (0.25 s on the mill,
0.5 s on the robot, 0.75 s at MRACS's 15 ms): longer than any transient of the shipped
loops' designs (a reference step's first ticks), far shorter than a run."""


def check_motion(sampled: SampledMotion, profile: RigProfile, what: str = "motion") -> list[BadValue]:
    """What a sampled motion breaks of the profile's envelope, each naming axis, row and figure.

    Raises:
        BadValue: a motion of fewer than `MIN_TABLE_ROWS` samples, or axes the profile lacks.
    """
    _check_rows(len(sampled.codes), what)
    verdict = feasibility(sampled, profile)
    out = []
    for peaks in verdict.peaks:
        span = next(s for s in sampled.segments if s.name == peaks.segment)
        for kind, got, limit in peaks.violations:
            row = _peak_row(sampled, span, sampled.axes.index(peaks.axis), kind, limit)
            figure = int(got) if kind == "code" else float(f"{got:.6g}")
            out.append(BadValue(f"{what} axis {peaks.axis} row {row} (segment '{peaks.segment}') {kind}", figure,
                                f"{limit} (rig {profile.name}; --allow-beyond-limits runs it anyway)"))
    return out


def _peak_row(sampled: SampledMotion, span: SegmentSpan, j: int, kind: str, limit: str) -> int:
    """The first row of ``span`` where axis ``j`` reaches the peak a violation of ``kind`` names."""
    sl = slice(span.start, span.stop)
    if kind == "velocity":
        values = np.abs(sampled.velocity[sl, j])
    elif kind == "acceleration":
        values = np.abs(sampled.acceleration[sl, j])
    else:
        values = -sampled.codes[sl, j] if "min_code" in limit else sampled.codes[sl, j]
    return span.start + int(np.argmax(values))


def table_as_motion(table: np.ndarray, interval_s: float, axes: tuple[str, ...]) -> SampledMotion:
    """A command table of codes as a one-segment motion, its derivatives by differences (codes/s, codes/s²).

    Codes are whole numbers, so a ramp at exactly a velocity of v codes per interval steps by
    up to one code more (⌈v⌉): the velocity of a row is its step from the row before less
    that one code. Acceleration is the change of the velocity over `DIFFERENCE_SPAN_S` (at
    least one interval), where the rounding is small beside every shipped limit, while a
    step between two rows counts in full as velocity.
    """
    codes = np.asarray(table, dtype=np.int64)
    position = codes.astype(float)
    step = np.zeros_like(position)
    step[1:] = np.diff(position, axis=0)
    velocity = np.sign(step) * np.maximum(np.abs(step) - 1.0, 0.0) / interval_s
    k = max(1, round(DIFFERENCE_SPAN_S / interval_s))
    span_velocity = np.zeros_like(position)
    span_velocity[k:] = (position[k:] - position[:-k]) / (k * interval_s)
    acceleration = np.zeros_like(position)
    acceleration[k:] = (span_velocity[k:] - span_velocity[:-k]) / (k * interval_s)
    n = len(codes)
    return SampledMotion(codes=codes, interval_s=interval_s, t=np.arange(n) * interval_s,
                         segments=(SegmentSpan("table", 0, n, tuned=False, kind="table"),), axes=axes,
                         position=position, velocity=velocity, acceleration=acceleration)


def check_table(table: np.ndarray, profile: RigProfile, interval_s: float, what: str = "command table"
                ) -> list[BadValue]:
    """What a command table (codes, one column per profile axis) breaks of the envelope.

    Raises:
        BadValue: a table of fewer than `MIN_TABLE_ROWS` rows or the wrong number of columns.
    """
    table = np.asarray(table)
    if table.ndim != 2 or table.shape[1] != len(profile.axes):
        raise BadValue(f"{what} shape", table.shape, f"(rows, {len(profile.axes)}): one column per axis of "
                                                      f"rig {profile.name}")
    _check_rows(len(table), what)
    names = tuple(dac.name for dac, _ in profile.axes)
    return check_motion(table_as_motion(table, interval_s, names), profile, what)


def enforce(broken: list[BadValue], allow_beyond_limits: bool) -> list[str]:
    """Raise the first broken limit, unless the run is allowed past them; returns them as text for the record.

    Raises:
        BadValue: the first of ``broken``, when not ``allow_beyond_limits``.
    """
    if broken and not allow_beyond_limits:
        raise broken[0]
    return [str(b) for b in broken]


def _check_rows(rows: int, what: str) -> None:
    if rows < MIN_TABLE_ROWS:
        raise BadValue(f"{what} rows", rows, f"at least {MIN_TABLE_ROWS} (one row is no motion; a truncated "
                                             "table file plays as far as it goes)")


class EnvelopeStop(BenchError):
    """A closed loop kept asking for codes beyond the envelope: the run stops safely."""


@dataclass
class CommandLimiter:
    """Range and slew limiter for closed-loop codes, one axis per column (pure; counts what it does).

    Args:
        low, high: code range per axis (the profile's ``min_code``, ``max_code``).
        slew: largest change per tick per axis, codes (``inf``: none).
        persistent_ticks: consecutive limited ticks on one axis that raise `EnvelopeStop`.
        names: axis names, for messages.
    """

    low: list[int]
    high: list[int]
    slew: list[float]
    names: list[str]
    persistent_ticks: int = PERSISTENT_TICKS
    previous: list[float] | None = None
    """The codes in force (the last tick's, or the row held before the loop starts)."""
    limited_ticks: list[int] = field(default_factory=list)
    """Per axis, ticks whose code was changed, since the run began."""
    _run: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.limited_ticks = [0] * len(self.low)
        self._run = [0] * len(self.low)

    @classmethod
    def for_profile(cls, profile: RigProfile, interval_s: float, persistent_ticks: int = PERSISTENT_TICKS
                    ) -> CommandLimiter:
        """The profile's range per axis; `CLOSED_LOOP_SLEW_FACTOR` × its ``max_velocity`` as codes per tick of ``interval_s``.
        """
        slew = [CLOSED_LOOP_SLEW_FACTOR * dac.max_velocity / abs(dac.cal.slope) * interval_s if dac.max_velocity
                else math.inf
                for dac, _ in profile.axes]
        return cls([dac.min_code for dac, _ in profile.axes], [dac.max_code for dac, _ in profile.axes], slew,
                   [dac.name for dac, _ in profile.axes], persistent_ticks)

    def hold(self, codes: np.ndarray | list[int]) -> None:
        """The codes in force before the next tick (the row held since the last cycle)."""
        self.previous = [float(c) for c in codes]

    def limit(self, codes: list) -> list:
        """``codes`` held within the range and within ``slew`` of the codes in force.

        Anything not a finite number passes unchanged, for the runner's own check to refuse.
        Limited codes are whole numbers (toward the codes in force).

        Raises:
            EnvelopeStop: an axis was limited for ``persistent_ticks`` ticks in a row.
        """
        codes = np.ravel(codes).tolist() if not isinstance(codes, (list, tuple)) else list(codes)
        if len(codes) != len(self.low):
            return codes
        previous = self.previous
        out = []
        for j, code in enumerate(codes):
            if not isinstance(code, (int, float)) or not math.isfinite(code):
                out.append(code)
                continue
            lo, hi = self.low[j], self.high[j]
            if previous is not None and math.isfinite(self.slew[j]):
                lo = max(lo, math.ceil(previous[j] - self.slew[j]))
                hi = min(hi, math.floor(previous[j] + self.slew[j]))
                lo, hi = min(lo, hi), max(lo, hi)  # a code in force outside the range: the range wins below
            held = min(max(code, lo), hi)
            held = min(max(held, self.low[j]), self.high[j])
            if held != code:
                self.limited_ticks[j] += 1
                self._run[j] += 1
                if self._run[j] >= self.persistent_ticks:
                    raise EnvelopeStop(f"axis {self.names[j]} limited for {self._run[j]} ticks in a row (the loop "
                                       f"asked for {code:g}, the envelope allows {lo}..{hi}): safe stop")
                held = int(held)
            else:
                self._run[j] = 0
            out.append(held)
        self.previous = [float(c) if isinstance(c, (int, float)) else p
                         for c, p in zip(out, previous or out)]
        return out

    @property
    def total(self) -> int:
        """Limited ticks over all axes."""
        return sum(self.limited_ticks)
