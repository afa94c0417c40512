"""`bench console`: the operator console (also what bare `bench` opens, on the embedded demo rig)."""

from __future__ import annotations

import argparse

from bench.cli.run import seed


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench console``."""
    p = sub.add_parser("console", help="open the operator console (the default command)",
                       description="Open the Textual operator console on a rig. Keys: F5 start, F6 pause/resume, "
                                   "F7 stop at the cycle boundary, F8 emergency stop, ctrl+p command palette, "
                                   "ctrl+q quit.")
    p.add_argument("--rig", default="demo", help="rig profile name or path to a .toml profile (default: demo)")
    p.add_argument("--transport", default="virtual",
                   help="transport URL: virtual (embedded rig, default), virtual:CH, socketcan:IF, udp_multicast:GROUP")
    p.add_argument("--node", type=int, default=1, help="node id 1..15 (default 1)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the embedded rig's noise and faults (default 0)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="arm a fault on the embedded rig, e.g. mux-slip:rate=0.01, or place it at a row of a "
                        "cycle of every run, e.g. drop:cycle=1,row=20 (repeatable)")
    p.add_argument("--plant-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override a [plant] key of the embedded rig's profile, e.g. payload_kg=16.2 (repeatable)")
    p.set_defaults(func=_console)


def _console(args: argparse.Namespace) -> int:
    from tui.app import run_console

    return run_console(args)
