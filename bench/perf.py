"""`bench perf` measurements (SPEC §11): the same transport, side by side, in one run.

- raw python-can round trips: a bare echo thread answers each frame (the stack's limit);
- lockstep ``exchange`` with the rig and logging (and without logging, to price the log);
- pipelined ``stream`` of an open-loop table with logging;
- plant-only simulation: the rig's plant stepped alone, no bus, no node;
- MCAP logging: samples shaped like the runner's written to a finished run log;
- realtime mode at given rates: tick-interval jitter p50/p99/max and overruns, beside how
  late a bare timed wait of the same rate wakes on this machine (`timer_floor`).

An overrun is the standard one: a tick whose command was not there by its deadline. The node
counts it (`RigNode.overruns`): a DAC frame that arrives after the tick it addresses was taken.
When the node's own thread wakes more than half an interval late it slips its schedule rather
than taking the missed ticks back to back (`RigNode.slips`, the simulator's stall, not the
bench's); the bench sees a slip as a late scan.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import can
import numpy as np

import drivers
from bench.procedures.base import CyclePlan
from bench.procedures.play import Play
from bench.runner import RunOptions, Runner, jitter_us
from bench.session import EMBEDDED, embedded_url, open_rig, resolve_profile
from drivers.errors import BadValue, BenchError
from drivers.frames import SLOTS_PER_BLOCK
from logs.writer import RunLog

Progress = Callable[[str], None]


def raw_roundtrip_hz(transport: str, n: int) -> float:
    """Round trips per second of a DAC-sized frame against a bare echo thread (``gpib:``: ``*OPC?``)."""
    if transport.startswith("gpib:"):
        from drivers.gpib import gpib_roundtrip_hz

        return gpib_roundtrip_hz(transport, n)
    url = embedded_url(transport)
    ping, pong = drivers.open_bus(url), drivers.open_bus(url)
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            msg = pong.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x201:
                pong.send(can.Message(arbitration_id=0x311, data=msg.data, is_extended_id=False))

    thread = threading.Thread(target=echo, daemon=True)
    thread.start()
    frame = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            ping.send(frame)
            while (msg := ping.recv(1.0)) is not None and msg.arbitration_id != 0x311:
                pass
            if msg is None:
                raise drivers.LinkTimeout("echo of the raw round-trip test", 1.0)
        return n / (time.perf_counter() - t0)
    finally:
        stop.set()
        thread.join()
        ping.shutdown()
        pong.shutdown()


class _Closed:
    """A closed-loop procedure of one cycle: every tick's command is computed from the newest scan."""

    name = "perf-lockstep"

    def __init__(self, base: np.ndarray, ticks: int) -> None:
        self.base, self.ticks, self.done = base, ticks, False

    def plan_cycle(self, cycle: int) -> CyclePlan:
        return CyclePlan(ticks=self.ticks, control=lambda i, scan: self.base + (i % 64))

    def finish_cycle(self, data: Any) -> dict[str, Any]:
        self.done = True
        return {}

    def result(self) -> dict[str, Any]:
        return {"verdict": "ok"}


@contextmanager
def _log(directory: Path | None, name: str, rig: str) -> Iterator[RunLog | None]:
    if directory is None:
        yield None
        return
    log = RunLog(directory / f"{name}.mcap", run={"procedure": "perf", "rig": rig, "measurement": name})
    try:
        yield log
    finally:
        log.close(result={"verdict": "ok"})


def _axis_base(profile: Any) -> np.ndarray:
    """Each axis's safe code, nudged into its limits so a 64-code ripple stays legal."""
    return np.array([min(d.safe_code, d.max_code - 64) for d, _ in profile.axes])


