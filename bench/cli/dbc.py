"""`bench dbc --node N [--out FILE]`: the DBC of node N, for tools outside the bench.

Written to FILE, or to stdout; ``--json`` prints its messages and signals instead (or says
where FILE went). Exit codes: 0 written, 2 bad input (a node id outside 1..15, a FILE that
cannot be written).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.files import check_output_path, write_atomically


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench dbc``."""
    parser = subparsers.add_parser("dbc", help="write the DBC of a node id (1..15)", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--node", type=int, default=1, help="node id 1..15 (default 1)")
    parser.add_argument("--out", type=Path, metavar="FILE", help="write the DBC here (default: stdout)")
    parser.add_argument("--json", action="store_true",
                        help="print the messages (name, frame id, length, signals) as JSON")
    parser.set_defaults(func=_dbc)


def _dbc(args: argparse.Namespace) -> int:
    from drivers.dbc import node_database

    if args.out is not None:
        check_output_path("--out", args.out)
    db = node_database(args.node)
    text = db.as_dbc_string()
    if args.out is not None:
        write_atomically(args.out, text)
    if args.json:
        messages = [{"name": m.name, "frame_id": m.frame_id, "length": m.length,
                     "signals": [s.name for s in m.signals]} for m in db.messages]
        json.dump({"node": args.node, "file": None if args.out is None else str(args.out), "messages": messages},
                  sys.stdout)
        sys.stdout.write("\n")
    elif args.out is None:
        sys.stdout.write(text)
    return 0
