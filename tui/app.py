"""The operator console (SPEC §9): `bench` with no command, or `bench console`.

Layout: the rig panel and the motion panel on the left; on the right a tab per procedure of
the catalogue `bench.procedures.REGISTRY` (its validated settings form), the run controls, the live
cycle plots, the convergence plot with the cycle table, and the event log; the footer lists
the keys and the command palette (ctrl+p) finds every action.

The console holds no algorithm: a `tui.rig_link.RigLink` runs the same runner, procedures
and run log as `bench run`, on its own thread worker (the only thread that touches the
driver). The UI drains what the run produced five times a second (plots twice), whatever the
tick rate, and never waits for the rig. Python threads share one interpreter lock, so every
millisecond spent redrawing is a millisecond the bench loop waits: at 10 Hz a lockstep run
ran about twice as slow as headless, at these rates a few tens of per cent
(``tests/test_tui_perf.py`` measures it).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Sequence

from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Footer, Header, TabbedContent, TabPane
from textual.worker import Worker, WorkerState, get_current_worker

from bench.procedures import spec, specs
from bench.procedures.spec import ProcedureSpec
from bench.start import run_settings
from drivers.errors import BadValue, BenchError
from tui.connect import ConnectScreen
from tui.convergence import ConvergenceView
from tui.cycle_table import CycleTable
from tui.event_log import EventLog
from tui.feed import Batch
from tui.live_view import LiveView
from tui.motion_panel import MotionPanel
from tui.pace import PACES, pace_label
from tui.procedure_form import ProcedureForm
from tui.results import ResultsPanel
from tui.rig_link import RigLink, RunRequest
from tui.rig_panel import RigPanel
from tui.run_controls import RunControls
from tui.units import ErrorUnits

REFRESH_S = 0.2
"""How often the screen takes what the rig thread produced, s (SPEC §9: at most 10 Hz)."""
PLOT_PERIOD_S = 0.5
"""The live plots redraw at most this often, s."""
GIL_SWITCH_S = 0.0005
"""The interpreter's thread switch interval while the console runs, s (see `BenchConsole.on_mount`)."""
_NOT_CONNECTED = ("connecting", "closed")
NARROW_BELOW = 130
"""Columns below which the side panels fold away, so tabs, controls and the live view keep the width."""
SHORT_BELOW = 40
"""Rows below which the event log and the secondary plots fold away."""