def _timed_run(session: Any, procedure: Any, log: RunLog | None, window: int = 8) -> float:
    """Ticks per second of one run of ``procedure`` through the runner."""
    runner = Runner(session, procedure, log, RunOptions(max_cycles=1, window=window))
    t0 = time.perf_counter()
    result = runner.run()
    elapsed = time.perf_counter() - t0
    if result["verdict"] != "ok":
        raise drivers.RigFault(f"perf run ended {result['verdict']} (stopped by {result.get('stopped_by')}): "
                               f"faults {result.get('faults')}, link {result['link']}")
    return result["ticks"] / elapsed


def lockstep_hz(transport: str, n: int, log_dir: Path | None, embedded: bool, rig: str = "demo") -> float:
    """Closed-loop ticks per second through the runner (one ``exchange`` a tick), logged if ``log_dir``."""
    with open_rig(rig, transport, embedded=embedded) as session, _log(log_dir, "lockstep", rig) as log:
        return _timed_run(session, _Closed(_axis_base(session.profile), n), log)


def stream_hz(transport: str, n: int, log_dir: Path | None, embedded: bool, rig: str = "demo",
              window: int = 8) -> float:
    """Pipelined open-loop ticks per second: `play` of an ``n``-row table through the runner."""
    with open_rig(rig, transport, embedded=embedded) as session, _log(log_dir, "stream", rig) as log:
        table = _axis_base(session.profile) + (np.arange(n) % 64)[:, None]
        return _timed_run(session, Play(table, cycles=1), log, window)


def plant_steps_hz(rig: str, n: int) -> float:
    """Sample intervals per second the rig's plant simulates alone, commanded with the stream's ripple.

    The plant is the embedded rig's own (`bench.session` is the one place that builds rigs),
    stepped from this thread while the lockstep clock waits: no DAC frame is sent, so the
    node never steps it meanwhile.
    """
    with open_rig(rig) as session:
        profile, plant = session.profile, session.node.plant
        rows = np.tile(profile.safe_codes, (64, 1))
        for j, (dac, _) in enumerate(profile.axes):
            rows[:, dac.index] = _axis_base(profile)[j] + np.arange(64)
        interval = session.iface.interval_s
        t0 = time.perf_counter()
        for i in range(n):
            plant.step(rows[i % 64], interval)
        return n / (time.perf_counter() - t0)


def log_samples_hz(directory: Path, rig: str, n: int) -> float:
    """Samples per second written to a finished MCAP run log, each shaped like the runner's."""
    profile = resolve_profile(rig)
    axes, adcs = len(profile.axes), len(profile.adcs)
    interval, ref = profile.sample_interval_s, profile.ref_code
    log = RunLog(directory / "logging.mcap", run={"procedure": "perf", "rig": rig, "measurement": "logging"})
    t0 = time.perf_counter()
    try:
        for i in range(n):
            codes = [2048 + i % 64] * adcs
            log.sample({"cycle": 0, "tick": i, "t": i * interval, "command": [2048 + i % 64] * axes,
                        "response": codes[:axes], "adc": codes, "ref": ref})
    finally:
        log.close(result={"verdict": "ok"})
    return n / (time.perf_counter() - t0)


class _Arrival(NamedTuple):
    """What `jitter_us` reads of a scan: when it arrived (``time.perf_counter()``, s)."""

    received: float


