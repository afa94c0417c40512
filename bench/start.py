"""Starting a run: the one way `bench run`, the console and the soak start a procedure.

`RunSettings` are the settings every run takes (how the rig is reached, the motion, the run
itself), declared once with `bench.procedures.spec.setting` as a procedure's own settings
are. `start_run` builds the procedure for an open rig, checks everything, then opens the run
log, and returns a `RunHandle`: the caller drives it (`RunHandle.run` on its own thread;
`stop`, `pause`, `emergency_stop` from any thread) or watches its state.
"""

from __future__ import annotations

import dataclasses
import platform
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from bench.fault_placement import MAX_CYCLE, split_faults
from bench.files import check_input_file, check_output_path
from bench.motion import parse_params
from bench.procedures.base import HasInputs, HasOutput, Procedure
from bench.procedures.spec import ProcedureSpec, make_settings, number, path, setting, text_value
from bench.runner import RunOptions, Runner, RunState
from bench.session import RigSession, open_rig
from bench.sinks import OutputSaver, RunRecord
from drivers.errors import BadValue
from drivers.transports import schemes
from logs.writer import RunLog

_TRANSPORT_EXAMPLES = {
    "virtual": "virtual (the embedded rig, default) or virtual:CH",
    "socketcan": "socketcan:IF",
    "udp_multicast": "udp_multicast:GROUP",
    "gpib": "gpib:socket://HOST:PORT?addr=N or gpib:DEVICE?addr=N",
}
TRANSPORT_HELP = "transport URL: " + ", ".join(_TRANSPORT_EXAMPLES.get(s, f"{s}:…") for s in schemes())
"""The help of ``--transport``: every scheme the drivers know, with the form of its URL."""
_RIG = "rig and run"


@dataclass
class RunSettings:
    """The settings every run takes, whatever the procedure (``bench run NAME``'s common options)."""

    rig: str = setting("demo", "rig profile name or path to a .toml profile", scope="connection", group=_RIG)
    transport: str = setting("virtual", TRANSPORT_HELP, scope="connection", group=_RIG)
    node: int = setting(1, "node id", min=1, max=15, scope="connection", group=_RIG)
    mode: str = setting("lockstep", "clock mode", choices=("lockstep", "realtime"), scope="run", group=_RIG)
    interval: float | None = setting(None, "sample interval", unit="s", parse=number, default_text="the profile's",
                                     scope="run", group=_RIG, min=0.0001, max=10)
    seed: int = setting(0, "seed of the embedded rig's noise and faults", min=0, scope="connection", group=_RIG,
                        max=2**32 - 1)
    fault: list[str] = setting([], "arm a fault on the embedded rig, e.g. mux-slip:rate=0.01, or place it at a row "
                               "of a cycle of every run, e.g. valve-stick:cycle=4,row=35,ticks=30 (repeatable)",
                               parse=text_value, repeat=True, metavar="SPEC", scope="connection", group=_RIG)
    motion: str | None = setting(None, "shipped motion name or path to a motion .toml", parse=text_value,
                                 scope="motion", group=_RIG)
    param: list[str] = setting([], "set a motion parameter, e.g. rise=1.5 (repeatable)", parse=text_value,
                               repeat=True, metavar="NAME=VALUE", scope="motion", group=_RIG)
    plant_param: list[str] = setting([], "override a [plant] key of the embedded rig's profile, e.g. "
                                     "payload_kg=16.2 or axis2.mass_kg=40 (repeatable)", parse=text_value,
                                     repeat=True, metavar="KEY=VALUE", scope="connection", group=_RIG)
    allow_beyond_limits: bool = setting(False, "run a motion or table beyond the profile's code range, velocity or "
                                        "acceleration limits (refused otherwise); what it breaks is logged",
                                        scope="run", group=_RIG)
    window: int = setting(8, "DAC frames in flight when streaming", min=1, scope="run", group=_RIG, max=1024)
    max_cycles: int = setting(1000, "hard cap on cycles attempted", min=1, scope="run", group=_RIG, max=MAX_CYCLE)
    max_repeats: int = setting(5, "spoiled cycles in a row before the run stops as a fault", min=0, max=1000,
                               scope="run", group=_RIG)
    max_spoiled_pct: float = setting(5.0, "share of a cycle's samples a slip, lost frame or spike may spoil before "
                                     "the cycle is repeated (play and learn keep it with those samples marked)",
                                     unit="%", min=0, max=100, scope="run", group=_RIG)
    out: Path | None = setting(None, "log file", parse=path, default_text="runs/<time>-<procedure>-<rig>.mcap",
                               scope="run", group=_RIG)


