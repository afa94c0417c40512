"""The analogue-interface face (SPEC §3.2), written once for every link that carries it.

`InterfaceBase` owns the public face — the SYSTEM, DAC, MUX and CLOCK devices, ``exchange``,
``stream``, the identity check, the scan-list bookkeeping, the REF-slot multiplexer check
with ratiometric correction — and each link implements one private ``_…_internal`` method
per operation, saying only how the command travels (python-can's ``BusABC`` is the model:
the base class owns ``recv``, a backend implements ``_recv_internal``). The CAN link
(`drivers.interface.CanInterface`) and the GPIB link (`drivers.gpib.GpibInterface`) are the
two backends; the devices never touch an interface's fields, only its methods.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from drivers.counters import LinkCounters
from drivers.errors import BadValue, BenchError, MuxSlip, RigFault
from drivers.frames import MAX_BLOCKS, SLOTS_PER_BLOCK, ClockMode, NodeState
from drivers.profile import (CODE_MAX, CODE_MIN, DAC_CHANNELS, INTERVAL_MAX_S, INTERVAL_MIN_S, MUX_CHANNELS,
                             MUX_REF, RigProfile)
from drivers.scan import Scan

MAX_SLOTS = MAX_BLOCKS * SLOTS_PER_BLOCK


@dataclass(frozen=True)
class Identity:
    """What IDENTIFY (``*IDN?``) returns."""

    protocol: int
    node: int
    dac_count: int
    profile_crc: int


@dataclass(frozen=True)
class Heartbeat:
    """The newest heartbeat of the node (``received``: ``time.perf_counter()`` on arrival, s)."""

    state: NodeState
    fault_flags: int
    tick: int
    overruns: int
    errors: int
    received: float


@dataclass(frozen=True)
class StreamResult:
    """The outcome of `InterfaceBase.stream`: one entry per table row, ``None`` where it failed.

    ``before`` is the scan taken as the first row was latched, in realtime (it still answers
    the command in force before the table); None in lockstep, where it is the newest scan
    the bench already had.
    """

    scans: list[Scan | None]
    faults: list[BenchError]
    before: Scan | None = None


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


def check_codes(codes: Sequence[int], what: str = "dac codes") -> tuple[int, int, int, int]:
    """Four integer codes in 0..4095 (fewer are padded with mid-scale)."""
    if len(codes) > DAC_CHANNELS:
        raise BadValue(what, list(codes), f"at most {DAC_CHANNELS} codes")
    out = []
    for i, c in enumerate(codes):
        if type(c) is int and CODE_MIN <= c <= CODE_MAX:  # the common case, checked first (every tick)
            out.append(c)
            continue
        if (isinstance(c, bool) or not isinstance(c, (int, float, np.integer, np.floating))
                or not float(c).is_integer() or not CODE_MIN <= c <= CODE_MAX):
            raise BadValue(f"{what}[{i}]", c, f"an integer code {CODE_MIN}..{CODE_MAX}")
        out.append(int(c))
    out += [2048] * (DAC_CHANNELS - len(out))
    return tuple(out)  # type: ignore[return-value]


def check_table(table: np.ndarray | Sequence[Sequence[int]]) -> list[tuple[int, int, int, int]]:
    """Rows of four integer codes in 0..4095 (narrower tables padded with mid-scale)."""
    arr = np.asarray(table)
    if arr.ndim != 2 or not 1 <= arr.shape[1] <= DAC_CHANNELS:
        raise BadValue("table shape", arr.shape, f"(n_ticks, 1..{DAC_CHANNELS}) codes")
    if arr.dtype.kind not in "iuf":
        raise BadValue("table", str(arr.dtype), "numeric codes")
    bad = (arr != np.round(arr)) | (arr < CODE_MIN) | (arr > CODE_MAX)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise BadValue(f"table row {i} code {j}", arr[i, j].item(), f"an integer code {CODE_MIN}..{CODE_MAX}")
    padded = np.full((len(arr), DAC_CHANNELS), 2048, dtype=np.int64)
    padded[:, :arr.shape[1]] = arr
    return [tuple(row) for row in padded.tolist()]


def _check_window(window: int) -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise BadValue("stream window", window, "a whole number of frames, at least 1")
    return int(window)


class _Device:
    def __init__(self, iface: "InterfaceBase") -> None:
        self._iface = iface


class System(_Device):
    """Address 0: identify, reset, status, watchdog, safe state."""

    def identify(self) -> Identity:
        """Ask the node who it is."""
        return self._iface._identify_internal()

    def reset(self) -> None:
        """Clear a fault, stop the clock, DACs to safe codes."""
        self._iface._reset()

    def status(self) -> tuple[NodeState, int]:
        """(state, tick) of the node."""
        return self._iface._status_internal()

    def watchdog(self, ticks: int) -> None:
        """In realtime mode, DACs go safe after ``ticks`` ticks without a DAC update (0 = off)."""
        if isinstance(ticks, bool) or not isinstance(ticks, (int, np.integer)) or not 0 <= ticks <= 0xFFFF:
            raise BadValue("watchdog ticks", ticks, "0..65535")
        self._iface._watchdog_internal(int(ticks))

    def safe(self) -> None:
        """Every DAC to its safe code now."""
        self._iface._safe_internal()


class Dac(_Device):
    """Address 1: four 12-bit outputs latched on the next tick."""

    def write(self, codes: Sequence[int]) -> Scan:
        """Latch ``codes`` on the next tick; returns that tick's scan (same as ``exchange``)."""
        return self._iface.exchange(codes)

    def read(self) -> tuple[int, int, int, int]:
        """The codes the node is outputting now."""
        return self._iface._dac_read_internal()