def realtime(transport: str, rate_hz: float, seconds: float, embedded: bool, rig: str = "demo") -> dict[str, Any]:
    """Realtime mode at ``rate_hz`` for ``seconds``: jitter (µs), overruns (% of ticks), late scans.

    ``late_scans`` counts arrivals more than 1.5 intervals after the one before (the rig's
    clock or the bus stalled); ``node_slips`` is the embedded node's own count of them (None
    for a rig in another process: the heartbeat carries only overruns).

    Only each scan's arrival time is kept, in a preallocated array: ten thousand scans held
    in a list are enough new objects to set off a full garbage collection inside the loop
    (28 ms on this machine, one overrun per tick it lasts), a cost of the measurement and
    not of the bench, whose runner keeps one cycle's scans.
    """
    with open_rig(rig, transport, mode="realtime", interval_s=1.0 / rate_hz, embedded=embedded) as session:
        n = max(3, int(rate_hz * seconds))
        codes = session.profile.safe_codes.tolist()
        exchange = session.iface.exchange
        stamps = np.empty(n)
        counters = getattr(session.iface, "counters", None)
        frames_before = _frames(counters)
        for i in range(n):
            stamps[i] = exchange(codes).received
        frames = _frames(counters)
        node = session.node
        overruns = node.overruns if node is not None else _heartbeat_overruns(session.iface)
        interval = session.iface.interval_s
        stats = jitter_us([_Arrival(t) for t in stamps.tolist()], interval)
    return {"p50_us": stats["jitter_p50_us"], "p99_us": stats["jitter_p99_us"], "max_us": stats["jitter_max_us"],
            "ticks": n, "overruns": overruns, "overrun_pct": round(100.0 * overruns / n, 3),
            "late_scans": int(np.sum(np.diff(stamps) > 1.5 * interval)),
            "node_slips": node.slips if node is not None else None,
            # CAN frames the bench sent and took per tick (DAC, scan blocks, heartbeats): None off CAN.
            "frames_per_tick": None if frames is None else round((frames - frames_before) / n, 3)}


def _frames(counters: Any) -> int | None:
    frames_tx = getattr(counters, "frames_tx", None)
    return None if frames_tx is None else frames_tx + counters.frames_rx


def timer_floor(rate_hz: float, seconds: float) -> dict[str, float]:
    """How late a bare timed wait wakes at ``rate_hz``: the machine's own floor under `realtime`.

    One thread, nothing else running in the process, waiting for each deadline the way the
    rig node does (a lock acquire with a timeout). A wake-up later than one interval is a
    tick even an empty loop would have missed (``timer_missed_pct``).
    """
    n = max(3, int(rate_hz * seconds))
    interval = 1.0 / rate_hz
    late = np.empty(n)
    never = threading.Lock()
    never.acquire()  # held, so every acquire below waits out its timeout
    deadline = time.perf_counter()
    for i in range(n):
        deadline += interval
        wait = deadline - time.perf_counter()
        if wait > 0:
            never.acquire(timeout=wait)
        late[i] = time.perf_counter() - deadline
    return {"timer_p99_us": round(float(np.percentile(late, 99)) * 1e6, 1),
            "timer_missed_pct": round(100.0 * float(np.mean(late > interval)), 3)}


def _heartbeat_overruns(iface: drivers.CanInterface) -> int:
    iface.poll(0.25)  # the next heartbeat carries the node's overrun counter
    return iface.heartbeat.overruns if iface.heartbeat else 0


RATES_HZ = (500.0, 1000.0, 2000.0)
"""Default realtime rates (SPEC §11)."""

# --- classic CAN timing ----------------------------------------------------------------------
DEFAULT_BITRATE = 1_000_000
"""The bitrate a bus-load figure is stated for unless told (bit/s): the fastest classic CAN."""
CHECKED_BITRATES = (500_000, 1_000_000)
"""The classic CAN bitrates `bench perf` checks every realtime rate's traffic against (bit/s)."""


def frame_bits(data_bytes: int = 8, extended: bool = False) -> int:
    """Worst-case length of one classic CAN data frame on the wire, bits, interframe space included.

    Standard (11-bit) ID, n data bytes: 47 + 8n bits of fields (SOF 1, ID 11, RTR 1, IDE 1, r0 1,
    DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2, EOF 7, intermission 3), of which the 34 + 8n
    from SOF to the end of the CRC are stuffed: at worst one stuff bit after every four, the
    first of them after five, so ⌊(34 + 8n − 1) / 4⌋ more (Davis, Burns, Bril & Lukkien 2007,
    "CAN schedulability analysis: refuted, revisited and revised", eq. 2). Extended (29-bit)
    ID: 67 + 8n and ⌊(54 + 8n − 1) / 4⌋. Every frame of the bench carries 8 bytes: 135 bits.
    """
    if not 0 <= data_bytes <= 8:
        raise BadValue("classic CAN data length", data_bytes, "0..8 bytes")
    fixed, stuffed = (67, 54) if extended else (47, 34)
    return fixed + 8 * data_bytes + (stuffed + 8 * data_bytes - 1) // 4


