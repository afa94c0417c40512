"""`bench dbc --node N [--out FILE]`: the DBC of node N, for tools outside the bench.

Written to FILE, or to stdout. Exit codes: 0 written, 2 bad input (a node id outside 1..15).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench dbc``."""
    parser = subparsers.add_parser("dbc", help="write the DBC of a node id (1..15)", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--node", type=int, default=1, help="node id 1..15 (default 1)")
    parser.add_argument("--out", type=Path, metavar="FILE", help="write the DBC here (default: stdout)")
    parser.set_defaults(func=_dbc)


def _dbc(args: argparse.Namespace) -> int:
    from drivers.dbc import node_dbc

    text = node_dbc(args.node)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
    return 0