class Mux(_Device):
    """Address 2: the scan list of the ADC multiplexer. The driver always puts REF in slot 0."""

    def configure(self, channels: Iterable[int | str]) -> list[int]:
        """Scan ``channels`` (MUX inputs or profile names) after REF; returns the slot list."""
        return self._iface._configure_mux(channels)


class Clock(_Device):
    """Address 3: sample interval, mode, start/stop."""

    def configure(self, interval_s: float, mode: str = "lockstep") -> None:
        """Set the interval (100 µs .. 1 s, 1 µs resolution) and ``"lockstep"`` or ``"realtime"``."""
        self._iface._configure_clock(*check_clock(interval_s, mode))

    def start(self) -> Scan:
        """Start ticking; returns the scan of tick 0."""
        return self._iface._start_clock()

    def stop(self) -> None:
        """Stop ticking."""
        self._iface._stop_clock()


class InterfaceBase:
    """The face of one connected DAQ node; a link subclasses it and implements the ``_…_internal`` hooks.

    Args:
        profile: the rig profile of the node (channel names, calibrations, REF).
        url: the transport URL, for messages and logs.
    """

    def __init__(self, profile: RigProfile, url: str = "") -> None:
        self.profile, self.url = profile, url
        self.counters = LinkCounters()
        self.interval_s = profile.sample_interval_s
        self.mode = ClockMode.LOCKSTEP
        self.system, self.dac, self.mux, self.clock = System(self), Dac(self), Mux(self), Clock(self)
        self._tick: int | None = None  # tick of the newest delivered (or consumed) scan
        self._slots: list[int] = [MUX_REF]
        self._channels: list = []
        self._offset = np.zeros(0)
        self._slope = np.zeros(0)

    # --- the public face ----------------------------------------------------------------------
    def close(self) -> None:
        """Release the node and the link (idempotent)."""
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

    def exchange(self, codes: Sequence[int]) -> Scan:
        """Latch ``codes`` for the next tick and return the scan that answers it.

        In lockstep the command for tick k triggers the tick and the answer is scan k+1.

        Raises:
            MuxSlip: slot 0 did not read REF (the MUX was resynchronised).
            FrameLost: the answering scan was lost (the tick sequence was re-established).
            LinkTimeout, RigFault: the node is silent, lost or refused.
        """
        self._check_running()
        return self._exchange_internal(check_codes(codes))

    def stream(self, table: np.ndarray | Sequence[Sequence[int]], window: int = 8,
               abort: Callable[[], bool] | None = None,
               on_scan: Callable[[int, Scan], None] | None = None) -> StreamResult:
        """Play an open-loop ``table`` (rows of codes) with up to ``window`` ticks in flight.

        A failure on one tick (slip, loss) does not stop the stream: its entry is ``None``
        and the error is listed in ``faults``. When ``abort()`` turns true no further row is
        sent; the rows in flight are answered and the rest of the entries stay ``None``.
        ``on_scan(i, scan)`` is called as row i's scan arrives (a live view; not for a failed row).
        """
        self._check_running()
        rows = check_table(table)
        return self._stream_internal(rows, _check_window(window), abort, on_scan)

    def catch_up(self) -> Scan | None:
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

    # --- what the devices do, around the link's hooks ------------------------------------------
    def _reset(self) -> None:
        self._reset_internal()
        self._tick = None

    def _configure_mux(self, channels: Iterable[int | str]) -> list[int]:
        slots = self._scan_list(channels)
        self._mux_internal(slots)
        self._use_slots(slots)
        return slots

    def _configure_clock(self, interval_us: int, mode: ClockMode) -> None:
        self._clock_cfg_internal(interval_us, mode)
        self.interval_s, self.mode = interval_us / 1e6, mode

    def _start_clock(self) -> Scan:
        self._tick = None
        scan = self._clock_start_internal()
        self._tick = 0
        return scan

    def _stop_clock(self) -> None:
        self._clock_stop_internal()
        self._tick = None

    # --- the link's hooks: one per operation ---------------------------------------------------
    def _identify_internal(self) -> Identity:
        raise NotImplementedError

    def _reset_internal(self) -> None:
        raise NotImplementedError

    def _status_internal(self) -> tuple[NodeState, int]:
        raise NotImplementedError

    def _watchdog_internal(self, ticks: int) -> None:
        raise NotImplementedError

    def _safe_internal(self) -> None:
        raise NotImplementedError

    def _dac_read_internal(self) -> tuple[int, int, int, int]:
        raise NotImplementedError

    def _mux_internal(self, slots: list[int]) -> None:
        """Send a checked scan list (REF first) to the node."""
        raise NotImplementedError

    def _clock_cfg_internal(self, interval_us: int, mode: ClockMode) -> None:
        raise NotImplementedError

    def _clock_start_internal(self) -> Scan:
        """Start the clock; returns the scan of tick 0."""
        raise NotImplementedError

    def _clock_stop_internal(self) -> None:
        raise NotImplementedError

    def _exchange_internal(self, codes: tuple[int, int, int, int]) -> Scan:
        """`exchange` of checked codes on a running clock."""
        raise NotImplementedError

    def _stream_internal(self, rows: list[tuple[int, int, int, int]], window: int,
                         abort: Callable[[], bool] | None,
                         on_scan: Callable[[int, Scan], None] | None = None) -> StreamResult:
        """`stream` of checked rows on a running clock."""
        raise NotImplementedError

    # --- shared bookkeeping ---------------------------------------------------------------------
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
