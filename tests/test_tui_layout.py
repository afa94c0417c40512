"""The console's layout at the smallest terminal it supports (80×24) and a large one (200×50).

The rendered screen (the text of what the screenshot draws, row by row) must show every procedure tab,
the run controls with their keys, the live plot of the first axis and the footer's tab key.
"""

from __future__ import annotations

import asyncio
import io
import re
import time

import pytest
from rich.console import Console

from tui.app import BenchConsole
from tui.rig_panel import RigPanel


def screen_text(app: BenchConsole) -> list[str]:
    """The rows of the screen as rendered, as plain text (what `App.export_screenshot` draws)."""
    width, height = app.size
    console = Console(width=width, height=height, file=io.StringIO(), force_terminal=True, record=True,
                      legacy_windows=False, safe_box=False)
    console.print(app.screen._compositor.render_update(full=True))
    return console.export_text().splitlines()


async def connected(app: BenchConsole, pilot) -> None:
    give_up = time.monotonic() + 30
    while not (app.run_state == "idle" and "state" in app.query_one(RigPanel).status):
        assert time.monotonic() < give_up, "the rig never connected"
        await pilot.pause(0.02)
    await pilot.pause()


@pytest.mark.parametrize("size", [(80, 24), (200, 50)], ids=["80x24", "200x50"])
@pytest.mark.parametrize("rig", ["demo", "robot"])
def test_tabs_controls_and_live_plot_are_on_screen(size, rig):
    app = BenchConsole(rig=rig)
    shot: dict[str, list[str]] = {}

    async def main() -> None:
        async with app.run_test(size=size) as pilot:
            await connected(app, pilot)
            give_up = time.monotonic() + 30
            while not screen_text(app)[-1].strip():  # the footer fills in once the bindings are known
                assert time.monotonic() < give_up, "the footer never showed"
                await pilot.pause(0.02)
            shot["rows"] = screen_text(app)
            await pilot.press("ctrl+q")

    asyncio.run(main())
    rows = shot["rows"]
    text = "\n".join(rows)
    assert len(rows) == size[1]
    for spec in app.procedures:
        assert re.search(rf"\b{spec.name}\b", text), f"tab {spec.name} not on screen:\n{text}"
    for label in ("Start F5", "Pause F6", "Stop F7", "E-STOP F8"):
        assert label in text, f"{label} not on screen:\n{text}"
    first_axis = app.link.profile.axes[0][0].name
    assert f"{first_axis}: command / response" in text, text
    assert "f2 Next tab" in rows[-1], rows[-1]
