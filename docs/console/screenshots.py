"""Make the console screenshots in this folder: `PYTHONPATH=. python docs/console/screenshots.py`.

Each runs the real console headlessly (`App.run_test`) on an embedded lockstep rig: the idle
layout at 80×24 and 200×50, then one run of each procedure with a results panel, at 200×50,
saved as SVG once the run's result is shown.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
import time
from pathlib import Path

from textual.widgets import Input

from tui.app import BenchConsole
from tui.rig_panel import RigPanel

HERE = Path(__file__).parent
# procedure → (rig, form values): short runs, everything else at the rig's defaults.
RUNS = {
    "identify": ("demo", {}),
    "selftune": ("robot", {}),
    "sweep": ("demo", {"points": "6", "axis": "u0"}),
    "mracs": ("robot", {}),
    "speedup": ("demo", {"speedup_cycles": "4"}),
    "learn": ("demo", {"learn_cycles": "4"}),
}


async def until(pilot, condition, give_up_s: float = 300.0) -> None:
    end = time.monotonic() + give_up_s
    while not condition():
        if time.monotonic() > end:
            raise SystemExit("gave up waiting")
        await pilot.pause(0.05)


async def shoot(name: str, rig: str, size: tuple[int, int], procedure: str | None = None,
                values: dict[str, str] | None = None) -> None:
    app = BenchConsole(rig=rig, seed=1)
    async with app.run_test(size=size) as pilot:
        await until(pilot, lambda: app.run_state == "idle" and "state" in app.query_one(RigPanel).status)
        if procedure is not None:
            app.action_show_procedure(procedure)
            await until(pilot, lambda: app.form is not None and app.form.spec.name == procedure)
            await pilot.pause()
            with tempfile.TemporaryDirectory() as tmp:
                app.query_one(f"#opt-{procedure}-out", Input).value = str(Path(tmp) / "run.mcap")
                for dest, text in (values or {}).items():
                    app.query_one(f"#opt-{procedure}-{dest.replace('_', '-')}", Input).value = text
                await pilot.pause()
                await pilot.press("f5")
                await until(pilot, lambda: app.last_result is not None)
                await pilot.pause(0.6)  # the last plot redraw
                app.save_screenshot(f"{name}.svg", path=str(HERE))
        else:
            await pilot.pause(0.3)
            app.save_screenshot(f"{name}.svg", path=str(HERE))
        await pilot.press("ctrl+q")
        await until(pilot, lambda: not app.is_running)
    print(name, app.last_result.get("verdict") if app.last_result else "idle", file=sys.stderr)


async def main(only: list[str]) -> None:
    if not only or "layout" in only:
        await shoot("console-80x24", "robot", (80, 24))
        await shoot("console-200x50", "robot", (200, 50))
    for procedure, (rig, values) in RUNS.items():
        if not only or procedure in only:
            await shoot(f"result-{procedure}", rig, (200, 50), procedure, values)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1:]))
