"""`bench perf`: throughput and realtime figures of the bench on one transport (SPEC §11)."""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench perf``."""
    p = sub.add_parser("perf", help="measure round-trip, lockstep, stream and realtime figures",
                       description=__doc__)
    p.add_argument("--transport", default="virtual",
                   help="transport URL (default virtual: embedded rig); other transports serve the rig "
                        "from a `bench rig serve` subprocess; `gpib` serves one on loopback TCP and reports "
                        "its round trips beside CAN's")
    p.add_argument("--rig", default="demo", help="rig profile for the rig measurements (default demo)")
    p.add_argument("--ticks", type=int, default=20000, help="ticks per throughput measurement (default 20000)")
    p.add_argument("--realtime-seconds", type=float, default=10.0, help="seconds per realtime rate (default 10)")
    p.add_argument("--rates", default=None,
                   help="realtime rates, Hz, comma-separated (default 500,1000,2000; 100,200 over gpib)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repetitions, median kept (default 3)")
    p.add_argument("--in-process", action="store_true",
                   help="serve the rig from a thread of this process even on a cross-process transport")
    p.add_argument("--bitrate", type=int, default=None, metavar="BIT_PER_S",
                   help="classic CAN bitrate the stream's bus load is stated for (default: the transport "
                        "URL's bitrate=, else 1000000); every realtime rate is also checked against 500 k and 1 M")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--soak", type=int, default=None, metavar="CYCLES",
                   help="instead: CYCLES lockstep play cycles with logging, reporting RSS and per-tick time")
    p.set_defaults(func=_perf)


def _perf(args: argparse.Namespace) -> int:
    from bench import perf
    from bench.session import EMBEDDED, rig_process
    from drivers.errors import BadValue
    from drivers.profile import INTERVAL_MAX_S, INTERVAL_MIN_S
    from drivers.transports import split_url

    if args.soak is not None:  # a soak, not the throughput table
        from bench.soak import soak

        if args.soak < 1:
            raise BadValue("--soak", args.soak, "at least 1 cycle")
        print(json.dumps(soak(args.soak, rig=args.rig)))
        return 0
    scheme, _ = split_url(args.transport)
    gpib = scheme == "gpib"
    rates_text = args.rates or ("100,200" if gpib else ",".join(f"{r:g}" for r in perf.RATES_HZ))
    try:
        rates = tuple(float(r) for r in rates_text.split(","))
    except ValueError:
        raise BadValue("--rates", rates_text, "comma-separated rates in Hz, e.g. 1000,2000") from None
    for rate in rates:  # the node's clock: 100 µs .. 1 s a tick
        if not 1.0 / INTERVAL_MAX_S <= rate <= 1.0 / INTERVAL_MIN_S:
            raise BadValue("--rates", rate, f"{1.0 / INTERVAL_MAX_S:g}..{1.0 / INTERVAL_MIN_S:g} Hz")
    if args.ticks < 10 or args.realtime_seconds <= 0:
        raise BadValue("--ticks/--realtime-seconds", (args.ticks, args.realtime_seconds), "ticks ≥ 10, seconds > 0")
    if args.bitrate is not None and not 10_000 <= args.bitrate <= 1_000_000:
        raise BadValue("--bitrate", args.bitrate, "a classic CAN bitrate, 10000..1000000 bit/s")
    if args.repeats < 1:
        raise BadValue("--repeats", args.repeats, "at least 1")

    def progress(line: str) -> None:
        print(f"… {line}", file=sys.stderr, flush=True)

    if gpib:  # the rig is served on loopback TCP and announces its URL
        figures = perf.run_gpib(args.ticks, args.realtime_seconds, rates, args.repeats, progress, args.rig)
    else:
        remote = args.transport != EMBEDDED and not args.in_process
        serve = (lambda: rig_process(args.rig, args.transport)) if remote else None
        figures = perf.run_all(args.transport, args.ticks, args.realtime_seconds, rates, rig_process=serve,
                               repeats=args.repeats, progress=progress, rig=args.rig, bitrate=args.bitrate)
    if args.json:
        print(json.dumps(figures))
        return 0
    print(format_table(figures))
    return 0


def format_table(f: dict) -> str:
    """The figures as a plain-text table."""
    from bench.perf import format_bitrate

    lines = [f"transport {f['transport']}, rig {f['rig']}, {f['ticks']} ticks per measurement, median of {f['repeats']}",
             f"{'raw link round trips':<40}{f['raw_roundtrip_hz']:>12.0f} /s   runs "
             + ", ".join(f"{v:.0f}" for v in f["runs"]["raw_roundtrip_hz"]),
             *([f"{'raw python-can round trips (virtual)':<40}{f['can_raw_roundtrip_hz']:>12.0f} /s"]
               if "can_raw_roundtrip_hz" in f else []),
             f"{'lockstep exchange, no logging':<40}{f['lockstep_nolog_hz']:>12.0f} /s",
             f"{'lockstep exchange, with logging':<40}{f['lockstep_hz']:>12.0f} /s   {f['lockstep_vs_raw']:.2f} × raw",
             f"{'pipelined stream, with logging':<40}{f['stream_hz']:>12.0f} /s   {f['stream_vs_raw']:.2f} × raw",
             *([f"{'  as classic CAN traffic it would be':<40}{f['stream_can_load_pct']:>12.1f} % of a "
                f"{format_bitrate(f['bitrate'])} bus"] if "stream_can_load_pct" in f else []),
             f"{'cost of logging (lockstep)':<40}{f['logging_cost_pct']:>12.1f} %",
             f"{'plant-only simulation':<40}{f['plant_steps_hz']:>12.0f} intervals/s",
             f"{'MCAP logging':<40}{f['log_samples_hz']:>12.0f} samples/s",
             f"{'realtime':<12}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}{'overruns':>10}{'%':>8}{'late scans':>12}"
             f"   bare timer: {'p99 µs':>8}{'missed %':>10}"]
    for rate, r in f["realtime"].items():
        timer = f"{'':15}{r['timer_p99_us']:>8.1f}{r['timer_missed_pct']:>10.3f}"
        if "error" in r:
            lines.append(f"{rate + ' Hz':<12}{'failed: ' + r['error']:<60}{timer}")
            continue
        lines.append(f"{rate + ' Hz':<12}{r['p50_us']:>10.1f}{r['p99_us']:>10.1f}{r['max_us']:>10.1f}"
                     f"{r['overruns']:>10}{r['overrun_pct']:>8.3f}{r['late_scans']:>12}{timer}")
    fits = {rate: r["can_bus"] for rate, r in f["realtime"].items() if "can_bus" in r}
    if fits:
        bitrates = sorted({int(b) for r in fits.values() for b in r})
        lines.append(f"classic CAN: the load each rate's traffic (the frames it took per tick) would put on a bus, "
                     f"worst-case {f['frame_bits']}-bit frames (8 data bytes, 11-bit ID, stuffing)")
        lines.append(f"{'rate':<12}{'frames/tick':>12}" + "".join(f"{format_bitrate(b):>20}" for b in bitrates))
        for rate, by_bitrate in fits.items():
            cells = "".join(f"{by_bitrate[str(b)]['load_pct']:>11.1f} % "
                            f"{'fits' if by_bitrate[str(b)]['fits'] else 'over':>5}" for b in bitrates)
            lines.append(f"{rate + ' Hz':<12}{f['realtime'][rate]['frames_per_tick']:>12.2f}{cells}")
    return "\n".join(lines)
