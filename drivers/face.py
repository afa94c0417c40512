"""What every interface to a DAQ node shares, whatever carries it (CAN or GPIB).

The base class owns the behaviour that does not depend on the link — the identity check, the
scan-list bookkeeping, the REF-slot multiplexer check with ratiometric correction, turning
raw slot codes into a `Scan` — so each transport only says how frames or messages travel
(python-can's ``BusABC`` is the model).
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from drivers.counters import LinkCounters
from drivers.errors import BadValue, MuxSlip, RigFault
from drivers.frames import MAX_BLOCKS, SLOTS_PER_BLOCK, ClockMode
from drivers.profile import INTERVAL_MAX_S, INTERVAL_MIN_S, MUX_CHANNELS, MUX_REF, RigProfile
from drivers.scan import Scan

MAX_SLOTS = MAX_BLOCKS * SLOTS_PER_BLOCK


@dataclass(frozen=True)
class Identity:
    """What IDENTIFY (``*IDN?``) returns."""

    protocol: int
    node: int
    dac_count: int
    profile_crc: int


def profile_crc(profile: RigProfile) -> int:
    """24-bit identity of a profile, so the bench can tell it is talking to the rig it expects."""
    return zlib.crc32(profile.name.encode()) & 0xFFFFFF


def check_clock(interval_s: float, mode: str) -> tuple[int, ClockMode]:
    """(interval in µs, mode) of a clock setting: 100 µs .. 1 s, ``"lockstep"`` or ``"realtime"``."""
    if not INTERVAL_MIN_S <= interval_s <= INTERVAL_MAX_S:
        raise BadValue("sample interval", interval_s, f"{INTERVAL_MIN_S:g}..{INTERVAL_MAX_S:g} s")
    try:
        return round(interval_s * 1e6), ClockMode[mode.upper()]
    except KeyError:
        raise BadValue("clock mode", mode, "'lockstep' or 'realtime'") from None


class InterfaceBase:
    """The transport-independent half of an interface; subclasses set ``system`` and ``close``.

    Args:
        profile: the rig profile of the node (channel names, calibrations, REF).
        url: the transport URL, for messages and logs.
    """

    system: object

    def __init__(self, profile: RigProfile, url: str = "") -> None:
        self.profile, self.url = profile, url
        self.counters = LinkCounters()
        self.interval_s = profile.sample_interval_s
        self.mode = ClockMode.LOCKSTEP
        self._tick: int | None = None  # tick of the newest delivered (or consumed) scan
        self._slots: list[int] = [MUX_REF]
        self._channels: list = []
        self._offset = np.zeros(0)
        self._slope = np.zeros(0)

    def close(self) -> None:
        """Release the link (idempotent)."""
        raise NotImplementedError

    def __enter__(self) -> "InterfaceBase":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def identify(self) -> Identity:
        """``system.identify()``, checking the node serves this interface's profile."""
        ident = self.system.identify()
        if ident.profile_crc != profile_crc(self.profile):
            raise RigFault(f"node {ident.node} serves another rig profile than {self.profile.name!r}")
        return ident

    def catch_up(self) -> "Scan | None":
        """Start afresh after a pause in which a realtime clock ticked on (between cycles).

        Returns the scan the next command answers, or None when there is nothing to skip: this
        default, for a link where each command's answer is the scan it shaped (the GPIB face
        queues no scans); `CanInterface.catch_up` drops the scans a CAN node sent meanwhile.
        """
        return None

    def answer_tick(self, *, streamed: bool) -> int:
        """The tick whose scan answers the next command: row 0 of a `stream` if ``streamed``, else an `exchange`.

        Row i of either is answered ``i`` ticks later. This default, the tick after the newest
        scan, holds for a link whose commands each trigger the tick they shape (the GPIB face).
        """
        self._check_running()
        return self._tick + 1

    @property
    def channels(self) -> list:
        """The profile ADC channels of scan slots 1.. (None for inputs the profile does not name)."""
        return list(self._channels)

    @property
    def tick(self) -> int | None:
        """Tick of the newest scan, or None while the clock is stopped."""
        return self._tick

    def _check_running(self) -> None:
        if self._tick is None:
            raise BadValue("clock", "stopped", "a started clock (clock.start()) before exchanging scans")

    def _scan_list(self, channels: Iterable[int | str]) -> list[int]:
        """REF then ``channels`` (MUX inputs or profile names), checked."""
        chosen: list[int] = []
        for ch in channels:
            mux = self.profile.adc(ch).mux if isinstance(ch, str) else ch
            if isinstance(mux, bool) or not isinstance(mux, int) or not 0 <= mux < MUX_CHANNELS:
                raise BadValue("mux channel", ch, f"a profile channel name or an input 0..{MUX_CHANNELS - 1}")
            chosen.append(mux)
        if not chosen or len(chosen) + 1 > MAX_SLOTS:
            raise BadValue("mux scan list", len(chosen), f"1..{MAX_SLOTS - 1} inputs after REF")
        return [MUX_REF] + chosen

    def _use_slots(self, slots: list[int]) -> None:
        """Remember a scan list the node has accepted, with each slot's calibration."""
        by_mux = {a.mux: a for a in self.profile.adcs}
        self._slots = slots
        self._channels = [by_mux.get(m) for m in slots[1:]]
        # Unnamed inputs read out as raw codes (offset 0, slope 1).
        self._offset = np.array([a.cal.to_value(0.0) if a else 0.0 for a in self._channels])
        self._slope = np.array([a.cal.slope if a else 1.0 for a in self._channels])

    def _scan(self, tick: int, raw: tuple[int, ...], stamp: float = 0.0) -> Scan:
        """The scan of raw slot codes, REF-checked and ratiometrically corrected (``stamp``: `Scan.stamp`).

        Raises:
            MuxSlip: slot 0 is off REF (counted; the caller resynchronises).
        """
        ref, expected = raw[0], self.profile.ref_code
        if abs(ref - expected) > self.profile.ref_tolerance:
            self.counters.mux_slips += 1
            raise MuxSlip(tick, expected, ref, self.profile.ref_tolerance)
        codes = np.array(raw[1:], dtype=np.int64)
        if ref != expected and ref > 0:
            # Ratiometric correction of reference drift (Vernon 6.4.2(i)).
            codes = np.rint(codes * (expected / ref)).astype(np.int64)
        self.counters.scans += 1
        return Scan(tick, tick * self.interval_s, raw, codes, self._offset + codes * self._slope, time.perf_counter(),
                    stamp)
