"""The rig as a SCPI instrument: the IEEE-488 face of a `RigNode` (SPEC §3.1, §3.5).

A bridge, not a second device model: the instrument runs a real `RigNode` on a private
python-can virtual channel and drives it with the bench's own `CanInterface`, so every
behaviour (latching, lockstep and realtime clocks, faults) is the CAN node's. The bridge
passes raw ADC codes through untouched — REF is checked by the driver at the far end of the
GPIB link, exactly as it would be for hardware — so its own interface never declares a slip.

Commands (case-insensitive; short or long keyword forms; ``;`` separates units, each unit is
a full header, an optional leading ``:`` is allowed; every unit runs, errors queue up)::

    *IDN?  *RST  *CLS  *OPC?  *STB?  *TRG (= CLOCK:STEP)
    SYSTem:ERRor[:NEXT]?       oldest error: code,"message" (0,"No error" when empty)
    SYSTem:NODE?               protocol,node,dac_count,profile_crc
    SYSTem:STATus?             state,tick,fault_flags,overruns,errors
    SYSTem:WATChdog <ticks>    SYSTem:SAFE
    DAC:CODE <c0>[,c1[,c2[,c3]]]   latch codes for the next tick      DAC:CODE?  outputs now
    MUX:SCAN <in>,...          inputs scanned after REF (slot 0 is always REF)   MUX:SCAN?
    CLOCK:INTerval <s> | ?     CLOCK:MODE LOCKstep|REALtime | ?
    CLOCK:STARt  CLOCK:STOP  CLOCK:STEP (latched codes → next tick)  CLOCK:TICK?
    ADC:SCAN?                  newest scan: tick,raw0,raw1,... (raw0 = REF)
    FORMat[:DATA] ASCii|INTeger | ?   INTeger: ADC:SCAN? as a #-block of little-endian uint32
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import threading
from collections import deque
from collections.abc import Callable, Iterable

import numpy as np

import drivers
from drivers.errors import BadValue, BenchError, FrameLost, RigFault
from drivers.frames import PROTOCOL_VERSION, ClockMode, NodeState, Status
from drivers.face import check_codes
from drivers.interface import CanInterface
from drivers.profile import CODE_MAX, INTERVAL_MAX_S, INTERVAL_MIN_S, MUX_CHANNELS, MUX_REF, RigProfile
from drivers.transports.gpib import block
from virtual_rig.node import RigNode
from virtual_rig.plants import make_plant

ERROR_QUEUE_SIZE = 16
_channels = itertools.count()


class ScpiError(Exception):
    """A SCPI error for the queue: negative codes are IEEE 488.2 / SCPI standard ones."""

    def __init__(self, code: int, message: str, detail: str = "") -> None:
        text = f"{message};{detail}" if detail else message
        # The text travels inside a quoted string on one line: no quotes or control bytes.
        self.code = code
        self.text = "".join(c if " " <= c <= "~" and c != '"' else f"\\x{ord(c):02x}" for c in text)
        super().__init__(f"{code},{self.text}")


def _undefined(header: str) -> ScpiError:
    return ScpiError(-113, "Undefined header", header)


def _keyword(spec: str, word: str) -> bool:
    """SCPI keyword match: ``SYSTem`` accepts SYST and SYSTEM in any case."""
    short = spec[:len(spec) - len(spec.lstrip("ABCDEFGHIJKLMNOPQRSTUVWXYZ*"))]
    return word.upper() in (spec.upper(), short)


class ScpiRig:
    """One rig node served as a SCPI instrument.

    Args:
        profile: the rig profile the node serves.
        seed: plant noise and fault seed.
        faults: fault specs armed on the node from the start.
        node: node id of the bridged CAN node.
        timeout_s: how long the bridge waits for its node, s.
    """

    def __init__(self, profile: RigProfile, seed: int = 0, faults: Iterable[str] = (), node: int = 1,
                 timeout_s: float = 0.5) -> None:
        self.profile = profile
        self.errors: deque[tuple[int, str]] = deque()
        url = f"virtual:embedded-gpib-{os.getpid()}-{next(_channels)}"
        self.node = RigNode(drivers.open_bus(url), profile, make_plant(profile, seed), node=node, seed=seed,
                            faults=faults)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.node.serve, args=(self._stop,), daemon=True,
                                        name=f"rig-node-gpib-{profile.name}")
        self._thread.start()
        # Raw codes pass through: a tolerance wider than the code range never declares a slip here.
        transparent = dataclasses.replace(profile, ref_tolerance=CODE_MAX + 1)
        self.iface = CanInterface(drivers.open_bus(url), transparent, node=node, timeout_s=timeout_s, url=url)
        self._interval, self._mode = profile.sample_interval_s, ClockMode.LOCKSTEP
        self._latched = check_codes(profile.safe_codes.tolist())
        self._scan: tuple[int, tuple[int, ...]] | None = None
        self._slots = [MUX_REF]
        self._binary = False
        self._table = self._commands()
        self._input = bytearray()
        self._output = b""

    def close(self) -> None:
        """Stop the bridged node and release its channel."""
        self.iface.close()
        self._stop.set()
        self._thread.join(timeout=5)

    # --- the GPIB side: addressed to listen or to talk --------------------------------------
    def listen(self, data: bytes, end: bool) -> None:
        """Bytes from the controller; ``end`` (EOI or a LF terminator) completes the program message.

        A new message while a response is still unread discards it (-410, IEEE 488.2).
        """
        self._input += data
        if not end:
            return
        message, self._input = bytes(self._input), bytearray()
        if self._output:
            self.push_error(-410, "Query INTERRUPTED")
        self._output = self.execute(message)

    def talk(self, until: int | None = None) -> tuple[bytes, bool]:
        """Addressed to talk: (bytes sent, whether they end the response with EOI).

        With ``until`` the instrument stops after that byte (``++read <char>``). With nothing to
        say it queues -420 (Query UNTERMINATED) and sends nothing.
        """
        if not self._output:
            self.push_error(-420, "Query UNTERMINATED")
            return b"", False
        cut = self._output.find(bytes([until])) + 1 if until is not None else 0
        if cut <= 0:
            cut = len(self._output)
        sent, self._output = self._output[:cut], self._output[cut:]
        return sent, not self._output

    def device_clear(self) -> None:
        """Selected device clear (``++clr``): input and output buffers emptied, errors kept."""
        self._input, self._output = bytearray(), b""

    @property
    def message_available(self) -> bool:
        """A response is waiting to be read."""
        return bool(self._output)

    # --- messages ----------------------------------------------------------------------------
    def execute(self, message: bytes) -> bytes:
        """Run one program message; returns the response message ('' when nothing was asked)."""
        answers: list[bytes] = []
        for unit in message.decode("ascii", errors="replace").split(";"):
            unit = unit.strip()
            if not unit:
                continue
            header, _, rest = unit.partition(" ")
            params = [p.strip() for p in rest.split(",")] if rest.strip() else []
            try:
                answer = self._dispatch(header, params)
            except ScpiError as exc:
                self.push_error(exc.code, exc.text)
                continue
            if answer is not None:
                answers.append(answer if isinstance(answer, bytes) else answer.encode())
        return b";".join(answers) + b"\n" if answers else b""

    def push_error(self, code: int, text: str) -> None:
        """Queue an error; a full queue keeps its oldest entries and ends in -350 (SCPI)."""
        if len(self.errors) >= ERROR_QUEUE_SIZE:
            self.errors[-1] = (-350, "Queue overflow")
        else:
            self.errors.append((code, text))

    def status_byte(self, message_available: bool) -> int:
        """IEEE 488.2 status byte: bit 2 error queue not empty, bit 4 message available."""
        return (4 if self.errors else 0) | (16 if message_available else 0)

    def trigger(self) -> None:
        """Group execute trigger (``*TRG``, ``++trg``): one clock step with the latched codes."""
        try:
            self._step([])
        except ScpiError as exc:
            self.push_error(exc.code, exc.text)

    def _dispatch(self, header: str, params: list[str]) -> str | bytes | None:
        query = header.endswith("?")
        words = header.rstrip("?").lstrip(":").split(":")
        for specs, is_query, handler in self._table:
            if is_query == query and len(specs) == len(words) and all(map(_keyword, specs, words)):
                return handler(params)
        raise _undefined(header)

    def _commands(self) -> list[tuple[tuple[str, ...], bool, Callable[[list[str]], str | bytes | None]]]:
        rows = [
            ("*IDN", True, self._idn), ("*RST", False, self._rst), ("*CLS", False, self._cls),
            ("*OPC", True, lambda p: self._none(p) or "1"),
            ("*STB", True, lambda p: self._none(p) or str(self.status_byte(True))),
            ("*TRG", False, self._step),
            ("SYSTem:ERRor", True, self._next_error), ("SYSTem:ERRor:NEXT", True, self._next_error),
            ("SYSTem:NODE", True, self._node), ("SYSTem:STATus", True, self._status),
            ("SYSTem:WATChdog", False, self._watchdog), ("SYSTem:SAFE", False, self._safe),
            ("DAC:CODE", False, self._dac_code), ("DAC:CODE", True, self._dac_read),
            ("MUX:SCAN", False, self._mux_scan), ("MUX:SCAN", True, lambda p: self._none(p) or _csv(self._slots)),
            ("CLOCK:INTerval", False, self._set_interval),
            ("CLOCK:INTerval", True, lambda p: self._none(p) or f"{self._interval:.6f}"),
            ("CLOCK:MODE", False, self._set_mode), ("CLOCK:MODE", True, lambda p: self._none(p) or self._mode.name),
            ("CLOCK:STARt", False, self._start), ("CLOCK:STOP", False, self._clock_stop),
            ("CLOCK:STEP", False, self._step), ("CLOCK:TICK", True, self._tick),
            ("ADC:SCAN", True, self._adc_scan),
            ("FORMat", False, self._format), ("FORMat:DATA", False, self._format),
            ("FORMat", True, self._format_query), ("FORMat:DATA", True, self._format_query),
        ]
        return [(tuple(spec.split(":")), q, h) for spec, q, h in rows]

    # --- parameters --------------------------------------------------------------------------
    @staticmethod
    def _none(params: list[str]) -> None:
        if params:
            raise ScpiError(-108, "Parameter not allowed", ",".join(params))

    @staticmethod
    def _count(params: list[str], lo: int, hi: int, what: str) -> None:
        if len(params) < lo:
            raise ScpiError(-109, "Missing parameter", what)
        if len(params) > hi:
            raise ScpiError(-108, "Parameter not allowed", f"{what} takes at most {hi}")

    @staticmethod
    def _number(text: str, what: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ScpiError(-104, "Data type error", f"{what} {text!r} is not a number") from None
        if not np.isfinite(value):
            raise ScpiError(-104, "Data type error", f"{what} {text!r} is not finite")
        return value

    def _integer(self, text: str, what: str) -> int:
        value = self._number(text, what)
        if not value.is_integer():
            raise ScpiError(-104, "Data type error", f"{what} {text!r} is not an integer")
        return int(value)

    def _bridge(self, action: Callable[[], object]) -> object:
        """Run a node operation, turning the bridge's typed errors into SCPI errors."""
        try:
            return action()
        except BadValue as exc:
            raise ScpiError(-222, "Data out of range", str(exc)) from None
        except FrameLost as exc:
            raise ScpiError(-230, "Data corrupt or stale", str(exc)) from None
        except RigFault as exc:
            if exc.code == Status.WRONG_STATE:
                raise ScpiError(-221, "Settings conflict", str(exc)) from None
            raise ScpiError(-240, "Hardware error", str(exc)) from None
        except BenchError as exc:  # LinkTimeout: the node behind the bridge is silent
            raise ScpiError(-240, "Hardware error", str(exc)) from None

    # --- handlers ----------------------------------------------------------------------------
    def _idn(self, params: list[str]) -> str:
        self._none(params)
        model = f"VIRTUAL RIG {self.profile.name.upper()}"
        return f"HIL-BENCH,{model},NODE {self.iface.ids.node},PROTOCOL {PROTOCOL_VERSION}"

    def _rst(self, params: list[str]) -> None:
        self._none(params)
        self._bridge(self.iface.system.reset)
        self._interval, self._mode = self.profile.sample_interval_s, ClockMode.LOCKSTEP
        self._bridge(lambda: self.iface.clock.configure(self._interval, "lockstep"))
        self._latched = check_codes(self.profile.safe_codes.tolist())
        self._scan, self._binary = None, False

    def _cls(self, params: list[str]) -> None:
        self._none(params)
        self.errors.clear()

    def _next_error(self, params: list[str]) -> str:
        self._none(params)
        code, text = self.errors.popleft() if self.errors else (0, "No error")
        return f'{code},"{text}"'

    def _node(self, params: list[str]) -> str:
        self._none(params)
        ident = self._bridge(self.iface.system.identify)
        return _csv([ident.protocol, ident.node, ident.dac_count, ident.profile_crc])

    def _status(self, params: list[str]) -> str:
        self._none(params)
        state, tick = self._bridge(self.iface.system.status)
        hb = self.iface.heartbeat  # frames are read in order: fresh up to the STATUS answer
        flags, overruns, errors = (hb.fault_flags, hb.overruns, hb.errors) if hb else (0, 0, 0)
        return f"{NodeState(state).name},{tick},{flags},{overruns},{errors}"

    def _watchdog(self, params: list[str]) -> None:
        self._count(params, 1, 1, "SYSTem:WATChdog <ticks>")
        ticks = self._integer(params[0], "watchdog ticks")
        self._bridge(lambda: self.iface.system.watchdog(ticks))

    def _safe(self, params: list[str]) -> None:
        self._none(params)
        self._bridge(self.iface.system.safe)

    def _dac_code(self, params: list[str]) -> None:
        self._count(params, 1, 4, "DAC:CODE <c0>[,<c1>[,<c2>[,<c3>]]]")
        codes = [self._integer(p, f"DAC:CODE code {i}") for i, p in enumerate(params)]
        self._latched = self._bridge(lambda: check_codes(codes, "DAC:CODE codes"))

    def _dac_read(self, params: list[str]) -> str:
        self._none(params)
        return _csv(self._bridge(self.iface.dac.read))

    def _mux_scan(self, params: list[str]) -> None:
        self._count(params, 1, MUX_CHANNELS - 1, "MUX:SCAN <input>,...")
        inputs = [self._integer(p, f"MUX:SCAN input {i}") for i, p in enumerate(params)]
        for i, ch in enumerate(inputs):
            if not 0 <= ch < MUX_CHANNELS:
                raise ScpiError(-222, "Data out of range",
                                f"MUX:SCAN input {i} is {ch}, expected 0..{MUX_CHANNELS - 1}")
        self._slots = self._bridge(lambda: self.iface.mux.configure(inputs))

    def _set_interval(self, params: list[str]) -> None:
        self._count(params, 1, 1, "CLOCK:INTerval <seconds>")
        interval = self._number(params[0], "CLOCK:INTerval")
        if not INTERVAL_MIN_S <= interval <= INTERVAL_MAX_S:
            raise ScpiError(-222, "Data out of range",
                            f"CLOCK:INTerval {params[0]} s, expected {INTERVAL_MIN_S:g}..{INTERVAL_MAX_S:g}")
        self._configure(interval, self._mode)

    def _set_mode(self, params: list[str]) -> None:
        self._count(params, 1, 1, "CLOCK:MODE LOCKstep|REALtime")
        for mode, spec in ((ClockMode.LOCKSTEP, "LOCKstep"), (ClockMode.REALTIME, "REALtime")):
            if _keyword(spec, params[0]):
                self._configure(self._interval, mode)
                return
        raise ScpiError(-224, "Illegal parameter value", f"CLOCK:MODE {params[0]}, expected LOCKstep or REALtime")

    def _configure(self, interval: float, mode: ClockMode) -> None:
        if self.iface.tick is not None:
            raise ScpiError(-221, "Settings conflict", "the clock is running (CLOCK:STOP first)")
        self._bridge(lambda: self.iface.clock.configure(interval, mode.name.lower()))
        self._interval, self._mode = self.iface.interval_s, mode

    def _start(self, params: list[str]) -> None:
        self._none(params)
        scan = self._bridge(self.iface.clock.start)
        self._scan = (scan.tick, scan.raw)

    def _clock_stop(self, params: list[str]) -> None:
        self._none(params)
        self._bridge(self.iface.clock.stop)

    def _step(self, params: list[str]) -> None:
        self._none(params)
        if self.iface.tick is None:
            raise ScpiError(-221, "Settings conflict", "the clock is stopped (CLOCK:STARt first)")
        scan = self._bridge(lambda: self.iface.exchange(self._latched))
        self._scan = (scan.tick, scan.raw)

    def _tick(self, params: list[str]) -> str:
        self._none(params)
        return str(self._bridge(self.iface.system.status)[1])

    def _adc_scan(self, params: list[str]) -> str | bytes:
        self._none(params)
        if self._scan is None:
            raise ScpiError(-221, "Settings conflict", "no scan yet (CLOCK:STARt first)")
        tick, raw = self._scan
        if self._binary:
            return block(np.array([tick, *raw], dtype="<u4").tobytes())
        return _csv([tick, *raw])

    def _format(self, params: list[str]) -> None:
        self._count(params, 1, 2, "FORMat[:DATA] ASCii|INTeger")
        if _keyword("ASCii", params[0]):
            self._binary = False
        elif _keyword("INTeger", params[0]):
            self._binary = True
        else:
            raise ScpiError(-224, "Illegal parameter value", f"FORMat {params[0]}, expected ASCii or INTeger")

    def _format_query(self, params: list[str]) -> str:
        self._none(params)
        return "INT,32" if self._binary else "ASC"


def _csv(values: Iterable[object]) -> str:
    return ",".join(str(int(v)) for v in values)
