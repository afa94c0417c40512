"""Multi-axis, multi-segment motions and their sampled tables (SPEC §6.3).

A :class:`Motion` is a chain of segments common to all axes — polynomial laws and dwells —
whose boundary conditions have already been solved and cascaded (see
:mod:`bench.motion.loader`). Sampling it at an interval gives a :class:`SampledMotion`: the
12-bit code table a procedure plays, the segment spans it tunes, and the unrounded
position, velocity and acceleration the feasibility check needs (second differences of
integer codes would be dominated by quantisation: one code per 10 ms sample is 10⁴ codes/s²).

Units: ``codes`` motions are already transducer codes. ``joint`` motions (rad, m, µm …) go
through the calibration of DAC ``j`` of the profile's axis ``j``. ``world`` motions (x, y, z)
go through the robot kinematics first.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.polynomial import polynomial as P

from bench.motion.kinematics import JOINT_NAMES, world_to_joint
from bench.motion.timescale import interpolate_table, scaled_length, time_scale
from drivers.errors import BadValue
from drivers.profile import CODE_MAX, CODE_MIN, RigProfile

UNITS = ("codes", "joint", "world")
#: Engineering units a motion may be written in: (dimension, size in SI units).
UNIT_SCALE = {"m": ("length", 1.0), "mm": ("length", 1e-3), "um": ("length", 1e-6), "µm": ("length", 1e-6),
               "rad": ("angle", 1.0), "deg": ("angle", math.pi / 180)}
# Time step of the central differences that give joint velocity and acceleration of a world
# motion: small against any segment, large enough that the second difference keeps ~8 digits.
_WORLD_DIFF_S = 1e-4
_GRID_EPS = 1e-9

BYTES_PER_TABLE_VALUE = 256
"""Memory a run needs per sample and axis of its command table, bytes. Sampling peaks at
52 B (vernon-6.14 with rise=2000 s on the robot, 400 251 samples × 3 axes, tracemalloc) and
keeps 35 (position, velocity, acceleration, codes); a run then holds per sample and axis the
command, the response, two reference cycles, a learnt correction and the best command (8 B
each), and a speed-up re-times copies of them: about 110 B in all. 256 B is over twice that,
an allowance for the copies numpy makes on the way, so a table within the bound is one the
run can hold."""

MEMORY_SHARE = 0.5
"""Share of the machine's physical memory one run's tables may take: the rest is for the
interpreter, the log writer and whatever else the machine runs."""


def physical_memory_bytes() -> int:
    """This machine's physical memory, bytes (``os.sysconf``; 4 GiB where it cannot say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return 4 << 30


def max_table_samples(n_axes: int) -> int:
    """Most samples a command table of ``n_axes`` axes may have on this machine.

    `MEMORY_SHARE` of the physical memory over `BYTES_PER_TABLE_VALUE` per sample and axis
    (about 23 million samples of 3 axes on a 24 GiB machine: 64 h at 10 ms).
    """
    return int(physical_memory_bytes() * MEMORY_SHARE) // (BYTES_PER_TABLE_VALUE * max(1, n_axes))


def check_table_samples(samples: float, n_axes: int, what: str, interval_s: float | None = None) -> None:
    """Refuse a table of ``samples`` rows that this machine's memory could not hold.

    Args:
        samples: the table's length, samples (may be a float: inf and nan are refused too).
        n_axes: its columns.
        what: the name of what sets the length, for the message (``"motion vernon-6.14 duration"``).
        interval_s: the sample interval, s, when the length comes from a duration: the bound
            is then given in seconds as well.

    Raises:
        BadValue: naming ``what``, the length asked for and the bound with its reason.
    """
    limit = max_table_samples(n_axes)
    if samples <= limit:
        return
    memory = f"{MEMORY_SHARE:.0%} of this machine's {physical_memory_bytes() / 2**30:.1f} GiB at " \
             f"{BYTES_PER_TABLE_VALUE} B per sample and axis"
    if interval_s is None:
        raise BadValue(what, f"{samples:g} samples", f"at most {limit} samples ({memory})")
    raise BadValue(what, f"{samples * interval_s:g} s = {samples:g} samples at {interval_s:g} s",
                   f"at most {limit * interval_s:g} s ({limit} samples: {memory})")