class BenchConsole(App):
    """The operator console on one rig.

    Args:
        rig: profile name or path.
        transport: transport URL (bare ``"virtual"``: the embedded rig).
        seed: seed of the embedded rig's noise and faults.
        node: node id 1..15.
        faults: fault specs armed on the embedded rig.
        plant_params: ``KEY=VALUE`` overrides of the embedded rig's plant.
        procedures: the procedures offered (default: every `bench run` procedure).
    """

    TITLE = "hil-bench"
    CSS = """
    #side { width: 46; }
    #main { width: 1fr; }
    #procedures { height: 12; }
    #views { height: 1fr; }
    #history { width: 1fr; }
    Screen.-narrow #side { display: none; }
    Screen.-narrow.-side-open #side { display: block; width: 40; }
    Screen.-narrow.-side-open #history { display: none; }
    Screen.-wide.-side-open #side { display: none; }
    Screen.-narrow #history { width: 34; }
    Screen.-narrow RunControls Button { width: auto; min-width: 10; }
    Screen.-short #procedures { height: 8; }
    Screen.-short #events { display: none; }
    Screen.-short LiveView .error { display: none; }
    Screen.-short ConvergenceView { display: none; }
    Screen.-narrow ResultsPanel #result-plots { display: none; }
    """
    HORIZONTAL_BREAKPOINTS = [(0, "-narrow"), (NARROW_BELOW, "-wide")]
    """Below `NARROW_BELOW` columns the rig and motion panels fold away (F3 toggles them either way)."""
    VERTICAL_BREAKPOINTS = [(0, "-short"), (SHORT_BELOW, "-tall")]
    """Below `SHORT_BELOW` rows the event log, error plots and convergence plot fold away."""
    BINDINGS = [
        Binding("f2", "next_tab", "Next tab", priority=True),
        Binding("shift+f2", "previous_tab", "Previous tab", show=False, priority=True),
        Binding("f5", "start_run", "Start", priority=True),
        Binding("f6", "toggle_pause", "Pause", priority=True),
        Binding("f7", "stop_run", "Stop", priority=True),
        Binding("f8", "emergency_stop", "E-STOP", priority=True),
        Binding("f4", "next_pace", "Pace", priority=True),
        Binding("f3", "toggle_panels", "Panels", priority=True),
        Binding("f9", "toggle_units", "Units/codes", priority=True),
        Binding("ctrl+o", "connect", "Connect", priority=True),
        Binding("ctrl+q", "quit", "Quit", priority=True),
    ]

    def __init__(self, rig: str = "demo", transport: str = "virtual", seed: int = 0, node: int = 1,
                 faults: Iterable[str] = (), plant_params: Iterable[str] = (),
                 procedures: Sequence[ProcedureSpec] | None = None) -> None:
        super().__init__()
        self.link = RigLink(rig, transport, seed=seed, node=node, faults=faults, plant_params=plant_params)
        """The rig connection and its thread's work."""
        self.procedures = list(specs() if procedures is None else procedures)
        """The procedures, one tab each."""
        self.run_state = "connecting"
        """What the rig thread last said it is doing."""
        self.last_result: dict | None = None
        """The result of the newest run that ended."""
        self.cycles_seen = 0
        """Cycle summaries shown for the current run."""
        self.run_cycles: list[dict] = []
        """The current (or newest) run's cycle summaries, for its results panel."""
        self._rig_worker: Worker | None = None
        self._reconnecting = False
        self._quitting = False
        self._switch_interval = sys.getswitchinterval()
        self._samples: tuple[int, list] | None = None
        self._plots_stale, self._plots_due = False, 0.0
        self.sub_title = f"{self.link.profile.name} via {transport}"

    # --- layout ---------------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        """Header; rig and motion panels; procedure tabs, controls, live views, events; footer."""
        axes = [dac.name for dac, _ in self.link.profile.axes]
        yield Header()
        with Horizontal():
            with Vertical(id="side"):
                yield RigPanel(id="rig-panel")
                yield MotionPanel(self.link.profile, self.link.profile.default_motion, id="motion-panel")
            with Vertical(id="main"):
                with TabbedContent(id="procedures"):
                    for spec in self.procedures[:1]:
                        with TabPane(spec.name, id=f"tab-{spec.name}"):
                            yield ProcedureForm(spec, self.link.profile, id=f"form-{spec.name}")
                    for spec in self.procedures[1:]:
                        yield TabPane(spec.name, id=f"tab-{spec.name}")  # its form comes when first shown
                yield RunControls(id="controls")
                with Horizontal(id="views"):
                    yield LiveView(list(self.link.profile.axes), id="live")
                    with Vertical(id="history"):
                        yield ResultsPanel(axes, id="results")
                        yield ConvergenceView(axes, id="convergence")
                        yield CycleTable(id="cycles")
                yield EventLog(id="events")
        yield Footer()

    def on_mount(self) -> None:
        """Open the rig on its thread worker and start the 10 Hz refresh."""
        # The rig thread and the embedded node hand each tick to each other; with the default
        # 5 ms GIL switch interval every redraw holds that ping-pong up by whole intervals.
        # A short interval lets the bench loop in between the UI's rendering steps.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(GIL_SWITCH_S)
        self._rig_worker = self.run_worker(self._serve_rig, name="rig", group="rig", thread=True,
                                           exit_on_error=False)
        self.set_interval(REFRESH_S, self.refresh_from_rig)

    def _serve_rig(self) -> None:
        self.link.serve(get_current_worker().cancelled_event)

    @property
    def form(self) -> ProcedureForm | None:
        """The form of the procedure tab in front (None until it is built)."""
        active = self.query_one("#procedures", TabbedContent).active
        forms = self.query(f"#form-{active.removeprefix('tab-')}").results(ProcedureForm)
        return next(forms, None)

    # --- what the rig thread produced -----------------------------------------------------------
    def refresh_from_rig(self) -> None:
        """Show everything that arrived since the last refresh (called every `REFRESH_S`)."""
        if not self.is_running or self._reconnecting:
            return  # a last timer tick while the app shuts down, or the screen being rebuilt
        batch = self.link.feed.take()
        self._show(batch)
        self._update_controls()

    def _show(self, batch: Batch) -> None:
        events = self.query_one(EventLog)
        for event in batch.events:
            events.add_event(event)
        if batch.cycles:
            self.cycles_seen += len(batch.cycles)
            self.run_cycles += batch.cycles
            self.query_one(CycleTable).add_cycles(batch.cycles)
            self.query_one(ConvergenceView).add_cycles(batch.cycles)
            self._plots_stale = True
        for model in batch.models[-1:]:
            self.query_one(ConvergenceView).show_model(model)
        if batch.samples:
            self._samples = (batch.sample_cycle, batch.samples)
            self._plots_stale = True
        now = time.monotonic()
        if self._plots_stale and (now >= self._plots_due or batch.result is not None):
            # Plots are the costliest redraw, and every ms the UI holds the GIL is a ms the
            # bench loop waits, so they follow the data at a few hertz only.
            self._plots_stale, self._plots_due = False, now + PLOT_PERIOD_S
            self.query_one(ConvergenceView).redraw()
            if self._samples is not None:
                self.query_one(LiveView).show_samples(*self._samples)
        if batch.status is not None:
            self.query_one(RigPanel).show_status(batch.status)
        if batch.state is not None:
            self.run_state = batch.state
        if batch.result is not None:
            self.last_result = batch.result
            self.query_one(ResultsPanel).show(batch.result, self.run_cycles)
            verdict = batch.result.get("verdict")
            text = (f"{batch.result.get('procedure', 'run')}: {verdict}, {batch.result.get('cycles', 0)} cycles"
                    + (f", log {batch.result['log']}" if "log" in batch.result else ""))
            events.add_event({"kind": "result", "message": text})
            for missed in batch.result.get("placed_not_armed", ()):
                events.add_event({"kind": "warning", "message": f"fault not armed: {missed}"})
            passed = verdict in spec(batch.result["procedure"]).success_words if "procedure" in batch.result else False
            self.notify(text, severity="information" if passed else "warning")

    def _update_controls(self) -> None:
        detail = f"cycle {self.cycles_seen}" if self.link.busy else ""
        detail = f"pace {pace_label(self.link.pacer.pace)}  {detail}".rstrip()
        if not self.link.busy and self.last_result is not None:
            detail += f"  last: {self.last_result.get('verdict')}  {self.last_result.get('log', '')}"
        connected = self.run_state not in _NOT_CONNECTED
        form = self.form
        self.query_one(RunControls).show(self.run_state, self.link.busy, self.link.paused,
                                         connected and form is not None and form.valid, detail)

    def on_procedure_form_validity(self, message: ProcedureForm.Validity) -> None:
        """A form turned valid or invalid: enable or disable Start at once."""
        self._update_controls()

    def on_tabbed_content_tab_activated(self, message: TabbedContent.TabActivated) -> None:
        """Another procedure in front: build its form the first time, and Start follows its validity.

        Forms are built on first use because a long form is hundreds of widgets, and styling
        them all at start-up would keep the operator waiting for tabs they may never open.
        """
        pane = message.pane
        if not pane.query(ProcedureForm):
            name = (pane.id or "").removeprefix("tab-")
            spec = next((s for s in self.procedures if s.name == name), None)
            if spec is not None:
                pane.mount(ProcedureForm(spec, self.link.profile, id=f"form-{spec.name}"))
        self._update_controls()

    def on_worker_state_changed(self, message: Worker.StateChanged) -> None:
        """The rig thread ended: say why, and finish quitting if that was asked."""
        if message.worker is not self._rig_worker or not message.worker.is_finished or self._reconnecting:
            return
        if message.state == WorkerState.ERROR:
            error = message.worker.error
            self.query_one(EventLog).add_event({"kind": "error", "message": f"rig thread failed: {error}"})
        self.refresh_from_rig()
        if self._quitting:
            self.exit()

    # --- actions --------------------------------------------------------------------------------
    def action_start_run(self) -> None:
        """Start the procedure in front with its form's values and the loaded motion."""
        form = self.form
        if form is None:  # the tab in front is still building its form
            self.notify("the form is still being built: press F5 again", severity="warning")
            return
        if self.link.busy:
            self.notify("a run is already on", severity="warning")
            return
        if self.run_state in _NOT_CONNECTED:
            self.notify("the rig is not connected", severity="error")
            return
        if not form.valid:
            self.notify("fix the form first: " + "; ".join(form.errors.values()), severity="error")
            return
        motion = self.query_one(MotionPanel)
        link = self.link
        given = {"rig": link.rig, "transport": link.transport, "seed": link.seed, "node": link.node,
                 "fault": list(link.faults), "plant_param": list(link.plant_params)}
        if motion.motion_arg and form.spec.plays_motion:  # identify, selftune and sweep make their own signals
            given.update(motion=motion.motion_arg, param=list(motion.param_args))
        try:
            values = form.values()
            run = run_settings({**given, **values}, form.spec)
        except BadValue as exc:
            self.notify(str(exc), severity="error")
            return
        self.cycles_seen, self._samples, self.run_cycles = 0, None, []
        self.query_one(ResultsPanel).hide()
        units = ErrorUnits.of(link.profile.axes, form.spec.error_fields, self.query_one(LiveView).in_units)
        self.query_one(CycleTable).reset(units)
        self.query_one(ConvergenceView).reset(units)
        own = {f.dest: values[f.dest] for f in form.fields if f.own}
        if link.start(RunRequest(form.spec, own, run)):
            self.run_state = "starting"
        self._update_controls()

    def action_toggle_pause(self) -> None:
        """Pause at the next cycle boundary, or resume."""
        if self.link.paused:
            self.link.resume()
        else:
            self.link.pause()

    def action_stop_run(self) -> None:
        """Stop at the end of the current cycle."""
        self.link.stop()

    def action_emergency_stop(self) -> None:
        """Stop now: DACs to safe codes, clock stopped, logged."""
        self.link.emergency_stop()

    def action_load_motion(self) -> None:
        """Load the motion named in the motion panel."""
        self.query_one(MotionPanel).action_load_motion()

    def action_next_tab(self, step: int = 1) -> None:
        """Bring the next procedure's tab to the front (``step`` -1: the previous one)."""
        tabs = self.query_one("#procedures", TabbedContent)
        names = [f"tab-{spec.name}" for spec in self.procedures]
        here = names.index(tabs.active) if tabs.active in names else 0
        tabs.active = names[(here + step) % len(names)]

    def action_previous_tab(self) -> None:
        """Bring the previous procedure's tab to the front."""
        self.action_next_tab(-1)

    def action_connect(self) -> None:
        """Ask for another rig or transport, then reconnect (between runs only)."""
        if self.link.busy:
            self.notify("a run is on: stop it before connecting to another rig", severity="warning")
            return
        self.push_screen(ConnectScreen(self.link.rig, self.link.transport), self._reconnect)

    async def _reconnect(self, choice: tuple[str, str] | None) -> None:
        """Close the rig, open ``choice`` (rig, transport) and rebuild the screen for its axes and defaults."""
        if choice is None or self.link.busy:
            return
        rig, transport = choice
        old = self.link
        same_rig = rig == old.rig
        try:
            # Faults and plant overrides were given for the old rig: they stay only on the same one.
            link = RigLink(rig, transport, seed=old.seed, node=old.node, faults=old.faults if same_rig else (),
                           plant_params=old.plant_params if same_rig else ())
        except BenchError as exc:
            self.notify(f"cannot connect: {exc}", severity="error")
            return
        link.pacer.set_pace(old.pacer.pace)
        self._reconnecting = True
        try:
            old.shutdown()
            if self._rig_worker is not None:
                await self._rig_worker.wait()
            self.link, self.run_state, self.last_result = link, "connecting", None
            self.cycles_seen, self.run_cycles, self._samples = 0, [], None
            self.sub_title = f"{link.profile.name} via {transport}"
            await self.recompose()
        finally:
            self._reconnecting = False
        self._rig_worker = self.run_worker(self._serve_rig, name="rig", group="rig", thread=True,
                                           exit_on_error=False)

    def action_next_pace(self) -> None:
        """Step the pace of lockstep runs: as fast as possible, real time, 2×, 5×, 10×."""
        paces = list(PACES)
        here = paces.index(self.link.pacer.pace) if self.link.pacer.pace in paces else 0
        self.set_pace(paces[(here + 1) % len(paces)])

    def set_pace(self, pace: float | None) -> None:
        """Set the pace of lockstep runs (None: as fast as possible); it applies from the next tick."""
        self.link.pacer.set_pace(pace)
        self.notify(f"pace: {pace_label(pace)}")
        self._update_controls()

    def action_toggle_units(self) -> None:
        """Live traces, error columns and the error per cycle in engineering units (the profile's
        calibrations) or in codes."""
        live = self.query_one(LiveView)
        live.toggle_units()
        self.query_one(CycleTable).show_units(live.in_units)
        self.query_one(ConvergenceView).show_units(live.in_units)
        self.notify("traces and errors in " + ("engineering units" if live.in_units else "codes"))

    def action_toggle_panels(self) -> None:
        """Show or fold the rig and motion panels (on a narrow screen they start folded)."""
        self.screen.toggle_class("-side-open")

    def action_show_procedure(self, name: str) -> None:
        """Bring a procedure's tab to the front."""
        self.query_one("#procedures", TabbedContent).active = f"tab-{name}"

    async def action_quit(self) -> None:
        """Stop any run at its cycle boundary, close the rig, then exit; again: emergency stop first."""
        if self._rig_worker is None or self._rig_worker.is_finished:
            self.exit()
            return
        if self._quitting:
            self.link.emergency_stop()
            return
        self._quitting = True
        if self.link.busy:
            self.notify("stopping the run at the cycle boundary, then quitting (ctrl+q again: emergency stop)")
        self.link.shutdown()

    def on_unmount(self) -> None:
        """Leaving by any other way: stop a run now and let the rig thread close the rig."""
        if self.link.busy:
            self.link.emergency_stop()
        self.link.shutdown()
        sys.setswitchinterval(self._switch_interval)

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        """The palette: every run action, motion loading, and a jump to each procedure's tab."""
        yield from super().get_system_commands(screen)
        yield SystemCommand("Start run", "Start the procedure in front (F5)", self.action_start_run)
        yield SystemCommand("Pause / resume run", "Hold at the next cycle boundary, or go on (F6)",
                            self.action_toggle_pause)
        yield SystemCommand("Stop run", "Stop at the end of the current cycle (F7)", self.action_stop_run)
        yield SystemCommand("Emergency stop", "DACs to safe codes and the clock stopped now (F8)",
                            self.action_emergency_stop)
        yield SystemCommand("Connect to a rig…", "Change the rig profile or the transport (ctrl+o)",
                            self.action_connect)
        yield SystemCommand("Units / codes", "Live traces and errors in engineering units or in codes (F9)",
                            self.action_toggle_units)
        yield SystemCommand("Load motion", "Load the motion named in the motion panel", self.action_load_motion)
        for pace in PACES:
            yield SystemCommand(f"Pace: {pace_label(pace)}", "Pace of lockstep runs (F4 steps through them)",
                                lambda pace=pace: self.set_pace(pace))
        for spec in self.procedures:
            yield SystemCommand(f"Procedure: {spec.name}", spec.help,
                                lambda name=spec.name: self.action_show_procedure(name))


def run_console(rig: str = "demo", transport: str = "virtual", seed: int = 0, node: int = 1,
                fault: Iterable[str] = (), plant_param: Iterable[str] = ()) -> int:
    """Run the console until the operator quits; bare ``bench`` opens it on the embedded demo rig.

    Args:
        rig, transport, seed, node, fault, plant_param: the connection settings
            (`bench.start.RunSettings`, as ``bench console`` takes them).

    Returns:
        0 after a normal quit, 2 when the rig profile cannot be used.
    """
    try:
        app = BenchConsole(rig=rig, transport=transport, seed=seed, node=node, faults=fault,
                           plant_params=plant_param)
    except BenchError as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    app.run()
    return app.return_code or 0