def bus_load(frames_per_s: float, bitrate: int = DEFAULT_BITRATE, data_bytes: int = 8) -> float:
    """The share of a classic CAN bus at ``bitrate`` (bit/s) that ``frames_per_s`` worst-case
    frames of ``data_bytes`` would occupy (1.0: the bus is full; above it, the traffic cannot fit)."""
    return frames_per_s * frame_bits(data_bytes) / bitrate


def url_bitrate(url: str) -> int:
    """The ``bitrate=`` of a transport URL (``pcan:PCAN_USBBUS1?bitrate=500000``), else `DEFAULT_BITRATE`."""
    _, _, query = url.partition("?")
    for key, _, value in (pair.partition("=") for pair in query.split("&")):
        if key == "bitrate" and value.isdigit() and int(value) > 0:
            return int(value)
    return DEFAULT_BITRATE


def format_bitrate(bitrate: int) -> str:
    """``1000000`` → ``"1 Mbit/s"``, ``500000`` → ``"500 kbit/s"``."""
    return f"{bitrate / 1e6:g} Mbit/s" if bitrate >= 1_000_000 else f"{bitrate / 1e3:g} kbit/s"


def can_fit(rate_hz: float, frames_per_tick: float, bitrates: tuple[int, ...] = CHECKED_BITRATES
            ) -> dict[str, dict[str, float | bool]]:
    """Whether a realtime rate's measured traffic fits classic CAN buses: per bitrate, the
    worst-case load in % (`bus_load`) and ``fits`` (load ≤ 100 %)."""
    out: dict[str, dict[str, float | bool]] = {}
    for bitrate in bitrates:
        load = bus_load(rate_hz * frames_per_tick, bitrate)
        out[str(bitrate)] = {"load_pct": round(100.0 * load, 1), "fits": load <= 1.0}
    return out


