"""`bench rig serve`: run a simulated DAQ node in this process, on a real bus, until stopped."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

import drivers
from bench.cli.options import add_settings
from bench.files import check_output_path, write_atomically
from bench.procedures.spec import fields_of
from bench.start import RunSettings
from drivers.errors import BadValue
from drivers.profiles import load_profile
from drivers.transports.gpib import ADDRESS_MAX

if TYPE_CHECKING:
    import can

    from virtual_rig.node import RigNode


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench rig``."""
    rig = sub.add_parser("rig", help="serve a simulated rig on a bus")
    cmds = rig.add_subparsers(dest="rig_command", metavar="COMMAND", required=True)
    serve = cmds.add_parser("serve", help="serve a simulated DAQ node until interrupted",
                            description="Serve a simulated DAQ node (SIGINT/SIGTERM stop it cleanly).")
    serve.add_argument("--transport", default=None,
                       help="bus URL, e.g. udp_multicast:ff11::1234 or socketcan:vcan0 or virtual:CH")
    serve.add_argument("--gpib", action="append", default=None, metavar="pty|tcp:PORT",
                       help="serve the SCPI face behind a Prologix-compatible GPIB controller instead of a bus: "
                            "on a new pseudo-terminal, or on 127.0.0.1:PORT (tcp:0 picks a free port); "
                            "repeatable; each face's gpib: URL is printed on stderr")
    serve.add_argument("--slcan", choices=["pty"], default=None,
                       help="serve the bus face as a Lawicel/slcan USB-CAN adapter (a CANable) on a new "
                            "pseudo-terminal; its slcan: URL is printed on stderr")
    serve.add_argument("--gpib-addr", type=int, default=5, help="primary GPIB address of the rig (default 5)")
    # The rig, node and seed as `bench run` and `bench console` take them.
    add_settings(serve, [f for f in fields_of(RunSettings) if f.name in ("rig", "node", "seed")])
    serve.add_argument("--fault", action="append", default=[], metavar="SPEC", help="arm a fault (repeatable)")
    serve.add_argument("--fault-record", type=Path, default=None, metavar="PATH",
                       help="at a clean stop (SIGINT/SIGTERM), write as JSON what the node injected and the scan "
                            "ticks each reading fault spoiled since the clock last started: the ground truth to "
                            "check a bench run's log against")
    serve.add_argument("--json", action="store_true",
                       help="also say it on stdout as JSON lines: {\"serving\": …} once ready (rig, node, url), "
                            "{\"stopped\": …} at the end (tick, faults fired)")
    serve.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    if args.fault_record is not None:
        check_output_path("--fault-record", args.fault_record)
    faces = [name for name in ("transport", "gpib", "slcan") if getattr(args, name) is not None]
    if len(faces) != 1:
        raise BadValue("bench rig serve", " and ".join(f"--{name}" for name in faces) or "neither",
                       "exactly one of --transport URL, --gpib pty|tcp:PORT or --slcan pty")
    if args.gpib is not None:
        return _serve_gpib(args)
    # The simulator is imported only when it is served (virtual_rig never imports bench).
    from virtual_rig.node import RigNode
    from virtual_rig.plants import make_plant

    profile = load_profile(args.rig)
    if args.slcan is not None:
        from virtual_rig.slcan_server import SlcanPtyBus
        bus: can.BusABC = SlcanPtyBus()
        where = f"slcan:{bus.path}"
    else:
        bus, where = drivers.open_bus(args.transport), args.transport
    try:
        node = RigNode(bus, profile, make_plant(profile, args.seed), node=args.node, seed=args.seed, faults=args.fault)
    except BaseException:
        bus.shutdown()  # a bad fault spec must not leave the bus open
        raise
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    _say(args, f"serving rig {profile.name!r} as node {args.node} on {where}",
         {"serving": {"rig": profile.name, "node": args.node, "url": where}})
    node.serve(stop)
    _say(args, f"stopped at tick {node.tick}; faults fired {node.fault_counts()}",
         {"stopped": {"tick": node.tick, "faults_fired": node.fault_counts()}})
    if args.fault_record is not None:
        _write_record(args.fault_record, fault_record(node, args.fault, args.seed))
    return 0


def _serve_gpib(args: argparse.Namespace) -> int:
    # The simulator is imported only when it is served (virtual_rig never imports bench).
    from virtual_rig.gpib_server import GpibServer
    from virtual_rig.scpi_rig import ScpiRig

    for face in args.gpib:
        kind, _, port_text = face.partition(":")
        if not (kind == "pty" and not port_text) and not (kind == "tcp" and port_text.isdigit()
                                                          and int(port_text) <= 65535):
            raise BadValue("--gpib", face, "'pty' or 'tcp:PORT' with PORT 0..65535")
    if not 0 <= args.gpib_addr <= ADDRESS_MAX:
        raise BadValue("--gpib-addr", args.gpib_addr, f"a primary GPIB address 0..{ADDRESS_MAX}")
    profile = load_profile(args.rig)
    rig = ScpiRig(profile, seed=args.seed, faults=args.fault, node=args.node)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with GpibServer({args.gpib_addr: rig}) as server:
        for face in args.gpib:
            where = server.open_pty() if face == "pty" else f"socket://127.0.0.1:{server.open_tcp(int(face[4:]))}"
            url = f"gpib:{where}?addr={args.gpib_addr}"
            _say(args, f"serving rig {profile.name!r} at GPIB address {args.gpib_addr} on {url}",
                 {"serving": {"rig": profile.name, "node": args.node, "url": url}})
        server.serve(stop)
        _say(args, f"stopped at tick {rig.node.tick}; faults fired {rig.node.fault_counts()}",
             {"stopped": {"tick": rig.node.tick, "faults_fired": rig.node.fault_counts()}})
    if args.fault_record is not None:
        _write_record(args.fault_record, fault_record(rig.node, args.fault, args.seed))
    return 0


def _say(args: argparse.Namespace, line: str, record: dict[str, Any]) -> None:
    """A line for the operator on stderr (where scripts have always read the URL), and with
    ``--json`` the same as a JSON line on stdout."""
    print(line, file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(record), flush=True)


def fault_record(node: RigNode, faults: list[str], seed: int) -> dict[str, Any]:
    """What a served node did to its data: the ground truth for a bench run in another process.

    Keys: ``rig`` (profile name), ``node`` (id), ``seed``, ``faults`` (the armed specs),
    ``injected`` (`RigNode.fault_counts`), ``corrupted_ticks`` (`RigNode.corrupted_ticks`:
    per reading fault, the scan ticks it spoiled since the clock last started) and ``tick``
    (the last scan tick). A bench run's log holds each sample's scan tick, so the two give
    the samples logged as good that a fault spoiled (`bench.runner.bad_samples`).
    """
    return {"rig": node.profile.name, "node": node.ids.node, "seed": seed, "faults": list(faults),
            "injected": node.fault_counts(), "corrupted_ticks": node.corrupted_ticks(), "tick": node.tick}


def _write_record(path: Path, record: dict[str, Any]) -> None:
    write_atomically(path, json.dumps(record) + "\n")  # a reader never sees half a record