def run_settings(values: Mapping[str, Any], spec: ProcedureSpec | None = None) -> RunSettings:
    """`RunSettings` from the values given, the rest at ``spec``'s run defaults or the common ones."""
    return make_settings(RunSettings, values, spec.run_defaults if spec else None)


def parse_plant_params(items: list[str]) -> dict[str, Any]:
    """``["payload_kg=16.2", "axis2.mass_kg=40"]`` → ``{"payload_kg": 16.2, "axis2": {"mass_kg": 40.0}}``.

    Values are TOML values (numbers, true/false, quoted strings), so they type-check exactly as
    the same keys in a profile file would.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise BadValue("--plant-param", item, "KEY=VALUE, e.g. payload_kg=16.2")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise BadValue(f"--plant-param {key}", text, "a TOML value: a number, true/false or a quoted string") from None
        *parts, leaf = key.strip().split(".")
        table = out
        for part in parts:
            table = table.setdefault(part, {})
        table[leaf] = value
    return out


def check_run_settings(run: RunSettings) -> None:
    """Refuse bad motion parameters, plant overrides, fault specs and log paths before a rig is opened."""
    parse_params(run.param)
    parse_plant_params(run.plant_param)
    split_faults(run.fault)
    for option, name in (("--rig", run.rig), ("--motion", run.motion)):
        # A name is a shipped file; text naming a file (or a .toml) is that file (as the loaders read it).
        if name is not None and (Path(name).suffix == ".toml" or Path(name).exists()):
            check_input_file(option, Path(name))
    if run.out is not None:
        check_output_path("--out", run.out)


def check_files(spec: ProcedureSpec, options: Any) -> None:
    """Refuse ``options``' input files (a table to play) and its output file unless they can be used."""
    for field in spec.fields():
        value = getattr(options, field.name)
        if isinstance(value, Path):
            if field.name == spec.saves:
                check_output_path(field.flag, value)
            else:
                check_input_file(field.flag, value)


@contextmanager
def open_run_rig(run: RunSettings) -> Iterator[RigSession]:
    """The rig ``run`` names, opened, configured and ticking (`bench.session.open_rig`)."""
    armed, _ = split_faults(run.fault)
    with open_rig(run.rig, run.transport, seed=run.seed, mode=run.mode, interval_s=run.interval, faults=armed,
                  node=run.node, plant_params=parse_plant_params(run.plant_param)) as session:
        yield session


def default_log_path(procedure_name: str, rig: str) -> Path:
    """``runs/<UTC time>-<procedure>-<rig>.mcap``."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path("runs") / f"{stamp}-{procedure_name}-{Path(rig).stem}.mcap"


def versions() -> dict[str, str]:
    """Versions of what shaped the run."""
    out = {"python": platform.python_version()}
    for dist in ("hil-bench", "python-can", "cantools", "mcap", "numpy", "scipy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def run_metadata(spec: ProcedureSpec, options: Any, run: RunSettings, session: RigSession,
                 **extra: Any) -> dict[str, Any]:
    """The log's ``run`` record: procedure, rig, transport, every setting, seed, versions."""
    values = {**dataclasses.asdict(run), **dataclasses.asdict(options)}
    parameters = {k: (str(v) if isinstance(v, Path) else v) for k, v in values.items()}
    if run.allow_beyond_limits:
        parameters["beyond_limits"] = list(session.beyond_limits)  # what the run was let past
    return {"procedure": spec.name, "rig": session.profile.name, "transport": run.transport,
            "parameters": parameters, "seed": run.seed, "versions": versions(), "mode": run.mode,
            "interval_s": session.iface.interval_s, **extra}


