"""One connected DAQ node over a python-can bus: the CAN backend of the face (SPEC §3.2, `drivers.face`).

The bench reads the bus in the caller's thread (no reader thread): a tick costs one frame
out and one per scan block back, and nothing waits on a second thread. Every frame is
dispatched by ID; frames of other nodes and the bench's own echoes are ignored, malformed
ones are counted and dropped, never raised from the dispatcher.

Each interface carries a random session id in every command frame: the first configuring
command claims the node for it, `close` releases it, and a node owned by another bench
refuses it with `NodeInUse` (node ownership, drivers/README.md).

Node loss (SPEC §3.4). Across processes the node's 10 Hz heartbeat is the evidence: it is
lost when its newest beat is older than `CanInterface.dead_after_s`, 0.45 s on a quiet
machine, widened by the lateness of the beats actually measured (a loaded rig's beats come
late before they stop). On an in-process bus (python-can's ``virtual``: the embedded rig) in
lockstep the heartbeat proves nothing — the node's thread stalls whenever this process does,
and the bench, waking first, would find a stale beat — so there the node is asked (STATUS)
and lost only when it leaves the question unanswered.
"""

from __future__ import annotations

import secrets
import time
from collections import deque
from collections.abc import Callable, Iterable

import can
from can.interfaces.virtual import VirtualBus

from drivers import frames
from drivers.errors import BadValue, BenchError, FrameLost, LinkTimeout, MuxSlip, NodeInUse, RigFault
from drivers.face import Heartbeat, Identity, InterfaceBase, StreamResult, check_codes, check_table
from drivers.frames import CONFIGURING, OWNER_LEASE_S, REFUSED, ClockMode, FaultFlag, NodeIds, NodeState, Opcode, Status
from drivers.profile import RigProfile
from drivers.scan import Scan

__all__ = ["CanInterface", "Heartbeat", "StreamResult", "check_codes", "check_table", "HEARTBEAT_DEAD_S"]

HEARTBEAT_PERIOD_S = 0.1  # the node's heartbeat period (SPEC §3.3: 10 Hz), s
# A node is lost when its heartbeat is older than this, s: four missed beats. With one
# `_SUPERVISE_S` poll on top, a node that dies just after a beat is found inside SPEC §3.4's
# 0.5 s (at 0.5 s itself it was found 501-505 ms after a SIGKILL).
HEARTBEAT_DEAD_S = 0.45
# The widest the measured jitter may stretch that, s: a loss is still found about 0.9 s after
# the beat it missed however late the beats have come.
HEARTBEAT_DEAD_MAX_S = 1.0
_LATENESS_MARGIN = 3  # beats have come this many times later than the latest measured: not yet lost
_LATENESS_BEATS = 50  # how many recent beat intervals the lateness is measured over (5 s)
_SUPERVISE_S = 0.02  # how long a wait on a silent bus goes before the heartbeat's age is looked at, s
_RECENT_TICKS = 64
_RESPONSES_KEPT = 32
_DRAIN_MAX = 256  # frames read before a command is sent, at most


def new_session() -> int:
    """A random session id 1..65535 for one bench's claim on a node (0 means none)."""
    return secrets.randbelow(0xFFFF) + 1