def run_all(transport: str = EMBEDDED, ticks: int = 20000, realtime_s: float = 10.0,
            rates: tuple[float, ...] = RATES_HZ, rig_process: Any = None, repeats: int = 3,
            progress: Progress | None = None, embedded: bool | None = None, rig: str = "demo",
            bitrate: int | None = None) -> dict[str, Any]:
    """Every measurement of SPEC §11 on one transport; ``rig_process()`` serves the rig when remote.

    Beside them, classic CAN timing: the load the pipelined stream's traffic would put on a
    bus at ``bitrate`` (``stream_can_load_pct``), and per realtime rate whether its traffic fits
    a 500 kbit/s and a 1 Mbit/s bus (``can_bus``, `can_fit`), worst-case frames (`frame_bits`).

    The throughput figures are interleaved ``repeats`` times and the median of each is kept,
    so a passing load on the machine shifts all of them together rather than one alone.

    Args:
        transport: transport URL (bare ``virtual``: embedded rig on a private channel).
        ticks: ticks per throughput measurement.
        realtime_s: seconds per realtime rate.
        rates: realtime rates, Hz.
        rig_process: makes a context manager that serves the rig for the rig measurements
            (None: an embedded node in this process).
        repeats: interleaved repetitions of the throughput figures.
        progress: called with a line of text before each measurement.
        embedded: start the rig in this process (default: when no ``rig_process`` is given).
        rig: the rig profile the rig measurements run on (raw round trips need none).
        bitrate: the bitrate the stream's load is stated for, bit/s (default: the URL's
            ``bitrate=``, else 1 Mbit/s).
    """
    say = progress or (lambda _: None)
    bitrate = url_bitrate(transport) if bitrate is None else bitrate
    embedded = rig_process is None if embedded is None else embedded
    runs: dict[str, list[float]] = {"raw_roundtrip_hz": [], "lockstep_nolog_hz": [], "lockstep_hz": [],
                                    "stream_hz": [], "plant_steps_hz": [], "log_samples_hz": []}
    out: dict[str, Any] = {"transport": transport, "rig": rig, "ticks": ticks, "repeats": repeats}
    with tempfile.TemporaryDirectory(prefix="bench-perf-") as tmp:
        for r in range(repeats):
            say(f"throughput, repetition {r + 1} of {repeats}: raw round trips")
            runs["raw_roundtrip_hz"].append(raw_roundtrip_hz(transport, ticks))
            with rig_process() if rig_process else nullcontext():
                say("lockstep exchange without and with logging, pipelined stream with logging")
                runs["lockstep_nolog_hz"].append(lockstep_hz(transport, ticks, None, embedded, rig))
                runs["lockstep_hz"].append(lockstep_hz(transport, ticks, Path(tmp), embedded, rig))
                runs["stream_hz"].append(stream_hz(transport, ticks, Path(tmp), embedded, rig))
            say("plant-only simulation, MCAP logging")
            runs["plant_steps_hz"].append(plant_steps_hz(rig, ticks))
            runs["log_samples_hz"].append(log_samples_hz(Path(tmp), rig, ticks))
        with rig_process() if rig_process else nullcontext():
            out["realtime"] = {}
            for rate in rates:
                say(f"realtime {rate:g} Hz for {realtime_s:g} s")
                try:
                    figures = realtime(transport, rate, realtime_s, embedded, rig)
                except BenchError as exc:  # one rate the machine could not hold costs only its row
                    say(f"realtime {rate:g} Hz failed: {exc}")
                    figures = {"error": str(exc)}
                if figures.get("frames_per_tick") is not None:
                    figures["can_bus"] = can_fit(rate, figures["frames_per_tick"],
                                                 tuple(sorted({*CHECKED_BITRATES, bitrate})))
                out["realtime"][f"{rate:g}"] = {**figures, **timer_floor(rate, realtime_s)}
    for key, values in runs.items():
        out[key] = round(float(np.median(values)), 1)
    # Each repetition too: the raw rate is bimodal (two threads on one core or on two), and a
    # median hides which mode a run was in.
    out["runs"] = {key: [round(v, 1) for v in values] for key, values in runs.items()}
    raw = out["raw_roundtrip_hz"]
    out["lockstep_vs_raw"] = round(out["lockstep_hz"] / raw, 3)
    out["stream_vs_raw"] = round(out["stream_hz"] / raw, 3)
    out["logging_cost_pct"] = round(100.0 * (1 - out["lockstep_hz"] / out["lockstep_nolog_hz"]), 1)
    out["bitrate"] = bitrate
    out["frame_bits"] = frame_bits()
    if not transport.startswith("gpib:"):  # a stream tick is a DAC frame and the scan's blocks
        blocks = math.ceil((1 + len(resolve_profile(rig).adcs)) / SLOTS_PER_BLOCK)  # REF in slot 0
        out["stream_can_load_pct"] = round(100.0 * bus_load(out["stream_hz"] * (1 + blocks), bitrate), 1)
    return out


def run_gpib(ticks: int, realtime_s: float, rates: tuple[float, ...], repeats: int = 3,
             progress: Progress | None = None, rig: str = "demo") -> dict[str, Any]:
    """`run_all` over a GPIB face served on loopback TCP, with CAN's raw round trips beside it."""
    from bench.session import gpib_rig_process

    with gpib_rig_process(rig, "tcp:0") as url:
        out = run_all(url, ticks, realtime_s, rates, repeats=repeats, progress=progress, embedded=False, rig=rig)
    out["can_raw_roundtrip_hz"] = round(raw_roundtrip_hz(EMBEDDED, ticks), 1)
    return out
