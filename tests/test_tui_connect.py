"""Changing the rig from the console: the connect dialog (ctrl+o) closes the rig and opens another."""

from __future__ import annotations

import asyncio
import time

import pytest

from textual.widgets import Input, Static

from tui.app import BenchConsole
from tui.connect import ConnectScreen
from tui.live_view import LiveView
from tui.rig_panel import RigPanel


GIVE_UP_S = 120.0
"""Only catches a broken console (it never times anything): switching rigs opens a new embedded
node and plant, which took over 30 s once in a clean-clone CI run on this 2-core machine."""


async def until(pilot, condition, what: str) -> None:
    give_up = time.monotonic() + GIVE_UP_S
    while not condition():
        assert time.monotonic() < give_up, (f"gave up waiting for {what}: screen {type(pilot.app.screen).__name__}, "
                                            f"rig {pilot.app.link.rig}, state {pilot.app.run_state}, notices "
                                            f"{[n.message for n in pilot.app._notifications]}")
        await pilot.pause(0.02)


def test_connect_dialog_moves_the_console_from_demo_to_robot():
    app = BenchConsole(rig="demo")
    seen = {}

    def connected(rig: str):
        return lambda: (app.run_state == "idle" and app.query_one(RigPanel).status.get("rig") == rig)

    async def main() -> None:
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, connected("demo"), "demo to connect")
            await pilot.press("ctrl+o")
            await until(pilot, lambda: isinstance(app.screen, ConnectScreen), "the dialog")
            app.screen.query_one("#connect-rig", Input).value = "no-such-rig"
            await pilot.click("#connect-ok")
            await pilot.pause()
            seen["error"] = str(app.screen.query_one("#connect-error", Static).render())
            # Enter in the field, not a second click: Textual's Button ignores a click during
            # the 0.2 s press effect of the one before (`-active`), so on a quick run the second
            # click did nothing and the dialog stayed up with the first error (this test's
            # failures in the full suite, seen with the screen and the button's state printed).
            field = app.screen.query_one("#connect-rig", Input)
            field.value = "robot"
            field.focus()
            await pilot.press("enter")
            await until(pilot, connected("robot"), "robot to connect")
            seen["axes"] = [dac.name for dac, _ in app.query_one(LiveView).axes]
            app.action_show_procedure("selftune")
            await until(pilot, lambda: bool(app.query("#opt-selftune-amplitude")), "the selftune form")
            seen["amplitude"] = app.query_one("#opt-selftune-amplitude", Input).value  # the robot's default
            await pilot.press("ctrl+q")

    asyncio.run(main())
    assert "no-such-rig" in seen["error"]
    assert seen["axes"] == ["swing", "vertical", "horizontal"] and app.sub_title == "robot via virtual"
    assert seen["amplitude"] == "0.05"
