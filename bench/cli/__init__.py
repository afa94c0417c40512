"""`bench`: the command line (SPEC §10).

Each command group lives in its own module with ``add_parser(subparsers)``, imported only
when the command line names it, and heavy imports happen inside the handlers, so
``bench --help`` and ``bench logs …`` start quickly. Exit codes: 0 success, 1 the
run completed but failed its verdict (or a check found problems), 2 bad input, 3 the rig
or its link failed before a run could start (no node answers, its first scan never came),
130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from drivers.errors import BadValue, BenchError

# Command groups: name → (module, one-line help). Only the group a command line names is
# imported (``bench logs …`` should not pay for scipy); the others appear as one-line stubs.
_GROUPS = {
    "run": ("bench.cli.run", "run a procedure headless"),
    "rig": ("bench.cli.rig", "serve a simulated rig on a bus"),
    "perf": ("bench.cli.perf", "measure round-trip, lockstep, stream and realtime figures"),
    "motion": ("bench.cli.motion", "inspect motions, check them against a rig, plot, study laws"),
    "dbc": ("bench.cli.dbc", "write the DBC of a node id (1..15)"),
    "logs": ("logs.cli", "inspect, export, plot, verify and recover run logs"),
    "campaign": ("bench.cli.campaign", "run a parameter study (grid × seeds) on a Dask cluster"),
    "console": ("bench.cli.console", "open the operator console (the default command)"),
}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser: the group ``argv`` names in full (every group when ``argv`` is None)."""
    parser = argparse.ArgumentParser(
        prog="bench",
        description="Hardware-in-the-loop bench. With no command, opens the operator console.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None) if argv is not None else None
    for name, (module_name, help_text) in _GROUPS.items():
        if argv is None or name == wanted:
            importlib.import_module(module_name).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _sine_sweep_alias(argv: list[str]) -> list[str]:
    """``run identify --method sine-sweep …`` is ``run sweep …``: the stepped-sine test keeps its own options."""
    if argv[:2] != ["run", "identify"]:
        return argv
    for i, arg in enumerate(argv):
        if arg == "--method" and argv[i + 1:i + 2] == ["sine-sweep"]:
            return ["run", "sweep", *argv[2:i], *argv[i + 2:]]
        if arg == "--method=sine-sweep":
            return ["run", "sweep", *argv[2:i], *argv[i + 1:]]
    return argv


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bench`` console script."""
    argv = _sine_sweep_alias(sys.argv[1:] if argv is None else list(argv))
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        try:
            # Imported only now: `bench run …` and `bench logs …` never load Textual.
            from tui.app import run_console
        except ModuleNotFoundError:  # an install without the console's dependencies
            parser.print_help()
            return 0
        return run_console()
    try:
        return int(args.func(args) or 0)
    except BadValue as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    except BenchError as exc:  # the input was fine: a script may retry, or check the rig
        print(f"bench: rig error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `bench … | head` closed the pipe: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