class CanInterface(InterfaceBase):
    """A DAQ node reached over a python-can bus.

    Args:
        bus: an open python-can bus (the interface owns it and shuts it down on close).
        profile: the rig profile of the node (channel names, calibrations, REF).
        node: node id 1..15.
        timeout_s: how long to wait for an answer before the link counts as silent, s.
        url: the transport URL, for messages and logs.
        session: this bench's session id 1..65535 in the node's command frames (default: random).
    """

    def __init__(self, bus: can.BusABC, profile: RigProfile, node: int = 1, timeout_s: float = HEARTBEAT_DEAD_S,
                 url: str = "", session: int | None = None) -> None:
        super().__init__(profile, url)
        self.bus, self.ids = bus, NodeIds(node)
        self._adc_base = self.ids.adc_base  # looked up on every frame
        self.timeout_s = timeout_s
        self.session = new_session() if session is None else session
        if isinstance(self.session, bool) or not isinstance(self.session, int) or not 1 <= self.session <= 0xFFFF:
            raise BadValue("session id", session, "1..65535")
        self.heartbeat: Heartbeat | None = None
        # python-can's virtual bus only reaches this process: its node is a thread beside us.
        self._in_process = isinstance(bus, VirtualBus)
        self._owner = False  # the node accepted a configuring command of this session
        self._closed = False
        self._opened = time.perf_counter()
        self._commanded_at = self._opened  # when the newest command frame went out (`poll` keeps the claim)
        self._beat_stamp = 0.0  # bus timestamp of the newest heartbeat (0: none yet)
        self._lateness: deque[float] = deque(maxlen=_LATENESS_BEATS)
        self._expect = 0  # tick of the next scan to assemble
        self._blocks: list[tuple[int, ...] | None] = [None]
        self._ready: dict[int, Scan] = {}
        self._frame_stamp = 0.0  # the bus timestamp of the last ADC frame dispatched (Scan.stamp)
        self._faults: deque[BenchError] = deque()
        self._recent: deque[int] = deque(maxlen=_RECENT_TICKS)
        # Answers not yet taken; another bench's answers land here too, so only the newest are kept.
        self._responses: deque[dict] = deque(maxlen=_RESPONSES_KEPT)
        self._last_codes = tuple(int(c) for c in profile.safe_codes)
        self._sent_tick = -1  # newest tick a DAC frame was sent for
        self._resync_sent_at = -1  # scans up to this tick were converted before the last resync
        self._last_late = -1  # tick of the newest late scan counted in ``late_scans``

    # --- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Release the node if this bench owns it, then shut the bus down (idempotent).

        A node that is not heard any more is not asked: its release would only wait out a timeout.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self._owner and self.heartbeat_age() < self.dead_after_s:
                self.command(Opcode.RELEASE)
        except BenchError:
            pass  # gone or taken meanwhile: the node's lease ends the claim
        finally:
            self._owner = False
            self.bus.shutdown()

    def heartbeat_age(self) -> float:
        """Seconds since the last heartbeat (since opening when none came yet)."""
        last = self.heartbeat.received if self.heartbeat else self._opened
        return time.perf_counter() - last

    @property
    def dead_after_s(self) -> float:
        """How old the newest heartbeat may grow before the node counts as lost, s.

        `HEARTBEAT_DEAD_S` plus three times the latest the recent beats came after their period
        (measured on the bus's timestamps, so the bench's own stalls do not count), at most
        `HEARTBEAT_DEAD_MAX_S`.
        """
        late = max(self._lateness, default=0.0)
        return min(HEARTBEAT_DEAD_MAX_S, HEARTBEAT_DEAD_S + _LATENESS_MARGIN * late)

    @property
    def owns_node(self) -> bool:
        """The node has taken a configuring command of this session (and it has not been released)."""
        return self._owner

    def _exchange_internal(self, codes: tuple[int, int, int, int]) -> Scan:
        """In lockstep the DAC frame for tick k triggers the tick and the answer is scan k+1; in
        realtime the frame is addressed to the tick after the newest scan."""
        tick = self._tick
        target = tick + self._lead
        self._send_dac(target, codes)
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

    def _stream_internal(self, rows: list[tuple[int, int, int, int]], window: int,
                         abort: Callable[[], bool] | None,
                         on_scan: Callable[[int, Scan], None] | None = None) -> StreamResult:
        """Up to ``window`` DAC frames in flight.

        Row i is addressed to tick ``newest + lead + i`` and its entry is the scan it is the
        first to shape, ``newest + lead + i + 1``: in realtime (lead 1) that is one tick later
        than in lockstep, and the scan between (``before``) still answers the command in force.
        """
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
            if on_scan is not None and out[done] is not None:
                on_scan(done, out[done])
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

    @property
    def _probe_liveness(self) -> bool:
        """The node's liveness is asked (STATUS), not read from its heartbeat: lockstep in-process."""
        return self._in_process and self.mode == ClockMode.LOCKSTEP

    def poll(self, duration_s: float = 0.0) -> None:
        """Read what has arrived (heartbeats, stray frames) for up to ``duration_s`` seconds.

        An owner that has sent nothing for a third of the node's lease (`frames.OWNER_LEASE_S`)
        sends a STATUS first, so a bench that polls while it waits (a paused run, an idle
        console) keeps its claim on the node.
        """
        if self._owner and time.perf_counter() - self._commanded_at > OWNER_LEASE_S / 3:
            self._send_command(Opcode.STATUS, {})  # its answer is read and dropped like any stray frame
        self._pump(time.perf_counter() + duration_s)

    def command(self, opcode: Opcode, **args: int) -> dict:
        """Send a command (with this bench's session) and return the signals of its response.

        Raises:
            NodeInUse: another bench owns the node and it refused this configuring command.
            RigFault: the node answered with an error status.
            LinkTimeout: no answer within ``timeout_s``.
        """
        # An answer queued before the command is sent is not its answer: another bench's, or a late
        # one. What is queued is read first (a bounded number: another bench's run may keep the bus
        # busy for as long as it lasts) and the answers among it dropped.
        for _ in range(_DRAIN_MAX):
            if (msg := self.bus.recv(timeout=0.0)) is None:
                break
            self._dispatch(msg)
        self._responses.clear()
        self._send_command(opcode, args)
        deadline = time.perf_counter() + self.timeout_s
        while True:
            while self._responses:
                resp = self._responses.popleft()
                answered = resp["RespOpcode"]
                if answered == REFUSED:
                    if resp["Requester"] == self.session and resp["RefusedOpcode"] == opcode:
                        self._owner = False
                        raise NodeInUse(self.ids.node, resp["Owner"])
                    continue  # another bench's refusal: not ours to take
                if answered != opcode:
                    continue  # another bench's answer
                if resp["Status"] != Status.OK:
                    raise RigFault(f"node refused {opcode.name}: {Status(resp['Status']).name}", resp["Status"])
                if opcode in CONFIGURING:
                    self._owner = opcode != Opcode.RELEASE
                return resp
            if not self._pump(deadline, until=lambda: bool(self._responses)):
                self.counters.timeouts += 1
                self._check_alive(unanswered=opcode.name)
                raise LinkTimeout(f"answer to {opcode.name}", self.timeout_s)

    # --- the face's hooks -------------------------------------------------------------------
    def _identify_internal(self) -> Identity:
        s = self.command(Opcode.IDENTIFY)
        return Identity(s["ProtoVersion"], s["NodeId"], s["DacCount"], s["ProfileCrc"])

    def _reset_internal(self) -> None:
        self.command(Opcode.RESET)

    def _status_internal(self) -> tuple[NodeState, int]:
        s = self.command(Opcode.STATUS)
        return NodeState(s["NodeState"]), s["NodeTick"]

    def _watchdog_internal(self, ticks: int) -> None:
        self.command(Opcode.WATCHDOG, WatchdogTicks=ticks)

    def _safe_internal(self) -> None:
        self.command(Opcode.DAC_SAFE)

    def _dac_read_internal(self) -> tuple[int, int, int, int]:
        s = self.command(Opcode.DAC_READ)
        return s["Dac0"], s["Dac1"], s["Dac2"], s["Dac3"]

    def _mux_internal(self, slots: list[int]) -> None:
        for args in _mux_cfg_args(slots):
            self.command(Opcode.MUX_CFG, **args)
        self._blocks = [None] * -(-len(slots) // frames.SLOTS_PER_BLOCK)

    def _clock_cfg_internal(self, interval_us: int, mode: ClockMode) -> None:
        self.command(Opcode.CLOCK_CFG, ClockMode=int(mode), IntervalUs=interval_us)

    def _clock_start_internal(self) -> Scan:
        self._expect = 0
        self._sent_tick = self._resync_sent_at = -1
        self._ready.clear()
        self._faults.clear()
        self.command(Opcode.CLOCK_START)
        return self._await_scan(0)

    def _clock_stop_internal(self) -> None:
        self.command(Opcode.CLOCK_STOP)

    # --- internals ------------------------------------------------------------------------
    def _check_alive(self, unanswered: str | None = None) -> None:
        """Raise RigFault when the node is lost or in FAULT (``unanswered``: a command it left unanswered).

        Lost means: a heartbeat older than `dead_after_s`; when liveness is asked
        (`_probe_liveness`), a command left unanswered.
        """
        age = self.heartbeat_age()
        if self._probe_liveness:
            lost, why = unanswered is not None, f"no answer to {unanswered} within {self.timeout_s:.2g} s"
        else:
            lost, why = age > self.dead_after_s, f"no heartbeat for {age:.2f} s"
        if lost:
            if self.counters.frames_rx == 0:  # not one frame of it: nothing serves this node here
                raise RigFault(f"no node {self.ids.node} answers: not one frame in {age:.2f} s "
                               "(is a rig serving on this transport?)")
            raise RigFault(f"node {self.ids.node} lost: {why}")
        if self.heartbeat and self.heartbeat.state == NodeState.FAULT:
            flags = FaultFlag(self.heartbeat.fault_flags)
            raise RigFault(f"node {self.ids.node} is in FAULT (flags {flags.name or '0'}"
                           + ("; its plant diverged" if FaultFlag.PLANT in flags else "") + ")")

    def _heartbeat_overdue(self) -> bool:
        """The bus is silent and the heartbeat too old: stop waiting (never when liveness is asked)."""
        return not self._probe_liveness and self.heartbeat_age() > self.dead_after_s

    def _send_command(self, opcode: Opcode, args: dict[str, int]) -> None:
        self._send(*frames.encode("Command", {"Opcode": int(opcode), **args, "Session": self.session}, self.ids.node))
        self._commanded_at = time.perf_counter()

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
            # A dead node is a silent bus with a heartbeat older than `dead_after_s`: stop
            # waiting then, not only when the scan's own timeout runs out, so it is found within
            # 0.5 s (SPEC §3.4). Only on silence: heartbeats queued while nobody read the bus (a
            # paused run) are dispatched first and refresh the age. Where liveness is asked
            # (`_probe_liveness`) the wait runs its course and the STATUS below decides.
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
            _, node_tick = self._status_internal()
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
            elif self._heartbeat_overdue():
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
                self._time_beat(msg.timestamp)
            elif fid == ids.response:
                self.counters.frames_rx += 1
                self._responses.append(frames.decode(fid, msg.data, ids.node)[1])
        except (BadValue, ValueError, KeyError, IndexError):
            self.counters.bad_frames += 1

    def _time_beat(self, stamp: float) -> None:
        """Measure how late a heartbeat came after its period, on the bus's clock (`dead_after_s`)."""
        if self._beat_stamp and stamp > self._beat_stamp:
            self._lateness.append(max(0.0, stamp - self._beat_stamp - HEARTBEAT_PERIOD_S))
        self._beat_stamp = max(self._beat_stamp, stamp)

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
            self._send_command(Opcode.MUX_CFG, args)


def _mux_cfg_args(slots: list[int]) -> Iterable[dict[str, int]]:
    """MUX_CFG frame arguments carrying a scan list, five slots a frame."""
    for offset in range(0, len(slots), 5):
        chunk = slots[offset:offset + 5]
        chunk += [0] * (5 - len(chunk))
        yield {"MuxCount": len(slots), "MuxOffset": offset, **{f"MuxCh{i}": c for i, c in enumerate(chunk)}}
