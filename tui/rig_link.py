"""The rig thread: the one thread that touches the driver while the console is open.

`CanInterface` is not thread-safe, so a single thread worker opens the rig
(`bench.session.open_rig`), polls it for heartbeats between runs, and starts each run with
the same `bench.start.start_run` that `bench run` uses. The UI thread only queues requests
and calls the run handle's thread-safe operator actions; everything flows back through a
`tui.feed.RunFeed`.

The clock runs only during a run: it is configured (mode, interval) and started for each
run and stopped after it, so a realtime clock never streams scans into an idle console, and
every run's log starts at tick 0 as a `bench run` log does. Between runs the DACs hold the
last command (motions end at rest); an emergency stop and closing the console put them at
their safe codes.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bench.fault_placement import split_faults
from bench.procedures.spec import ProcedureSpec
from bench.runner import RunState
from bench.session import RigSession, feedback_columns, open_rig, resolve_profile
from bench.sinks import RunRecord
from bench.start import RunHandle, RunSettings, parse_plant_params, start_run
from drivers.errors import BadValue, BenchError
from drivers.profile import RigProfile
from drivers.scan import Scan
from tui.feed import FeedLog, RunFeed
from tui.pace import PacedInterface, Pacer

_POLL_S = 0.1  # heartbeat poll between runs, s; also the latency of picking up a new run


@dataclass(frozen=True)
class RunRequest:
    """A run the operator started: which procedure, its settings' values from the form, the run's settings."""

    spec: ProcedureSpec
    options: Mapping[str, Any]
    run: RunSettings


def _wall_event(kind: str, message: str, **data: Any) -> dict[str, Any]:
    return {"t": None, "kind": kind, "message": message, "data": data}


class RigLink:
    """Owns the connection to one rig for the console's lifetime.

    Args:
        rig: profile name or path.
        transport: transport URL (bare ``"virtual"`` is the embedded rig).
        seed: seed of the embedded rig's noise and faults.
        node: node id 1..15.
        faults: fault specs armed on the embedded rig; one placed at a row of a cycle
            (``cycle=C,row=R``) is armed in that cycle of every run.
        plant_params: ``KEY=VALUE`` overrides of the embedded rig's plant (``--plant-param``).
        feed: where runs, events and rig snapshots go.
    """

    def __init__(self, rig: str, transport: str, seed: int = 0, node: int = 1, faults: Iterable[str] = (),
                 plant_params: Iterable[str] = (), feed: RunFeed | None = None) -> None:
        self.rig, self.transport, self.seed, self.node, self.faults = rig, transport, seed, node, list(faults)
        self.plant_params = list(plant_params)
        """The ``--plant-param KEY=VALUE`` overrides of the embedded rig."""
        self._plant_overrides = parse_plant_params(self.plant_params)
        self.profile: RigProfile = resolve_profile(rig, self._plant_overrides)
        """The rig profile (read from its file; no bus involved)."""
        self.feed = feed or RunFeed()
        """Where the console reads from."""
        self.session: RigSession | None = None
        """The open rig while the rig thread serves (inspect only; the driver is the thread's)."""
        self._requests: queue.SimpleQueue[RunRequest] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._handle: RunHandle | None = None
        self._busy = False
        self._paused = False
        self._stop_pending = self._estop_pending = False
        self._shutdown = threading.Event()
        self._identity: dict[str, Any] = {}
        self._log: RunRecord | None = None
        self._last_t = 0.0
        self.pacer = Pacer(on_hold=lambda: self.feed.state("paused"))
        """The pace of lockstep runs and the mid-cycle hold of a paused one (set from the UI thread)."""
        self._lockstep = False

    # --- the UI thread's side -----------------------------------------------------------------
    @property
    def busy(self) -> bool:
        """True from `start` until the run's log is finished."""
        return self._busy

    def start(self, request: RunRequest) -> bool:
        """Queue a run; False (and nothing queued) when one is already on or the rig is closing."""
        with self._lock:
            if self._busy or self._shutdown.is_set():
                return False
            self._busy, self._paused = True, False
            self._stop_pending = self._estop_pending = False
        self.feed.state("starting")
        self._requests.put(request)
        return True

    def pause(self) -> None:
        """Hold a lockstep run before its next tick (mid-cycle), a realtime one at the next cycle boundary."""
        with self._lock:
            if not self._busy or self._paused:
                return
            self._paused = True
            if self._handle is not None:
                self._hold(self._handle)
            lockstep = self._lockstep
        self.feed.state("pausing")
        self._operator_event("pause", "operator: pause " + ("at the next tick" if lockstep
                                                            else "at the next cycle boundary"))

    def resume(self) -> None:
        """Continue after `pause`."""
        with self._lock:
            if not self._paused:
                return
            self._paused = False
            if self._handle is not None:
                self._handle.resume()
            self.pacer.release()
        self.feed.state("running")
        self._operator_event("resume", "operator: resume")

    @property
    def paused(self) -> bool:
        """True between `pause` and `resume`."""
        return self._paused

    def stop(self) -> None:
        """Stop the run at the end of the current cycle."""
        with self._lock:
            if not self._busy:
                return
            self._stop_pending, self._paused = True, False
            if self._handle is not None:
                self._handle.stop()
            self.pacer.release()
        self.feed.state("stopping")
        self._operator_event("stop-request", "operator: stop at the cycle boundary")

    def emergency_stop(self) -> None:
        """Stop now: DACs to safe codes and the clock stopped at the next tick (logged by the runner)."""
        with self._lock:
            if not self._busy:
                return
            self._estop_pending, self._paused = True, False
            if self._handle is not None:
                self._handle.emergency_stop()
            self.pacer.release()
        self.feed.state("emergency stop")

    def shutdown(self) -> None:
        """Stop any run at its cycle boundary, then close the rig and end the rig thread."""
        self._shutdown.set()
        self.stop()

    def _operator_event(self, kind: str, message: str) -> None:
        # RunLog calls only append to a deque, so logging an operator action from the UI
        # thread is safe; its time is that of the newest logged tick.
        log = self._log
        if log is not None:
            log.event({"t": self._last_t, "kind": kind, "message": message, "data": {}})

    # --- the rig thread -----------------------------------------------------------------------
    def serve(self, cancelled: threading.Event | None = None) -> None:
        """Open the rig, serve runs and poll heartbeats until `shutdown` (or ``cancelled``)."""
        done = (lambda: self._shutdown.is_set() or cancelled.is_set()) if cancelled else self._shutdown.is_set
        try:
            with open_rig(self.profile, self.transport, seed=self.seed, node=self.node,
                          faults=split_faults(self.faults)[0]) as session:  # the profile carries the plant overrides
                self.session = session
                ident = session.iface.identify()
                self._identity = {"node": ident.node, "protocol": ident.protocol, "dacs": ident.dac_count}
                session.iface.clock.stop()
                self.feed.event(_wall_event("connected", f"{self.profile.name} on {self.transport} "
                                            f"(node {ident.node}, protocol {ident.protocol})"))
                self.feed.state("idle")
                while not done():
                    try:
                        request = self._requests.get_nowait()
                    except queue.Empty:
                        session.iface.poll(_POLL_S)
                        self.feed.status(force=True, values=self._snapshot(read_dacs=True))
                        continue
                    try:
                        self._run(session, request)
                    except Exception as exc:  # noqa: BLE001 - a procedure's bug must not drop the rig
                        self.feed.event(_wall_event("error", f"{request.spec.name} crashed: "
                                                    f"{type(exc).__name__}: {exc}"))
        except BenchError as exc:
            self.feed.event(_wall_event("error", f"rig {self.rig!r} on {self.transport}: {exc}"))
        finally:
            self.session = None
            with self._lock:
                self._busy = False
            self.feed.state("closed")

    def _previewer(self, session: RigSession) -> Callable[[Sequence[int], Scan], None]:
        """Each tick's DAC row and scan → the feed's live samples, per axis (command, feedback codes).

        The axes' channels are looked up at the first tick, once the procedure has set the scan
        list; without an axis's feedback in it there is no live view (the runner refuses the run).
        """
        dacs, where = [dac.index for dac, _ in session.profile.axes], []

        def preview(row: Sequence[int], scan: Scan) -> None:
            if not where:
                try:
                    where.append(feedback_columns(session))
                except BadValue:
                    return
            feedback = where[0]
            self.feed.preview([int(row[i]) for i in dacs], [int(scan.codes[k]) for k in feedback])

        return preview

    def _snapshot(self, read_dacs: bool = False) -> dict[str, Any]:
        """The rig's state, read on the rig thread (``read_dacs`` asks the node: only between runs)."""
        iface = self.session.iface  # type: ignore[union-attr]
        hb = iface.heartbeat
        out: dict[str, Any] = {
            "stamp": time.perf_counter(), "transport": self.transport, "url": iface.url or self.session.url,
            "rig": self.profile.name, **self._identity, "interval_s": iface.interval_s,
            "mode": iface.mode.name.lower(), "tick": iface.tick, "counters": iface.counters.as_dict(),
            "heartbeat_age_s": iface.heartbeat_age(),
        }
        if hb is not None:
            out.update(state=hb.state.name, fault_flags=hb.fault_flags, node_tick=hb.tick, overruns=hb.overruns,
                       errors=hb.errors)
        if not read_dacs:
            out["dac"] = None  # commanded by the run now: the read-back between runs is stale
        else:
            try:
                out["dac"] = list(iface.dac.read())
            except BenchError as exc:
                out["dac"] = None
                out["dac_error"] = str(exc)
        return out

    def _run(self, session: RigSession, request: RunRequest) -> None:
        spec, run, iface = request.spec, request.run, session.iface
        try:
            iface.clock.configure(run.interval or self.profile.sample_interval_s, run.mode)
            lockstep = run.mode == "lockstep"
            # A lockstep rig ticks only when asked: the console paces the asking (tui.pace);
            # either way each tick goes to the live view as it comes.
            paced = PacedInterface(iface, self.pacer if lockstep else None, preview=self._previewer(session))
            self.pacer.reset()
            run_session = dataclasses.replace(session, iface=paced, first_scan=iface.clock.start())
            handle = start_run(spec, request.options, run, run_session, on_cycle=self._on_cycle,
                               feed=lambda log: FeedLog(log, self.feed), console=True)
        except (BenchError, ValueError) as exc:
            self._end_refused(iface, f"{spec.name} not started: {exc}")
            return
        self.feed.snapshot = self._snapshot
        with self._lock:
            self._handle, self._log, self._last_t = handle, handle.runner.log, 0.0
            self._lockstep = lockstep
            if self._paused:
                self._hold(handle)
            if self._stop_pending:
                handle.stop()
            if self._estop_pending:
                handle.emergency_stop()
        self.feed.state("paused" if self._paused else "running")
        started = time.perf_counter()
        try:
            handle.run()
        finally:
            result = {**handle.runner.result(), "procedure": spec.name, "log": str(handle.out),
                      "wall_s": round(time.perf_counter() - started, 3)}
            with self._lock:
                self._handle, self._log = None, None
            self._stop_clock(iface)
            self.feed.snapshot = None
            self.feed.status(force=True, values=self._snapshot())  # the stopped clock, with the result
            with self._lock:
                self._busy = self._paused = False
            self.feed.finished(result)

    def _hold(self, handle: RunHandle) -> None:
        # Lockstep: the pacer holds before the next tick. Realtime: the runner at the boundary.
        if self._lockstep:
            self.pacer.hold()
        else:
            handle.pause()

    def _on_cycle(self, state: RunState, summary: dict[str, Any]) -> None:
        # Runs on the rig thread at the cycle boundary; a pending pause takes hold right after.
        self._last_t = summary["t"]
        with self._lock:
            paused = self._paused
        if paused:
            self.feed.state("paused")

    def _end_refused(self, iface: Any, message: str) -> None:
        self._stop_clock(iface)
        self.feed.event(_wall_event("error", message))
        with self._lock:
            self._busy = self._paused = False
        self.feed.finished({"verdict": "refused", "message": message})

    @staticmethod
    def _stop_clock(iface: Any) -> None:
        if iface.tick is None:
            return  # already stopped (an emergency stop stops it)
        try:
            iface.clock.stop()
        except BenchError:
            pass  # the node is gone: the next run or the rig panel will say so
