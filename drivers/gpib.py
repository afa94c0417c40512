"""The analogue interface over IEEE-488: the GPIB backend of the face (SPEC §3.2, `drivers.face`).

`GpibInterface` implements the face's hooks — the ``system``, ``dac``, ``mux`` and ``clock``
devices, ``exchange`` and ``stream`` are `drivers.face.InterfaceBase`'s, as for CAN —
speaking the SCPI command set of ``virtual_rig.scpi_rig`` (the same set a hardware node with
a GPIB port would implement).

A tick is one program message and one response: ``DAC:CODE …;:CLOCK:STEP;:ADC:SCAN?``.
Streaming packs ``window`` ticks into one message. The REF check (MUX slip), ratiometric
correction and tick sequence are checked here, on raw codes, as `CanInterface` does for CAN.

The instrument's error queue is shared by every client of the instrument, so an error is
blamed on a command of this bench only when that command caused it: connecting drains what
others left (`GpibInterface.stale_errors`) and clears it (``*CLS``), and every control
command is sent as ``*CLS;COMMAND;:SYST:ERR?`` — one program message, which the instrument
runs whole — so the error read back is the command's own.

    >>> iface = drivers.connect("gpib:socket://127.0.0.1:1234?addr=5", profile)
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable

import numpy as np

from drivers.errors import BadValue, BenchError, FrameLost, MuxSlip, RigFault
from drivers.face import Heartbeat, Identity, InterfaceBase, StreamResult
from drivers.frames import ClockMode, NodeState
from drivers.profile import RigProfile
from drivers.scan import Scan
from drivers.transports.gpib import GpibDevice, PrologixPort, block_payload, parse_url, split_units

_ERROR = re.compile(rb'^([+-]?\d+),"(.*)"$', re.S)
_STEP = ";:CLOCK:STEP;:ADC:SCAN?"
_QUEUE_DEPTH = 32  # the most stale errors read at connect: more than any instrument's queue holds


class GpibInterface(InterfaceBase):
    """A DAQ node reached through a Prologix-style GPIB controller.

    Args:
        device: the instrument's handle on a (possibly shared) `PrologixPort`.
        profile: the rig profile of the node.
        timeout_s: how long to wait for an answer, s.
        url: the transport URL, for messages and logs.
        binary: scans as IEEE 488.2 definite-length blocks instead of CSV.
        owns_port: close the port with the interface (not when the port is shared).
    """

    def __init__(self, device: GpibDevice, profile: RigProfile, timeout_s: float = 0.5, url: str = "",
                 binary: bool = False, owns_port: bool = False) -> None:
        super().__init__(profile, url)
        self.device, self.timeout_s = device, timeout_s
        self.binary, self._owns_port = binary, owns_port
        self.heartbeat: Heartbeat | None = None
        """The newest ``SYST:STAT?`` answer (GPIB has no unsolicited heartbeat; see `poll`)."""
        self._last_answer = time.perf_counter()
        self.stale_errors: list[str] = self._drain_stale_errors()
        """Errors other clients had left in the instrument's queue at connect (``code,"message"``)."""
        self._set_format()

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Close the port if this interface owns it (idempotent)."""
        if self._owns_port:
            self.device.port.close()

    def heartbeat_age(self) -> float:
        """Seconds since the instrument last answered anything."""
        return time.perf_counter() - self._last_answer

    def poll(self, duration_s: float = 0.0) -> None:
        """Refresh `heartbeat` with one ``SYST:STAT?``.

        Args:
            duration_s: kept for the CAN face's signature; GPIB has no unsolicited traffic to wait for.
        """
        self._read_status()

    def command(self, text: str, raw: bool = False) -> str | bytes:
        """Send SCPI ``text`` as ``*CLS;TEXT;:SYST:ERR?``; returns the first answer ('' when none).

        The ``*CLS`` in the same program message empties the shared error queue first, so the
        error read back can only be ``text``'s own.

        Raises:
            BadValue: the instrument rejected a parameter (SCPI -104/-108/-109, -220..-229 but -221).
            FrameLost: the instrument lost a scan (-230).
            RigFault: any other instrument error (the code is SCPI's).
            LinkTimeout: no answer within ``timeout_s``.
        """
        units = split_units(self._ask(f"*CLS;{text};:SYST:ERR?"))
        self._raise_queued(units[-1], text)
        first = units[0] if len(units) > 1 else b""
        return first if raw else first.decode("ascii", errors="replace")

    # --- the face's hooks -------------------------------------------------------------------
    def _identify_internal(self) -> Identity:
        fields = self.command("SYST:NODE?").split(",")
        try:
            protocol, node, dacs, crc = (int(f) for f in fields)
        except ValueError:
            raise RigFault(f"unreadable SYST:NODE? answer {','.join(fields)!r}") from None
        return Identity(protocol, node, dacs, crc)

    def _reset_internal(self) -> None:
        """``*RST``: clock stopped, DACs safe, clock settings and data format back to defaults."""
        self.command("*RST")
        self.interval_s, self.mode = self.profile.sample_interval_s, ClockMode.LOCKSTEP
        self._set_format()

    def _status_internal(self) -> tuple[NodeState, int]:
        hb = self._read_status()
        return hb.state, hb.tick

    def _watchdog_internal(self, ticks: int) -> None:
        self.command(f"SYST:WATC {ticks}")

    def _safe_internal(self) -> None:
        self.command("SYST:SAFE")

    def _dac_read_internal(self) -> tuple[int, int, int, int]:
        text = self.command("DAC:CODE?")
        try:
            c0, c1, c2, c3 = (int(f) for f in text.split(","))
        except ValueError:
            raise RigFault(f"unreadable DAC:CODE? answer {text!r}") from None
        return c0, c1, c2, c3

    def _mux_internal(self, slots: list[int]) -> None:
        """The instrument always converts REF in slot 0: only the inputs after it are sent."""
        self.command("MUX:SCAN " + ",".join(map(str, slots[1:])))

    def _clock_cfg_internal(self, interval_us: int, mode: ClockMode) -> None:
        self.command(f"CLOCK:INT {interval_us / 1e6:.6f};:CLOCK:MODE {mode.name}")

    def _clock_start_internal(self) -> Scan:
        return self._deliver(self.command("CLOCK:STAR;:ADC:SCAN?", raw=True), 0)

    def _clock_stop_internal(self) -> None:
        self.command("CLOCK:STOP")

    def _exchange_internal(self, codes: tuple[int, int, int, int]) -> Scan:
        tick = self._tick + 1
        self._tick = tick
        answer = self._ask(f"DAC:CODE {codes[0]},{codes[1]},{codes[2]},{codes[3]}{_STEP}")
        try:
            return self._deliver(split_units(answer)[0], tick)
        except MuxSlip:
            self._resync()
            raise

    def _stream_internal(self, rows: list[tuple[int, int, int, int]], window: int,
                         abort: Callable[[], bool] | None,
                         on_scan: Callable[[int, Scan], None] | None = None) -> StreamResult:
        """``window`` ticks per GPIB message; when ``abort()`` turns true no further message is sent."""
        out: list[Scan | None] = [None] * len(rows)
        faults: list[BenchError] = []
        for first in range(0, len(rows), window):
            if abort is not None and abort():
                break
            chunk = rows[first:first + window]
            start = self._tick
            answer = self._ask(";:".join(f"DAC:CODE {c[0]},{c[1]},{c[2]},{c[3]}{_STEP}" for c in chunk))
            self._tick = start + len(chunk)
            units = split_units(answer)
            slipped = False
            for i in range(len(chunk)):
                try:
                    unit = units[i] if i < len(units) else b""
                    out[first + i] = self._deliver(unit, start + i + 1)
                    if on_scan is not None:
                        on_scan(first + i, out[first + i])
                except MuxSlip as exc:
                    slipped = True
                    faults.append(exc)
                except FrameLost as exc:
                    faults.append(exc)
            if slipped:  # the ticks already taken in this message slipped too: resync once
                self._resync()
        return StreamResult(out, faults)

    # --- internals ------------------------------------------------------------------------
    def _drain_stale_errors(self) -> list[str]:
        """Read out what other clients left in the error queue, then clear it and the status (``*CLS``).

        Raises:
            RigFault: an unreadable ``SYST:ERR?`` answer (this is no SCPI instrument).
            LinkTimeout: no answer within ``timeout_s``.
        """
        stale = []
        for _ in range(_QUEUE_DEPTH):
            unit = self._ask("SYST:ERR?").strip()
            match = _ERROR.match(unit)
            if match is None:
                self.counters.bad_frames += 1
                raise RigFault(f"unreadable SYST:ERR? answer {unit[:80]!r} at connect")
            if int(match.group(1)) == 0:
                break
            stale.append(unit.decode("ascii", errors="replace"))
        self.device.write("*CLS")
        return stale

    def _ask(self, message: str) -> bytes:
        self.counters.frames_tx += 1
        try:
            answer = self.device.query(message, self.timeout_s)
        except BenchError:
            self.counters.timeouts += 1
            raise
        self.counters.frames_rx += 1
        self._last_answer = time.perf_counter()
        return answer

    def _raise_queued(self, unit: bytes, sent: str) -> None:
        match = _ERROR.match(unit.strip())
        if match is None:
            self.counters.bad_frames += 1
            raise RigFault(f"unreadable SYST:ERR? answer {unit[:80]!r} after {sent[:80]!r}")
        code, message = int(match.group(1)), match.group(2).decode("ascii", errors="replace")
        if code == 0:
            return
        raise scpi_error(code, message, sent, self.device.address)

    def _set_format(self) -> None:
        self.command("FORM:DATA INT" if self.binary else "FORM:DATA ASC")

    def _resync(self) -> None:
        self.counters.resyncs += 1
        self.command("MUX:SCAN " + ",".join(map(str, self._slots[1:])))

    def _read_status(self) -> Heartbeat:
        text = self.command("SYST:STAT?")
        try:
            state, tick, flags, overruns, errors = text.split(",")
            hb = Heartbeat(NodeState[state], int(flags), int(tick), int(overruns), int(errors), time.perf_counter())
        except (ValueError, KeyError):
            self.counters.bad_frames += 1
            raise RigFault(f"unreadable SYST:STAT? answer {text!r}") from None
        self.heartbeat = hb
        return hb

    def _deliver(self, unit: bytes, tick: int) -> Scan:
        """The scan of ``tick`` from one ``ADC:SCAN?`` answer, or the typed error of its absence."""
        try:
            if self.binary:
                words = np.frombuffer(block_payload(unit), dtype="<u4")
            else:
                words = [int(w) for w in unit.split(b",")]
            got, raw = int(words[0]), tuple(int(w) for w in words[1:])
        except (ValueError, IndexError):
            self.counters.bad_frames += 1
            self._collect_errors()
            raise FrameLost("lost", tick, None, f"unreadable scan answer {unit[:80]!r}") from None
        if got != tick or len(raw) != len(self._slots):
            self.counters.lost += 1
            detail = self._collect_errors() or f"{len(raw)} slots for a {len(self._slots)}-slot scan list"
            raise FrameLost("lost", tick, got, detail)
        return self._scan(tick, raw)

    def _collect_errors(self) -> str:
        """Drain the instrument's error queue; a node fault or silence is raised, the rest returned."""
        messages = []
        for _ in range(16):
            match = _ERROR.match(self._ask("SYST:ERR?").strip())
            if match is None or int(match.group(1)) == 0:
                break
            code, text = int(match.group(1)), match.group(2).decode("ascii", errors="replace")
            if code != -230:
                raise scpi_error(code, text, "CLOCK:STEP", self.device.address)
            messages.append(f"{code},{text}")
        return "; ".join(messages)


def scpi_error(code: int, message: str, sent: str, address: int) -> BenchError:
    """The typed error for a SCPI error the instrument at ``address`` queued after ``sent``."""
    if code in (-104, -108, -109) or (-229 <= code <= -220 and code != -221):
        return BadValue(f"SCPI {sent[:60]!r} at GPIB address {address}", code, message)
    if code == -230:
        return FrameLost("lost", -1, None, message)
    return RigFault(f"instrument at GPIB address {address} refused {sent[:60]!r}: {message}", code)


def open_interface(spec: str, profile: RigProfile, *, node: int = 1, timeout_s: float = 0.5,
                   url: str = "") -> GpibInterface:
    """Open the instrument behind the part of a ``gpib:`` URL after the scheme (the transport registry's hook).

    Args:
        spec: ``SERIAL_URL[?addr=N&format=ascii|binary]`` (`drivers.transports.gpib.parse_url`).
        profile: the rig profile the instrument serves.
        node: not used: the GPIB address in ``spec`` chooses the instrument.
        timeout_s: how long to wait for an answer, s.
        url: the whole URL, for messages and logs (default ``gpib:SPEC``).
    """
    parsed = parse_url(spec)
    port = PrologixPort.open(parsed.serial_url, timeout_s=timeout_s)
    try:
        return GpibInterface(port.device(parsed.address), profile, timeout_s=timeout_s, url=url or f"gpib:{spec}",
                             binary=parsed.binary, owns_port=True)
    except BaseException:
        port.close()
        raise


def gpib_roundtrip_hz(url: str, n: int) -> float:
    """Instrument round trips per second (``*OPC?`` through the controller) at a ``gpib:`` URL.

    The GPIB counterpart of the raw python-can round-trip rate: the limit of this link. It
    opens a connection of its own, so on a pty call it while no other client holds the device.
    """
    scheme, _, spec = url.partition(":")
    if scheme != "gpib":
        raise BadValue("GPIB round-trip URL", url, "a gpib: URL, e.g. gpib:socket://127.0.0.1:1234?addr=5")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise BadValue("round trips", n, "at least 1")
    parsed = parse_url(spec)
    port = PrologixPort.open(parsed.serial_url)
    try:
        device = port.device(parsed.address)
        t0 = time.perf_counter()
        for _ in range(n):
            device.query("*OPC?", 1.0)
        return n / (time.perf_counter() - t0)
    finally:
        port.close()
