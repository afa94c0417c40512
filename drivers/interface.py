"""One connected DAQ node over a python-can bus: the Python face of SPEC §3.2.

The bench reads the bus in the caller's thread (no reader thread): a tick costs one frame
out and one per scan block back, and nothing waits on a second thread. Every frame is
dispatched by ID; frames of other nodes and the bench's own echoes are ignored, malformed
ones are counted and dropped, never raised from the dispatcher.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import can
import numpy as np

from drivers import frames
from drivers.errors import BadValue, BenchError, FrameLost, LinkTimeout, MuxSlip, RigFault
from drivers.face import Identity, InterfaceBase, check_clock
from drivers.frames import ClockMode, FaultFlag, NodeIds, NodeState, Opcode, Status
from drivers.profile import CODE_MAX, CODE_MIN, DAC_CHANNELS, RigProfile
from drivers.scan import Scan

# A node is lost when its heartbeat (10 Hz) is older than this, s: four missed beats. With
# one `_SUPERVISE_S` poll on top, a node that dies just after a beat is found inside SPEC
# §3.4's 0.5 s (at 0.5 s itself it was found 501-505 ms after a SIGKILL).
HEARTBEAT_DEAD_S = 0.45
_SUPERVISE_S = 0.02  # how long a wait on a silent bus goes before the heartbeat's age is looked at, s
_RECENT_TICKS = 64


@dataclass(frozen=True)
class Heartbeat:
    """The newest heartbeat of the node."""

    state: NodeState
    fault_flags: int
    tick: int
    overruns: int
    errors: int
    received: float


@dataclass(frozen=True)
class StreamResult:
    """The outcome of `CanInterface.stream`: one entry per table row, ``None`` where it failed.

    ``before`` is the scan taken as the first row was latched, in realtime (it still answers
    the command in force before the table); None in lockstep, where it is the newest scan
    the bench already had.
    """

    scans: list[Scan | None]
    faults: list[BenchError]
    before: Scan | None = None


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


class _Device:
    def __init__(self, iface: "CanInterface") -> None:
        self._iface = iface


class System(_Device):
    """Address 0: identify, reset, status, watchdog, safe state."""

    def identify(self) -> Identity:
        """Ask the node who it is."""
        s = self._iface.command(Opcode.IDENTIFY)
        return Identity(s["ProtoVersion"], s["NodeId"], s["DacCount"], s["ProfileCrc"])

    def reset(self) -> None:
        """Clear a fault, stop the clock, DACs to safe codes."""
        self._iface.command(Opcode.RESET)
        self._iface._tick = None

    def status(self) -> tuple[NodeState, int]:
        """(state, tick) of the node."""
        s = self._iface.command(Opcode.STATUS)
        return NodeState(s["NodeState"]), s["NodeTick"]

    def watchdog(self, ticks: int) -> None:
        """In realtime mode, DACs go safe after ``ticks`` ticks without a DAC frame (0 = off)."""
        if not 0 <= ticks <= 0xFFFF:
            raise BadValue("watchdog ticks", ticks, "0..65535")
        self._iface.command(Opcode.WATCHDOG, WatchdogTicks=int(ticks))

    def safe(self) -> None:
        """Every DAC to its safe code now."""
        self._iface.command(Opcode.DAC_SAFE)


class Dac(_Device):
    """Address 1: four 12-bit outputs latched on the next tick."""

    def write(self, codes: Sequence[int]) -> Scan:
        """Latch ``codes`` on the next tick; returns that tick's scan (same as ``exchange``)."""
        return self._iface.exchange(codes)

    def read(self) -> tuple[int, int, int, int]:
        """The codes the node is outputting now."""
        s = self._iface.command(Opcode.DAC_READ)
        return s["Dac0"], s["Dac1"], s["Dac2"], s["Dac3"]


class Mux(_Device):
    """Address 2: the scan list of the ADC multiplexer. The driver always puts REF in slot 0."""

    def configure(self, channels: Iterable[int | str]) -> list[int]:
        """Scan ``channels`` (MUX inputs or profile names) after REF; returns the slot list."""
        slots = self._iface._scan_list(channels)
        self._iface._set_slots(slots)
        return slots


