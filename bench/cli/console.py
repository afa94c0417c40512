"""`bench console`: the operator console (also what bare `bench` opens, on the embedded demo rig)."""

from __future__ import annotations

import argparse

from bench.cli.options import add_settings, settings_values
from bench.procedures.spec import fields_of
from bench.start import RunSettings

CONNECTION = [f for f in fields_of(RunSettings) if f.setting.scope == "connection"]
"""The options fixed while the console is connected: the same as `bench run`'s."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench console``."""
    p = sub.add_parser("console", help="open the operator console (the default command)",
                       description="Open the Textual operator console on a rig. Keys: F5 start, F6 pause/resume, "
                                   "F7 stop at the cycle boundary, F8 emergency stop, ctrl+p command palette, "
                                   "ctrl+q quit.")
    add_settings(p, CONNECTION)
    p.set_defaults(func=_console)


def _console(args: argparse.Namespace) -> int:
    # Imported only now: the other commands never load Textual.
    from tui.app import run_console

    return run_console(**settings_values(args, RunSettings))
