"""The simulated DAQ node: answers the analogue-interface protocol on any python-can bus.

It plays the part of the rig's hardware: SYSTEM, DAC, ADC+MUX and CLOCK devices (SPEC §3.1),
lockstep and realtime clocks with the watchdog (SPEC §3.4), 10 Hz heartbeats, and the
node-level faults of SPEC §5.3. The physics is the plant's. One thread, one loop: receive a
frame or reach the next deadline (tick or heartbeat), act, repeat.
"""

from __future__ import annotations

import copy
import threading
import time
from collections import Counter
from collections.abc import Iterable

import can
import numpy as np

from drivers import frames
from drivers.errors import BadValue
from drivers.frames import (CONFIGURING, NO_SESSION, OWNER_LEASE_S, REFUSED, ClockMode, FaultFlag, NodeIds, NodeState,
                            Opcode, Status)
from drivers.face import profile_crc
from drivers.fault_spec import PLACEMENT_KEYS, FaultSpec
from drivers.profile import CODE_MAX, CODE_MIN, INTERVAL_MAX_S, INTERVAL_MIN_S, MUX_GND, MUX_REF, RigProfile
from drivers.transports import on_bad_frame
from virtual_rig.faults import NODE_FAULTS, Trigger
from virtual_rig.plant import Plant

HEARTBEAT_PERIOD_S = 0.1
SPOILING_FAULTS = ("mux-slip", "drop", "delay", "spike", "valve-stick")
"""Faults that spoil the scans of the ticks they hit, which no procedure may learn from
(`RigNode.corrupted_ticks`): the reading faults leave codes wrong, incomplete or late; under
a stuck valve the codes read true, but of a loop that could not obey its command."""
# Bound of a ref-drift's rate, gain per second. Vernon's drift called for re-calibration
# between runs; on the demo rig 0.003 a second already leaves the bench's REF tolerance
# after 3.4 s (342 scans corrected, then every scan refused as a MUX slip).
MAX_DRIFT_PER_S = 0.01
_NODE_FAULT_EXTRA = {"ref-drift": {"gain", "rate"}, "delay": set(), "drop": set(), "duplicate": set(), "mux-slip": set(),
                     "stop": set(), "error-frame": set()}