class Clock(_Device):
    """Address 3: sample interval, mode, start/stop."""

    def configure(self, interval_s: float, mode: str = "lockstep") -> None:
        """Set the interval (100 µs .. 1 s, 1 µs resolution) and ``"lockstep"`` or ``"realtime"``."""
        us, clock_mode = check_clock(interval_s, mode)
        self._iface.command(Opcode.CLOCK_CFG, ClockMode=int(clock_mode), IntervalUs=us)
        self._iface.interval_s, self._iface.mode = us / 1e6, clock_mode

    def start(self) -> Scan:
        """Start ticking; returns the scan of tick 0."""
        iface = self._iface
        iface._tick = None
        iface._expect = 0
        iface._sent_tick = iface._resync_sent_at = -1
        iface._ready.clear()
        iface._faults.clear()
        iface.command(Opcode.CLOCK_START)
        scan = iface._await_scan(0)
        iface._tick = 0
        return scan

    def stop(self) -> None:
        """Stop ticking."""
        self._iface.command(Opcode.CLOCK_STOP)
        self._iface._tick = None


class CanInterface(InterfaceBase):
    """A DAQ node reached over a python-can bus.

    Args:
        bus: an open python-can bus (the interface owns it and shuts it down on close).
        profile: the rig profile of the node (channel names, calibrations, REF).
        node: node id 1..15.
        timeout_s: how long to wait for an answer before the link counts as silent, s.
        url: the transport URL, for messages and logs.
    """

    def __init__(self, bus: can.BusABC, profile: RigProfile, node: int = 1, timeout_s: float = HEARTBEAT_DEAD_S,
                 url: str = "") -> None:
        super().__init__(profile, url)
        self.bus, self.ids = bus, NodeIds(node)
        self._adc_base = self.ids.adc_base  # looked up on every frame
        self.timeout_s = timeout_s
        self.system, self.dac, self.mux, self.clock = System(self), Dac(self), Mux(self), Clock(self)
        self.heartbeat: Heartbeat | None = None
        self._opened = time.perf_counter()
        self._expect = 0  # tick of the next scan to assemble
        self._blocks: list[tuple[int, ...] | None] = [None]
        self._ready: dict[int, Scan] = {}
        self._frame_stamp = 0.0  # the bus timestamp of the last ADC frame dispatched (Scan.stamp)
        self._faults: deque[BenchError] = deque()
        self._recent: deque[int] = deque(maxlen=_RECENT_TICKS)
        self._responses: deque[dict] = deque()
        self._last_codes = tuple(int(c) for c in profile.safe_codes)
        self._sent_tick = -1  # newest tick a DAC frame was sent for
        self._resync_sent_at = -1  # scans up to this tick were converted before the last resync
        self._last_late = -1  # tick of the newest late scan counted in ``late_scans``

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Shut the bus down (idempotent)."""
        self.bus.shutdown()

    def heartbeat_age(self) -> float:
        """Seconds since the last heartbeat (since opening when none came yet)."""
        last = self.heartbeat.received if self.heartbeat else self._opened
        return time.perf_counter() - last

    def exchange(self, codes: Sequence[int]) -> Scan:
        """Latch ``codes`` for the next tick and return the scan that answers it.

        In lockstep the DAC frame for tick k triggers the tick and the answer is scan k+1. In
        realtime the frame is addressed to the tick after the newest scan.

        Raises:
            MuxSlip: slot 0 did not read REF (the MUX was resynchronised).
            FrameLost: the answering scan was lost (the tick sequence was re-established).
            LinkTimeout, RigFault: the node is silent or lost.
        """
        self._check_running()
        tick = self._tick
        target = tick + self._lead
        self._send_dac(target, check_codes(codes))
        sent = time.time()  # python-can's clock: the frames' timestamps
        self._tick = tick + 1
        scan = self._await_scan(tick + 1, resend=lambda: self._send_dac(target, self._last_codes))
        # In realtime that scan is of the target tick itself: the node took the tick (and the
        # code it held) as it sent it. On the bus before our frame, the command was late.
        if target == tick + 1 and 0.0 < scan.stamp < sent:
            self.counters.late_commands += 1
        return scan

    def answer_tick(self, *, streamed: bool) -> int:
        """The tick whose scan answers the next command: row 0 of a `stream` if ``streamed``, else an `exchange`.

        Row i of either is answered ``i`` ticks later. An `exchange` waits for the scan after
        the newest; a stream's row 0 goes to the tick after the newest in realtime, so it is
        first seen in the scan after that one.
        """
        self._check_running()
        return self._tick + 1 + (self._lead if streamed else 0)

    def stream(self, table: np.ndarray | Sequence[Sequence[int]], window: int = 8,
               abort: Callable[[], bool] | None = None) -> StreamResult:
        """Play an open-loop ``table`` (rows of codes) with up to ``window`` DAC frames in flight.

        Row i is addressed to tick ``newest + lead + i`` and its entry is the scan it is the
        first to shape, ``newest + lead + i + 1``: in realtime (lead 1) that is one tick later
        than in lockstep, and the scan between (``before``) still answers the command in force.

        A failure on one tick (slip, loss) does not stop the stream: its entry is ``None``
        and the error is listed in ``faults``. When ``abort()`` turns true no further frame
        is sent; the frames in flight are answered and the rest of the entries stay ``None``.
        """
        self._check_running()
        rows = check_table(table)
        if window < 1:
            raise BadValue("stream window", window, "at least 1")
        lead = self._lead
        first = self._tick + lead  # the tick row 0 is addressed to
        out: list[Scan | None] = [None] * len(rows)
        faults: list[BenchError] = []
        before: Scan | None = None
        sent = 0
        for done in range(len(rows)):
            if abort is not None and sent == done and abort():
                break
            while sent < len(rows) and sent - done < window and not (abort is not None and abort()):
                self._send_dac(first + sent, rows[sent])
                sent += 1
            if done == 0 and lead:
                before = self._stream_scan(first, faults)
            out[done] = self._stream_scan(first + done + 1, faults,
                                          resend=lambda i=done: self._send_dac(first + i, rows[i]))
            self._tick = first + done + 1
        return StreamResult(out, faults, before)

    def _stream_scan(self, tick: int, faults: list[BenchError], resend=None) -> Scan | None:
        """The scan of ``tick``, or None with its slip or loss added to ``faults``."""
        try:
            return self._await_scan(tick, resend)
        except (MuxSlip, FrameLost) as exc:
            faults.append(exc)
            return None

    def catch_up(self) -> Scan | None:
        """Start afresh after a pause in which a realtime clock ticked on (between cycles).

        The node ticks on regardless; without this the next frames would be addressed to ticks
        it has already taken (overruns) and be answered by scans that predate them. The scans
        of the pause are dropped and the next one is waited for (about an interval at most):
        the newest of the pause may be almost an interval old, and a command answering it would
        race the node's next tick. Returns the fresh scan, now the one the next command answers;
        the newest of the pause if a fault came instead (left queued: the cycle meets it and is
        repeated); None when there is none, and always in lockstep, where the node waits.
        """
        self._check_running()
        if self.mode == ClockMode.LOCKSTEP:
            return None
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self._dispatch(msg)
        newest = max([self._tick, *self._ready])
        fresh = newest + 1
        self._wait_scan(fresh, time.perf_counter() + 2 * self.interval_s + _SUPERVISE_S)
        start = fresh if fresh in self._ready else newest
        scan = self._ready.pop(start, None)
        for stale in [t for t in self._ready if t < start]:
            del self._ready[stale]
        self._tick = start
        return scan

    @property
    def _lead(self) -> int:
        """Ticks between the newest scan and the tick a new DAC frame is addressed to.

        In lockstep the frame for tick k is the trigger that produces scan k+1. In realtime
        the node has already taken tick k when its scan arrives, so the frame goes to k+1.
        """
        return 0 if self.mode == ClockMode.LOCKSTEP else 1

    def poll(self, duration_s: float = 0.0) -> None:
        """Read what has arrived (heartbeats, stray frames) for up to ``duration_s`` seconds."""
        self._pump(time.perf_counter() + duration_s)

    def command(self, opcode: Opcode, **args: int) -> dict:
        """Send a command and return the signals of its response.

        Raises:
            RigFault: the node answered with an error status.
            LinkTimeout: no answer within ``timeout_s``.
        """
        self._send(*frames.encode("Command", {"Opcode": int(opcode), **args}, self.ids.node))
        deadline = time.perf_counter() + self.timeout_s
        while True:
            while self._responses:
                resp = self._responses.popleft()
                if resp["RespOpcode"] != opcode:
                    continue  # a late answer to an earlier command
                if resp["Status"] != Status.OK:
                    raise RigFault(f"node refused {opcode.name}: {Status(resp['Status']).name}", resp["Status"])
                return resp
            if not self._pump(deadline, until=lambda: bool(self._responses)):
                self.counters.timeouts += 1
                self._check_alive()
                raise LinkTimeout(f"answer to {opcode.name}", self.timeout_s)

    # --- internals ------------------------------------------------------------------------
    def _check_alive(self) -> None:
        age = self.heartbeat_age()
        if age > HEARTBEAT_DEAD_S:
            if self.counters.frames_rx == 0:  # not one frame of it: nothing serves this node here
                raise RigFault(f"no node {self.ids.node} answers: not one frame in {age:.2f} s "
                               "(is a rig serving on this transport?)")
            raise RigFault(f"node {self.ids.node} lost: no heartbeat for {age:.2f} s")
        if self.heartbeat and self.heartbeat.state == NodeState.FAULT:
            flags = FaultFlag(self.heartbeat.fault_flags)
            raise RigFault(f"node {self.ids.node} is in FAULT (flags {flags.name or '0'}"
                           + ("; its plant diverged" if FaultFlag.PLANT in flags else "") + ")")

    def _set_slots(self, slots: list[int]) -> None:
        for args in _mux_cfg_args(slots):
            self.command(Opcode.MUX_CFG, **args)
        self._use_slots(slots)
        self._blocks = [None] * -(-len(slots) // frames.SLOTS_PER_BLOCK)

    def _send(self, frame_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise LinkTimeout(f"bus accepting frame {frame_id:#x} ({exc})", self.timeout_s) from exc
        self.counters.frames_tx += 1

    def _send_dac(self, tick: int, codes: tuple[int, int, int, int]) -> None:
        self._last_codes = codes
        self._sent_tick = max(self._sent_tick, tick)
        self._send(self.ids.dac, frames.pack_codes(tick, codes))

    def _await_scan(self, tick: int, resend=None) -> Scan:
        """Wait for the scan of ``tick``; in lockstep, find out what went missing on silence."""
        for _ in range(3):
            deadline = time.perf_counter() + self.timeout_s
            # A dead node is a silent bus with a heartbeat older than HEARTBEAT_DEAD_S: stop
            # waiting then, not only when the scan's own timeout runs out, so it is found within
            # 0.5 s (SPEC §3.4). Only on silence: heartbeats queued while nobody read the bus (a
            # paused run) are dispatched first and refresh the age.
            self._wait_scan(tick, deadline)
            if self._faults:
                self._ready.pop(tick, None)
                raise self._faults.popleft()
            if tick in self._ready:
                return self._ready.pop(tick)
            self.counters.timeouts += 1
            self._check_alive()
            if self.mode != ClockMode.LOCKSTEP:
                raise LinkTimeout(f"scan of tick {tick}", self.timeout_s)
            _, node_tick = self.system.status()
            if tick in self._ready:  # it was only slow
                return self._ready.pop(tick)
            if node_tick >= tick:  # the node ticked: the scan went missing on the way back
                self.counters.lost += 1
                self._expect = max(self._expect, node_tick + 1)
                raise FrameLost("lost", tick, None, "the node ticked but its scan never arrived")
            if resend is not None:  # the trigger went missing on the way out
                self.counters.resent += 1
                resend()
        raise LinkTimeout(f"scan of tick {tick}", self.timeout_s * 3)

    def _wait_scan(self, tick: int, deadline: float) -> None:
        """Dispatch frames until the scan of ``tick`` is ready, a fault is queued, the deadline
        passes, or the bus stays silent for ``_SUPERVISE_S`` with the heartbeat too old.

        `_pump` with its two conditions written inline: this loop runs for every frame of every
        tick, where two closures and their calls were a measurable part of a pipelined tick.
        """
        ready, faults, recv, dispatch = self._ready, self._faults, self.bus.recv, self._dispatch
        while tick not in ready and not faults:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return
            msg = recv(timeout=min(remaining, _SUPERVISE_S))
            if msg is not None:
                dispatch(msg)
            elif self.heartbeat_age() > HEARTBEAT_DEAD_S:
                return

    def _pump(self, deadline: float, until=None) -> bool:
        """Dispatch frames until ``until()`` holds (True) or the deadline passes (False)."""
        while True:
            if until is not None and until():
                return True
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return until is None
            msg = self.bus.recv(timeout=remaining)
            if msg is not None:
                self._dispatch(msg)

    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.counters.error_frames += 1
            return
        fid = msg.arbitration_id
        ids = self.ids
        try:
            if fid & 0x7F8 == self._adc_base:
                self.counters.frames_rx += 1
                self._frame_stamp = msg.timestamp
                self._on_block(fid & 0x7, msg.data)
            elif fid == ids.heartbeat:
                self.counters.frames_rx += 1
                _, s = frames.decode(fid, msg.data, ids.node)
                self.heartbeat = Heartbeat(NodeState(s["State"]), s["FaultFlags"], s["Tick"], s["Overruns"],
                                           s["Errors"], time.perf_counter())
            elif fid == ids.response:
                self.counters.frames_rx += 1
                self._responses.append(frames.decode(fid, msg.data, ids.node)[1])
        except (BadValue, ValueError, KeyError, IndexError):
            self.counters.bad_frames += 1

    def _on_block(self, block: int, data: bytes) -> None:
        low, codes = frames.unpack_codes(data)
        tick = frames.unwrap_tick(low, self._expect)
        if block >= len(self._blocks):
            raise ValueError("block beyond the scan list")
        if tick < self._expect:
            if tick in self._recent:
                self.counters.duplicate += 1
            else:
                self.counters.out_of_order += 1
                if tick != self._last_late:
                    self._last_late = tick
                    self.counters.late_scans += 1
            return
        if tick > self._expect:
            # The scan being assembled (and any between) will never complete.
            lost = tick - self._expect
            self.counters.lost += lost
            self._faults.append(FrameLost("lost", self._expect, tick, f"{lost} scan(s) missing"))
            self._blocks = [None] * len(self._blocks)
            self._expect = tick
        blocks = self._blocks
        if blocks[block] is not None:
            self.counters.duplicate += 1
            return
        blocks[block] = codes
        if None in blocks:
            return
        raw = (codes if len(blocks) == 1 else sum(blocks, ()))[:len(self._slots)]
        self._blocks = [None] * len(blocks)
        self._recent.append(tick)
        self._expect = tick + 1
        self._deliver(tick, raw)

    def _deliver(self, tick: int, raw: tuple[int, ...]) -> None:
        try:
            self._ready[tick] = self._scan(tick, raw, self._frame_stamp)
            if raw[0] != self.profile.ref_code:
                self.counters.ratiometric += 1
        except MuxSlip as slip:
            self._faults.append(slip)
            self._resync_mux(tick)

    def _resync_mux(self, tick: int) -> None:
        """Re-send the scan list (once per slip: scans already converted slip too)."""
        if tick <= self._resync_sent_at:
            return
        self.counters.resyncs += 1
        self._resync_sent_at = self._sent_tick + 1
        for args in _mux_cfg_args(self._slots):
            self._send(*frames.encode("Command", {"Opcode": int(Opcode.MUX_CFG), **args}, self.ids.node))


def _mux_cfg_args(slots: list[int]) -> Iterable[dict[str, int]]:
    """MUX_CFG frame arguments carrying a scan list, five slots a frame."""
    for offset in range(0, len(slots), 5):
        chunk = slots[offset:offset + 5]
        chunk += [0] * (5 - len(chunk))
        yield {"MuxCount": len(slots), "MuxOffset": offset, **{f"MuxCh{i}": c for i, c in enumerate(chunk)}}