@dataclass(frozen=True)
class Segment:
    """One solved segment of a motion, common to all axes.

    Attributes:
        name: unique name (``"rise"``).
        kind: ``"law"`` or ``"dwell"``.
        duration_s: length, s.
        tuned: whether learning procedures tune this segment.
        coeffs: per axis, ascending polynomial coefficients in local time (s), motion units.
        law: description of the law (``"quintic"``, ``"degree 4"``, ``"dwell"``).
    """

    name: str
    kind: str
    duration_s: float
    tuned: bool
    coeffs: tuple[np.ndarray, ...]
    law: str

    @property
    def degree(self) -> int:
        """Polynomial degree (0 for a dwell)."""
        return max(len(c) for c in self.coeffs) - 1

    def evaluate(self, tau: np.ndarray, order: int = 0) -> np.ndarray:
        """Derivative ``order`` at local times ``tau`` (s): array (len(tau), axes)."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty((tau.size, len(self.coeffs)))
        for j, c in enumerate(self.coeffs):
            out[:, j] = P.polyval(tau, P.polyder(c, order) if order else c)
        return out


@dataclass(frozen=True)
class SegmentSpan:
    """Where a segment sits in a sampled table: samples ``start`` ≤ i < ``stop``."""

    name: str
    start: int
    stop: int
    tuned: bool
    kind: str


@dataclass(frozen=True)
class SampledMotion:
    """A motion sampled at a fixed interval, in transducer codes.

    Attributes:
        codes: int64 (n_samples, n_axes), 12-bit codes, banker's-rounded.
        interval_s: sample interval, s.
        t: sample times, s (n_samples,).
        segments: spans of the segments, in order, covering every sample.
        axes: names of the code columns.
        position: the unrounded codes (float, same shape).
        velocity: codes/s, from the laws themselves.
        acceleration: codes/s², from the laws themselves.
    """

    codes: np.ndarray
    interval_s: float
    t: np.ndarray
    segments: tuple[SegmentSpan, ...]
    axes: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def segment(self, name: str) -> SegmentSpan:
        """The span of the segment called ``name``."""
        for span in self.segments:
            if span.name == name:
                return span
        raise BadValue("segment", name, f"one of {[s.name for s in self.segments]}")

    def time_scaled(self, name: str, R: float) -> "SampledMotion":
        """This table with one segment re-timed by ``R`` (App. A3), later segments shifted.

        The segment's codes are re-sampled with :func:`bench.motion.time_scale`; its unrounded
        position likewise, and its velocity and acceleration are divided by the factor the new
        sample spacing actually realises (and its square).
        """
        span = self.segment(name)
        n_old = span.stop - span.start
        n_new = scaled_length(n_old, R)
        if n_old < 2 or n_new < 2:
            raise BadValue(f"time scaling of segment '{name}'", {"samples": n_old, "R": R},
                           "≥ 2 samples before and after")
        factor = (n_new - 1) / (n_old - 1)
        sl = slice(span.start, span.stop)

        def splice(arr: np.ndarray, new: np.ndarray) -> np.ndarray:
            return np.concatenate([arr[: span.start], new, arr[span.stop:]])

        position = splice(self.position, interpolate_table(self.position[sl], n_new))
        codes = splice(self.codes, time_scale(self.codes[sl], R))
        velocity = splice(self.velocity, interpolate_table(self.velocity[sl], n_new) / factor)
        acceleration = splice(self.acceleration, interpolate_table(self.acceleration[sl], n_new) / factor**2)
        shift = n_new - n_old
        spans = tuple(
            s if s.stop <= span.start  # before the re-timed segment
            else replace(s, start=s.start + (shift if s.start > span.start else 0), stop=s.stop + shift)
            for s in self.segments
        )
        return replace(self, codes=codes, t=np.arange(codes.shape[0]) * self.interval_s, segments=spans,
                       position=position, velocity=velocity, acceleration=acceleration)


@dataclass(frozen=True)
class Motion:
    """A solved multi-axis, multi-segment motion.

    Attributes:
        name: the motion's name (file stem unless the file says otherwise).
        units: ``"codes"``, ``"joint"`` or ``"world"``.
        coordinates: the axes as written in the file (``x, y, z`` for a world motion).
        axis_units: unit of each coordinate (``"codes"``, ``"rad"``, ``"m"``, ``"um"`` …).
        segments: the solved segments in order.
        params: the parameter values the motion was built with.
        description: free text from the file.
        rig: the profile the file suggests for joint/world units, if any.
        sample_interval_s: the file's suggested sample interval, if any.
        source: the file the motion was read from (its path), or ``"<motion>"``.
    """

    name: str
    units: str
    coordinates: tuple[str, ...]
    axis_units: tuple[str, ...]
    segments: tuple[Segment, ...]
    params: Mapping[str, float | bool] = field(default_factory=dict)
    description: str = ""
    rig: str | None = None
    sample_interval_s: float | None = None
    source: str = "<motion>"

    @property
    def axes(self) -> tuple[str, ...]:
        """Names of the commanded axes, i.e. of the code columns (joints for a world motion)."""
        return JOINT_NAMES if self.units == "world" else self.coordinates

    @property
    def duration_s(self) -> float:
        """Total duration, s."""
        return float(sum(s.duration_s for s in self.segments))

    @property
    def start_times_s(self) -> np.ndarray:
        """Start time of each segment, s."""
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])[:-1]])

    def evaluate(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """Derivative ``order`` of the motion at times ``t`` (s), in the file's units: (len(t), coords)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        starts = self.start_times_s
        index = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segments) - 1)
        out = np.empty((t.size, len(self.coordinates)))
        for i, seg in enumerate(self.segments):
            mask = index == i
            if mask.any():
                out[mask] = seg.evaluate(t[mask] - starts[i], order)
        return out

    def sample(self, interval_s: float, profile: RigProfile | None = None) -> SampledMotion:
        """Sample the motion every ``interval_s`` seconds, in 12-bit codes.

        Samples sit at ``t = k·interval_s`` from 0 up to and including the motion's end, so the
        final position is commanded; sample k belongs to the segment whose time span holds it.

        Args:
            interval_s: sample interval, s; no segment may be shorter.
            profile: the rig profile that calibrates a joint or world motion (axis j ↔
                ``profile.axes[j]``); optional for a motion in codes.

        Raises:
            BadValue: a bad interval, a segment shorter than the interval, a joint/world motion
                without a profile or with a profile whose axes or units do not match, an
                unreachable world point, or a code outside 0..4095 — each naming the segment
                and axis.
        """
        if isinstance(interval_s, bool) or not isinstance(interval_s, (int, float)) or not 0 < interval_s < math.inf:
            raise BadValue("sample interval", interval_s, "a number of seconds > 0")
        to_code, per_unit = self._code_map(profile)
        samples = self.duration_s / interval_s + _GRID_EPS
        # Before anything is allocated: a duration of 1e9 s would ask for hundreds of GiB.
        check_table_samples(samples if math.isfinite(samples) else math.inf, len(self.axes),
                            f"motion {self.name} duration", interval_s)
        n = math.floor(samples) + 1
        t = np.arange(n) * interval_s
        starts = self.start_times_s
        first = [math.ceil(s / interval_s - _GRID_EPS) for s in starts] + [n]
        kin = np.empty((3, n, len(self.axes)))
        spans = []
        for i, seg in enumerate(self.segments):
            a, b = first[i], first[i + 1]
            if seg.duration_s < interval_s * (1 - _GRID_EPS):
                raise BadValue(f"segment '{seg.name}' duration", seg.duration_s,
                               f"at least one sample interval ({interval_s:g} s)")
            spans.append(SegmentSpan(seg.name, a, b, seg.tuned, seg.kind))
            kin[:, a:b] = self._joint_kinematics(seg, t[a:b] - starts[i])
        kin[0] = to_code(kin[0])
        kin[1:] *= per_unit
        codes = np.rint(kin[0]).astype(np.int64)
        self._check_codes(codes, spans, t)
        return SampledMotion(codes=codes, interval_s=float(interval_s), t=t, segments=tuple(spans), axes=self.axes,
                             position=kin[0], velocity=kin[1], acceleration=kin[2])

    def _joint_kinematics(self, seg: Segment, tau: np.ndarray) -> np.ndarray:
        """Position, velocity, acceleration (3, len(tau), axes) in joint (or code) units."""
        if self.units != "world":
            return np.stack([seg.evaluate(tau, k) for k in range(3)])
        to_m = np.array([UNIT_SCALE[u][1] for u in self.axis_units])
        h = _WORLD_DIFF_S
        try:
            q_minus, q, q_plus = (world_to_joint(seg.evaluate(tau + d) * to_m) for d in (-h, 0.0, h))
        except BadValue as exc:
            raise BadValue(f"segment '{seg.name}' {exc.what}", exc.got, exc.expected) from None
        return np.stack([q, (q_plus - q_minus) / (2 * h), (q_plus - 2 * q + q_minus) / h**2])

    def _code_map(self, profile: RigProfile | None) -> tuple[Any, np.ndarray]:
        """(joint values → unrounded codes, codes per joint unit) per axis, from the profile."""
        n_axes = len(self.axes)
        if profile is not None and len(profile.axes) != n_axes:
            raise BadValue(f"profile {profile.name} axes", len(profile.axes), f"{n_axes} for motion {self.name}")
        if self.units == "codes":
            return (lambda values: values), np.ones(n_axes)
        if profile is None:
            raise BadValue(f"motion {self.name} in {self.units} units", "no rig profile",
                           "a profile (--rig) to calibrate it")
        joint_units = ("rad", "rad", "m") if self.units == "world" else self.axis_units
        dacs = [dac for dac, _ in profile.axes]
        factors = np.array([_unit_factor(unit, dac.unit, f"axis {self.axes[j]} (dac {dac.name})")
                            for j, (dac, unit) in enumerate(zip(dacs, joint_units))])

        def to_code(values: np.ndarray) -> np.ndarray:
            return np.column_stack([dac.cal.to_code(values[:, j] * factors[j]) for j, dac in enumerate(dacs)])

        return to_code, factors / np.array([dac.cal.slope for dac in dacs])

    def _check_codes(self, codes: np.ndarray, spans: list[SegmentSpan], t: np.ndarray) -> None:
        bad = np.argwhere((codes < CODE_MIN) | (codes > CODE_MAX))
        if bad.size:
            i, j = (int(v) for v in bad[0])
            seg = next(s.name for s in spans if s.start <= i < s.stop)
            raise BadValue(f"motion {self.name} segment '{seg}' axis {self.axes[j]} at t={t[i]:.3f} s code",
                           int(codes[i, j]), f"{CODE_MIN}..{CODE_MAX}")


def _unit_factor(unit: str, target: str, where: str) -> float:
    """Factor taking a value in ``unit`` to ``target`` (an empty target accepts the unit as is)."""
    if not target or unit == target:
        return 1.0
    a, b = UNIT_SCALE.get(unit), UNIT_SCALE.get(target)
    if a is None or b is None or a[0] != b[0]:
        raise BadValue(f"{where} unit", target, f"a unit convertible from the motion's {unit!r}")
    return a[1] / b[1]