class RigNode:
    """A virtual DAQ node serving one plant.

    Args:
        bus: the node's own python-can bus (the node owns it).
        profile: the rig profile (REF/GND codes, safe codes, default interval).
        plant: the physics behind the DACs and ADC inputs.
        node: node id 1..15.
        seed: seeds the fault generator (plant noise has its own seed).
        faults: fault specs armed from the start (``"mux-slip:rate=0.01"``).
    """

    def __init__(self, bus: can.BusABC, profile: RigProfile, plant: Plant, node: int = 1, seed: int = 0,
                 faults: Iterable[str] = ()) -> None:
        self.bus, self.profile, self.plant, self.ids = bus, profile, plant, NodeIds(node)
        self._adc_base, self._dac_id = self.ids.adc_base, self.ids.dac  # looked up on every tick
        self.state = NodeState.IDLE
        self.mode = ClockMode.LOCKSTEP
        self.interval_s = profile.sample_interval_s
        self.tick = 0
        self.dac_out = profile.safe_codes.copy()
        self.watchdog_ticks = 0
        self.overruns = 0
        self.slips = 0
        self.errors = 0
        self.clamps = 0
        self._hard_limits = [(CODE_MIN, CODE_MAX)] * len(self.dac_out)
        for dac in profile.dacs:
            self._hard_limits[dac.index] = (dac.min_code, dac.max_code)
        on_bad_frame(bus, self._count_error)  # datagrams the transport dropped undecoded count as errors too
        self.plant_error: str | None = None
        self.injected: Counter[str] = Counter()
        self._corrupted: dict[str, list[int]] = {name: [] for name in SPOILING_FAULTS}
        # Plants say which of their faults shaped the sample just taken (optional in `Plant`).
        self._plant_active = getattr(plant, "active_faults", _none)
        self._fault_rng = np.random.default_rng([seed, 0xFA17])
        self._triggers: dict[str, Trigger] = {}
        self._slots = [MUX_REF]
        self._mux_pending: list[int] = []
        self._slipped = False
        self._gain = 1.0
        self._drift_rate = 0.0
        self._drift_from: tuple[int, FaultSpec] | None = None  # a ref-drift armed for a later tick
        self._silent = False
        self._held: list[can.Message] = []
        self._pending: dict[int, np.ndarray] = {}
        self._last_dac_tick = 0
        self._next_tick_at = 0.0
        self.owner = NO_SESSION  # session id of the bench that owns the node (NO_SESSION: free)
        self._owner_heard = 0.0  # time.perf_counter() of the owner's newest command or DAC frame, s
        self._dac_mark = 0  # `_last_dac_tick` when the owner was last heard from
        self._analog = plant.step(self.dac_out, self.interval_s)
        for text in faults:
            self.inject(text)

    # --- faults ------------------------------------------------------------------------------
    def inject(self, text: str) -> None:
        """Arm a fault now (``NAME[:KEY=VALUE,...]``); plant-level names go to the plant.

        Safe while the node serves from its own thread (the runner arms cycle-placed faults
        so): arming is one list append or dict store, which the tick loop sees whole.
        """
        spec = _ticked(text)
        if spec.name not in NODE_FAULTS:
            self.plant.inject_fault(spec.name, dict(spec.params))
            return
        trigger = self._node_trigger(spec)
        if spec.name == "ref-drift":
            if "tick" in spec.params:
                self._drift_from = (int(spec.params["tick"]), spec)
            else:
                self._start_drift(spec)
            return
        self._triggers[spec.name] = trigger

    def _start_drift(self, spec: FaultSpec) -> None:
        """The reference steps to ``gain`` and drifts at ``rate`` (gain per s) from this scan on."""
        if "gain" in spec.params:
            self._gain = spec.params["gain"]
        self._drift_rate = spec.params.get("rate", 0.0)
        self._drift_from = None
        self.injected["ref-drift"] += 1

    def check(self, text: str) -> None:
        """Raise what `inject` would raise for ``text``, arming nothing (a copy of the plant takes a plant fault).

        Raises:
            BadValue: malformed text, an unknown fault, parameter or value.
        """
        spec = _ticked(text)
        if spec.name in NODE_FAULTS:
            self._node_trigger(spec)
        else:
            copy.deepcopy(self.plant).inject_fault(spec.name, dict(spec.params))

    def _node_trigger(self, spec: FaultSpec) -> Trigger:
        trigger = Trigger(spec, self._fault_rng, _NODE_FAULT_EXTRA[spec.name])
        if spec.name == "ref-drift":
            gain = spec.params.get("gain")
            if gain is not None and not 0.5 <= gain <= 1.5:
                raise BadValue("fault 'ref-drift' gain", gain, "0.5..1.5")
            rate = spec.params.get("rate")
            if rate is not None and not abs(rate) <= MAX_DRIFT_PER_S:
                raise BadValue("fault 'ref-drift' rate", rate, f"a drift of gain per second within ±{MAX_DRIFT_PER_S:g}")
            if "every" in spec.params:
                raise BadValue("fault 'ref-drift' parameter", "every", "gain=, rate= and tick= (a drift starts once)")
        return trigger

    def fault_counts(self) -> dict[str, int]:
        """How often each fault fired, node-level and plant-level."""
        return {**dict(self.injected), **self.plant.fault_counts()}

    def corrupted_ticks(self) -> dict[str, list[int]]:
        """Scan ticks each fault of `SPOILING_FAULTS` spoiled, oldest first, since the clock started.

        A slipped MUX spoils every scan until the bench resynchronises; a dropped or delayed
        frame spoils its scan; a plant ``spike`` every scan it lasts, a ``valve-stick`` every
        scan taken while the spool was stuck (the response is off for a while after it too:
        these ticks are the least it spoiled). The bench compares these with the ticks it
        logged as good samples (``bad_samples_logged`` of a run).
        """
        return {name: list(ticks) for name, ticks in self._corrupted.items()}  # copies: the node thread appends

    # --- main loop ---------------------------------------------------------------------------
    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (then shuts the bus down)."""
        next_beat = time.perf_counter()
        try:
            while not stop.is_set():
                now = time.perf_counter()
                if now >= next_beat:
                    self._heartbeat()
                    next_beat = now + HEARTBEAT_PERIOD_S
                deadline = next_beat
                realtime = self.state == NodeState.RUNNING and self.mode == ClockMode.REALTIME
                if realtime:
                    deadline = min(deadline, self._next_tick_at)
                msg = self.bus.recv(timeout=max(0.0, min(deadline - time.perf_counter(), 0.05)))
                if msg is not None:
                    self._on_frame(msg)
                if realtime and (now := time.perf_counter()) >= self._next_tick_at:
                    self._realtime_tick(now)
        finally:
            self.bus.shutdown()

    def _send(self, frame_id: int, data: bytes) -> None:
        if not self._silent:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _heartbeat(self) -> None:
        if self._last_dac_tick != self._dac_mark:  # DAC frames came: the owner is there (only it runs the clock)
            self._dac_mark, self._owner_heard = self._last_dac_tick, time.perf_counter()
        flags = ((FaultFlag.WATCHDOG if self.state == NodeState.FAULT else 0)
                 | (FaultFlag.MUX_SLIPPED if self._slipped else 0)
                 | (FaultFlag.REF_DRIFT if self._gain != 1.0 or self._drift_rate else 0)
                 | (FaultFlag.PLANT if self.plant_error else 0))
        self._send(*frames.encode("Heartbeat", {"State": int(self.state), "FaultFlags": flags,
                                                "Tick": self.tick & 0xFFFF, "Overruns": self.overruns & 0xFFFF,
                                                "Errors": self.errors & 0xFFFF}, self.ids.node))

    def _count_error(self) -> None:
        self.errors += 1

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        try:
            if msg.arbitration_id == self._dac_id:
                self._on_dac(*frames.unpack_codes(msg.data))
            elif msg.arbitration_id == self.ids.command:
                self._on_command(frames.decode(msg.arbitration_id, msg.data, self.ids.node)[1])
        except (BadValue, ValueError, KeyError):
            self.errors += 1

    # --- DAC frames and ticks ----------------------------------------------------------------
    def _on_dac(self, low: int, codes: tuple[int, int, int, int]) -> None:
        if self.state != NodeState.RUNNING:
            return
        codes = self._clamped(codes)
        tick = frames.unwrap_tick(low, self.tick)
        self._last_dac_tick = self.tick
        if self.mode == ClockMode.REALTIME:
            if tick <= self.tick:
                self.overruns += 1  # arrived after the tick it was meant for
            else:
                self._pending[tick] = np.array(codes)
            return
        if tick < self.tick:
            return  # a re-sent trigger for a tick already taken
        self._pending[tick] = np.array(codes)
        while self.tick in self._pending and self.state == NodeState.RUNNING:
            self.dac_out = self._pending.pop(self.tick)
            self._advance()

    def _clamped(self, codes: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """The codes within each DAC's hard limits (the profile's min_code..max_code), as the
        rig's own interlock holds them whatever the bench sends; each DAC frame clamped counts
        in ``clamps`` and in the errors every heartbeat reports to the bench."""
        for code, (lo, hi) in zip(codes, self._hard_limits):
            if not lo <= code <= hi:
                break
        else:
            return codes  # every frame of a sound bench: a plain loop, no new tuple
        self.clamps += 1
        self.errors += 1
        return tuple(min(max(code, lo), hi) for code, (lo, hi) in zip(codes, self._hard_limits))

    def _realtime_tick(self, now: float) -> None:
        """Take the tick due at ``_next_tick_at`` (``now``: ``time.perf_counter()``, s).

        The node stands in for hardware whose crystal clock never falls behind. When this
        thread itself wakes more than half an interval late (the OS stalled it), taking the
        missed ticks back to back would charge the bench with overruns on scans it had not
        yet been sent; the node instead counts a slip and runs its schedule on from now.
        """
        if now - self._next_tick_at > 0.5 * self.interval_s:
            self.slips += 1
            self._next_tick_at = now
        self._advance()
        self._next_tick_at += self.interval_s
        codes = self._pending.pop(self.tick, None)
        for stale in [k for k in self._pending if k < self.tick]:
            del self._pending[stale]
        if codes is not None:
            self.dac_out = codes
        elif self.watchdog_ticks and self.tick - self._last_dac_tick >= self.watchdog_ticks:
            self._trip_watchdog()

    def _trip_watchdog(self) -> None:
        self.dac_out = self.profile.safe_codes.copy()
        self._pending.clear()
        self.state = NodeState.FAULT
        self.owner = NO_SESSION  # the owner let the watchdog expire: whoever RESETs the node owns it
        self._heartbeat()

    def _advance(self) -> None:
        """Hold the DAC outputs over one interval, then convert and send the next scan."""
        try:
            self._analog = self.plant.step(self.dac_out, self.interval_s)
            self.tick += 1
            for name in self._plant_active():
                if (spoiled := self._corrupted.get(name)) is not None:
                    spoiled.append(self.tick)
            if self._drift_from is not None and self.tick >= self._drift_from[0]:
                self._start_drift(self._drift_from[1])
            elif self._drift_rate:
                self._gain += self._drift_rate * self.interval_s
            self._send_scan()
        except (ArithmeticError, ValueError) as exc:  # NaN or overflow: round() refuses them
            self._plant_failed(exc)

    def _plant_failed(self, exc: Exception) -> None:
        """The simulation diverged: fault the node rather than send readings nobody can trust.

        A real ADC would sit at its clamp; a simulator whose state is NaN has no reading at
        all. Faulting like a tripped watchdog (DACs safe, FAULT, flag PLANT) lets the bench
        stop at once with the reason, instead of waiting out a timeout on every tick.
        """
        self.plant_error = f"{type(exc).__name__}: {exc}"
        self._trip_watchdog()

    def _fires(self, name: str, ongoing: bool = False) -> bool:
        """Whether fault ``name`` starts an episode at this tick, counting each episode once.

        ``ongoing``: the fault's last episode still lasts (a slipped MUX stays slipped until
        the bench resynchronises); its trigger is still drawn, so the seeded sequence of
        every later firing stays the same, but firing again changes nothing and is no new
        episode to inject or detect.
        """
        if not self._triggers:
            return False
        trigger = self._triggers.get(name)
        if trigger is not None and trigger.fires(self.tick) and not ongoing:
            self.injected[name] += 1
            return True
        return False

    def _convert(self) -> list[int]:
        if self._fires("mux-slip", ongoing=self._slipped):
            self._slipped = True
        slots = self._slots
        if self._slipped:  # each slot reads the next slot's input
            slots = slots[1:] + slots[:1]
            self._corrupted["mux-slip"].append(self.tick)
        # As Python floats: rounding numpy scalars one by one costs several times more.
        inputs = self._analog.tolist()
        inputs[MUX_GND], inputs[MUX_REF] = self.profile.gnd_code, self.profile.ref_code
        gain = self._gain
        return [min(CODE_MAX, max(CODE_MIN, round(inputs[ch] * gain))) for ch in slots]

    def _send_scan(self) -> None:
        if self._fires("stop"):
            self._silent = True
        if self._silent:
            return
        if self._fires("error-frame"):
            self._send_error_frame()
        codes = self._convert()
        codes += [0] * (-len(codes) % frames.SLOTS_PER_BLOCK)
        base, tick, pack = self._adc_base, self.tick, frames.pack_codes
        blocks = [can.Message(arbitration_id=base | b, data=pack(tick, codes[i:i + frames.SLOTS_PER_BLOCK]),
                              is_extended_id=False)
                  for b, i in enumerate(range(0, len(codes), frames.SLOTS_PER_BLOCK))]
        if self._triggers:
            blocks = self._frame_faults(blocks)
        for msg in blocks:
            self.bus.send(msg)

    def _frame_faults(self, blocks: list[can.Message]) -> list[can.Message]:
        """Lose, double or hold back this scan's frames as the armed faults say."""
        if self._fires("drop"):
            del blocks[int(self._fault_rng.integers(len(blocks)))]
            self._corrupted["drop"].append(self.tick)
        if self._fires("duplicate"):
            blocks = blocks + blocks
        held, self._held = self._held, []
        if self._fires("delay"):
            self._held, blocks = blocks, []
            self._corrupted["delay"].append(self.tick)
        return blocks + held

    def _send_error_frame(self) -> None:
        if not self._silent:
            self.bus.send(can.Message(is_error_frame=True, arbitration_id=0, data=b"", is_extended_id=False))

    # --- commands ----------------------------------------------------------------------------
    def _respond(self, opcode: int, status: Status = Status.OK, **data: int) -> None:
        self._send(*frames.encode("Response", {"RespOpcode": opcode, "Status": int(status), **data}, self.ids.node))

    def _on_command(self, s: dict) -> None:
        op = s["Opcode"]
        try:
            opcode = Opcode(op)
        except ValueError:
            self._respond(op, Status.BAD_OPCODE)
            return
        session = s["Session"]
        if opcode in CONFIGURING and not self._admits(session):
            self._respond(REFUSED, Status.IN_USE, RefusedOpcode=op, Requester=session, Owner=self.owner)
            return
        if session == self.owner != NO_SESSION:
            self._owner_heard = time.perf_counter()
        if self.state == NodeState.FAULT and opcode not in (Opcode.RESET, Opcode.STATUS, Opcode.IDENTIFY,
                                                            Opcode.DAC_READ, Opcode.DAC_SAFE, Opcode.CLOCK_STOP,
                                                            Opcode.RELEASE):
            self._respond(op, Status.FAULT)
            return
        handler = getattr(self, f"_cmd_{opcode.name.lower()}")
        status, data = handler(s)
        self._respond(op, status, **data)
        if opcode == Opcode.CLOCK_START and status == Status.OK:
            self._send_scan()

    def _admits(self, session: int) -> bool:
        """May ``session`` configure the node? A free node's first configuring session claims it.

        The claim ends with RELEASE, a watchdog trip, or `OWNER_LEASE_S` without a command or a
        DAC frame from the owner (a bench that died without releasing). A sender without a
        session (a third-party tool) may configure only a free node and claims nothing.
        """
        if self.owner != NO_SESSION and time.perf_counter() - self._owner_heard > OWNER_LEASE_S:
            self.owner = NO_SESSION
        if session == self.owner:
            return True
        if self.owner != NO_SESSION:
            return False
        self.owner = session
        return True

    def _cmd_identify(self, s: dict) -> tuple[Status, dict]:
        return Status.OK, {"ProtoVersion": frames.PROTOCOL_VERSION, "NodeId": self.ids.node,
                           "DacCount": len(self.profile.dacs), "ProfileCrc": profile_crc(self.profile)}

    def _cmd_reset(self, s: dict) -> tuple[Status, dict]:
        self.state = NodeState.IDLE
        self.plant_error = None
        self.dac_out = self.profile.safe_codes.copy()
        self._pending.clear()
        self.tick = 0
        return Status.OK, {}

    def _cmd_clock_cfg(self, s: dict) -> tuple[Status, dict]:
        if self.state == NodeState.RUNNING:
            return Status.WRONG_STATE, {}
        interval = s["IntervalUs"] / 1e6
        if not INTERVAL_MIN_S <= interval <= INTERVAL_MAX_S or s["ClockMode"] not in (0, 1):
            return Status.BAD_ARGUMENT, {}
        self.interval_s, self.mode = interval, ClockMode(s["ClockMode"])
        return Status.OK, {}

    def _cmd_clock_start(self, s: dict) -> tuple[Status, dict]:
        self.state = NodeState.RUNNING
        self.tick = self._last_dac_tick = 0
        for ticks in self._corrupted.values():
            ticks.clear()  # tick numbers restart with the clock
        self._pending.clear()
        self._next_tick_at = time.perf_counter() + self.interval_s
        return Status.OK, {}

    def _cmd_clock_stop(self, s: dict) -> tuple[Status, dict]:
        if self.state == NodeState.RUNNING:
            self.state = NodeState.IDLE
        self._pending.clear()
        return Status.OK, {}

    def _cmd_mux_cfg(self, s: dict) -> tuple[Status, dict]:
        count, offset = s["MuxCount"], s["MuxOffset"]
        if not 1 <= count <= frames.MAX_BLOCKS * frames.SLOTS_PER_BLOCK or offset >= count:
            return Status.BAD_ARGUMENT, {}
        if offset == 0:
            self._mux_pending = []
        elif len(self._mux_pending) != offset:
            return Status.BAD_ARGUMENT, {}
        self._mux_pending += [s[f"MuxCh{i}"] for i in range(5)][:count - offset]
        if len(self._mux_pending) == count:
            if any(not 0 <= ch <= MUX_REF for ch in self._mux_pending):
                return Status.BAD_ARGUMENT, {}
            self._slots, self._slipped = self._mux_pending, False  # a fresh list resynchronises the sequencer
        return Status.OK, {}

    def _cmd_dac_safe(self, s: dict) -> tuple[Status, dict]:
        self.dac_out = self.profile.safe_codes.copy()
        self._pending.clear()
        return Status.OK, {}

    def _cmd_watchdog(self, s: dict) -> tuple[Status, dict]:
        self.watchdog_ticks = s["WatchdogTicks"]
        return Status.OK, {}

    def _cmd_status(self, s: dict) -> tuple[Status, dict]:
        return Status.OK, {"NodeState": int(self.state), "NodeTick": self.tick & 0xFFFFFFFF}

    def _cmd_dac_read(self, s: dict) -> tuple[Status, dict]:
        return Status.OK, {f"Dac{i}": int(c) for i, c in enumerate(self.dac_out)}

    def _cmd_release(self, s: dict) -> tuple[Status, dict]:
        self.owner = NO_SESSION  # `_admits` let only the owner (or anyone, on a free node) this far
        return Status.OK, {}


def _ticked(text: str) -> FaultSpec:
    """The parsed fault, refused when it is placed by cycle: only a bench run knows its cycles."""
    spec = FaultSpec.parse(text)
    placed = [key for key in PLACEMENT_KEYS if key in spec.params]
    if placed:
        raise BadValue(f"fault {spec.name!r} parameter", placed[0],
                       "tick=N here: cycle= and row= place a fault from `bench run --fault` on the embedded rig")
    return spec


def _none() -> frozenset[str]:
    """What a plant without ``active_faults`` reports: nothing active."""
    return frozenset()
