"""A lockstep learn run in the console at real-time pace, paused mid-cycle and resumed.

The pace and the hold act before each tick's DAC frame (`tui.pace.PacedInterface`), so a
paused lockstep run stands still inside a cycle; the log shows the hold fell inside one and
the run then went on to its result with every cycle good.
"""

from __future__ import annotations

import asyncio
import json
import time

from mcap.reader import make_reader
from textual.widgets import Input, TabbedContent

from tui.app import BenchConsole
from tui.live_view import LiveView
from tui.pace import pace_label
from tui.results import ResultsPanel
from tui.rig_panel import RigPanel

GIVE_UP_S = 60.0


async def until(pilot, condition, what: str) -> None:
    """Let the app run until ``condition()`` holds; the bound only catches a broken console."""
    give_up = time.monotonic() + GIVE_UP_S
    while not condition():
        assert time.monotonic() < give_up, f"gave up waiting for {what}"
        await pilot.pause(0.02)


def test_learn_at_real_time_pace_pauses_mid_cycle_and_resumes(tmp_path):
    log = tmp_path / "learn.mcap"
    app = BenchConsole(rig="demo", seed=3)
    seen: dict = {}

    async def main() -> None:
        async with app.run_test(size=(200, 50)) as pilot:
            await until(pilot, lambda: app.run_state == "idle" and "state" in app.query_one(RigPanel).status,
                        "the rig to connect")
            await pilot.press("f2")  # play → learn
            await until(pilot, lambda: app.form is not None and app.form.spec.name == "learn", "the learn form")
            await pilot.pause()
            app.query_one("#opt-learn-learn-cycles", Input).value = "2"
            app.query_one("#opt-learn-out", Input).value = str(log)
            await pilot.press("f4")  # as fast as possible → real time
            assert pace_label(app.link.pacer.pace) == "real time"
            await pilot.pause()
            await pilot.press("f5")
            await until(pilot, lambda: app.cycles_seen >= 1, "a first cycle")
            # Ticks go out one by one at real time: pause some 50 ticks (0.5 s) into the next cycle.
            into_cycle = lambda: app.link.pacer.ticks - sum(c["ticks"] for c in app.run_cycles)  # noqa: E731
            await until(pilot, lambda: into_cycle() >= 50, "half a second into the second cycle")
            await pilot.press("f6")
            await until(pilot, lambda: app.run_state == "paused", "the hold to take effect")
            ticks = app.link.pacer.ticks
            held_rows = app.cycles_seen
            await pilot.pause(0.3)  # held: no tick goes out, no cycle ends
            seen["still"] = (app.link.pacer.ticks == ticks, app.cycles_seen == held_rows)
            # The live plot shows the cycle under way up to the held tick, not the last finished one.
            live, under_way = app.query_one(LiveView), app.run_cycles[-1]["cycle"] + 1
            await until(pilot, lambda: live.cycle == under_way and live.shown_ticks >= 40,
                        "the held cycle's ticks on the live plot")
            seen["live"] = (live.shown_ticks, into_cycle())
            seen["held_at"] = app.link.pacer.held_at
            await pilot.press("f6")
            await until(pilot, lambda: app.last_result is not None, "the run to end")
            await pilot.pause()
            panel = app.query_one(ResultsPanel)
            seen["result_shown"] = panel.has_class("-shown") and panel.figures.lines[0].startswith("learn: ")
            await pilot.press("ctrl+q")

    asyncio.run(main())
    assert seen["still"] == (True, True)
    shown, held_at = seen["live"]
    # Every tick of the held cycle whose scan was read is on the plot: all those sent but the
    # few frames in flight (the stream keeps up to --window, 8, ahead; the hold stops it there).
    assert 0 <= held_at - shown <= 8
    assert seen["result_shown"]
    result = app.last_result
    assert result["procedure"] == "learn" and result["verdict"] in ("tuned", "converged-above-bounds", "not-converged")
    # At real time a 2.5 s cycle takes about 2.5 s of wall time: the run took at least its
    # simulated length (a lower bound only, never a timing assertion the other way).
    assert result["wall_s"] >= result["ticks"] * 0.01 * 0.9
    with open(log, "rb") as f:
        messages = [(c.topic, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()]
    cycles = [m for t, m in messages if t == "/bench/cycle"]
    held_at = seen["held_at"]
    inside = [c for c in cycles if c["first_tick"] < held_at < c["first_tick"] + c["ticks"]]
    assert len(inside) == 1, (held_at, [(c["first_tick"], c["ticks"]) for c in cycles])
    assert all(c["verdict"] != "repeat" for c in cycles)
    kinds = [m["kind"] for t, m in messages if t == "/bench/event"]
    assert {"pause", "resume"} <= set(kinds)