class RunHandle:
    """A started run: drive it with `run`, steer it from any thread, read its state.

    Attributes:
        spec, options, run_settings: what was started.
        procedure: the procedure built for the rig.
        runner: the runner driving it.
        log: the run's MCAP log (open until `run` returns).
        out: the log's path.
        interrupted: `run` ended on Ctrl-C or SIGTERM.
    """

    def __init__(self, spec: ProcedureSpec, options: Any, run: RunSettings, procedure: Procedure, runner: Runner,
                 log: RunLog, out: Path) -> None:
        self.spec, self.options, self.run_settings = spec, options, run
        self.procedure, self.runner, self.log, self.out = procedure, runner, log, out
        self.interrupted = False

    @property
    def state(self) -> RunState:
        """What the runner has done so far."""
        return self.runner.state

    def stop(self) -> None:
        """Stop at the end of the current cycle."""
        self.runner.request_stop()

    def pause(self) -> None:
        """Hold at the next cycle boundary until `resume`."""
        self.runner.pause()

    def resume(self) -> None:
        """Continue after `pause`."""
        self.runner.resume()

    def emergency_stop(self) -> None:
        """Stop now: DACs to safe codes, clock stopped, logged."""
        self.runner.emergency_stop()

    def run(self) -> dict[str, Any]:
        """Run to the end and finish the log, whatever happens; returns the run's result.

        Ctrl-C (or SIGTERM turned into it) ends the run with verdict ``interrupted``;
        `interrupted` says so.
        """
        record = self.runner.log
        assert record is not None  # start_run set it
        try:
            if isinstance(self.procedure, HasInputs):
                for attachment in self.procedure.attachments():
                    record.attach(*attachment)
            try:
                self.runner.run()
            except KeyboardInterrupt:
                self.interrupted = True
                self.runner.state.verdict = "interrupted"
        finally:
            result = self.runner.result()
            try:
                # What the run produced (a tuned table, a model), as it stands at the end.
                output = self.procedure.output() if isinstance(self.procedure, HasOutput) else None
                if output is not None:
                    record.attach(*output)
            finally:
                self.log.close(result=result)
        return result


def start_run(spec: ProcedureSpec, options: Any, run: RunSettings, session: RigSession, *,
              on_cycle: Callable[[RunState, dict[str, Any]], None] | None = None,
              feed: Callable[[RunLog], RunRecord] | None = None, **metadata: Any) -> RunHandle:
    """Build ``spec``'s procedure on the open rig, check it, open its log; the run waits for `RunHandle.run`.

    Args:
        spec: the procedure.
        options: its Settings (a ``spec.settings`` instance), or a mapping of the values given
            (the rest take their defaults on this rig).
        run: the common settings.
        session: the open, ticking rig.
        on_cycle: called on the run's thread after every cycle with (state, summary).
        feed: wraps the run log in what the runner records to (the console's feed), or None.
        metadata: more fields of the log's ``run`` record (``console=True``).

    Raises:
        BadValue: a setting the rig cannot take, a bad scan list or placed fault; nothing
            was logged.
    """
    if isinstance(options, Mapping):
        options = spec.make_settings(options, rig=session.profile)
    check_run_settings(run)
    check_files(spec, options)
    saves = getattr(options, spec.saves) if spec.saves else None
    _, placed = split_faults(run.fault)
    session.beyond_limits = []
    procedure = spec.build(options, run, session)
    # The runner checks its inputs (the scan list, placed faults) before a log file exists.
    runner = Runner(session, procedure, None, RunOptions(max_cycles=run.max_cycles, window=run.window,
                                                         max_repeats=run.max_repeats,
                                                         max_spoiled_pct=run.max_spoiled_pct,
                                                         cycle_faults=tuple(placed)),
                    on_cycle=on_cycle, outputs=[OutputSaver(saves)] if saves is not None else [])
    out = run.out or default_log_path(spec.name, run.rig)
    log = RunLog(out, run=run_metadata(spec, options, run, session, **metadata))
    runner.log = feed(log) if feed is not None else log
    for broken in session.beyond_limits:
        runner.log.event({"t": 0.0, "kind": "beyond-limits", "message": broken, "data": {}})
    return RunHandle(spec, options, run, procedure, runner, log, out)
