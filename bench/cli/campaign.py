"""`bench campaign FILE.toml`: a parameter study, every grid point × seed an ordinary `bench run`, on Dask.

The campaign file names a base run, a grid of settings and a list of seeds (docs/campaigns.md;
shipped studies in bench/campaigns/). Every run is checked by the `bench run` parser before
any starts. The runs go to a local Dask cluster (one worker process per core, loopback only)
or, with --scheduler, to an existing one. The campaign's folder holds each run's MCAP log,
runs.jsonl (every run's record and full JSON result), results.csv (one flat row per run),
summary.txt and summary.png. Run it again and only runs without a verified log are done
(and, with --redo VERDICT, the runs that ended with that verdict).

Exit codes: 0 every run passed its verdict, 1 all ran but some did not pass, 2 bad input,
3 the Dask cluster could not be reached or started, 130 interrupted (finished runs are kept).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from bench.procedures.spec import SettingError, whole


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench campaign``."""
    p = sub.add_parser("campaign", help="run a parameter study (grid × seeds) on a Dask cluster",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, metavar="FILE.toml", help="the campaign file (or a shipped campaign's name)")
    p.add_argument("--out", type=Path, default=None, help="the campaign's folder (default runs/campaign-<name>)")
    p.add_argument("--workers", type=_worker_count, default=None,
                   help="worker processes of the local cluster (default: one per core; not with --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="send the runs to this existing Dask scheduler instead of a local cluster")
    p.add_argument("--redo", action="append", default=[], metavar="VERDICT",
                   help="run again the recorded runs with this verdict, e.g. fault (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON summary object on stdout at the end")
    p.set_defaults(func=execute)


def _worker_count(text: str) -> int:
    """argparse type of ``--workers``: a whole number ≥ 1."""
    try:
        count = whole(text)
    except SettingError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if count < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {count}")
    return count


def shipped(name: str) -> Path | None:
    """The shipped campaign file of this name (bench/campaigns/NAME.toml), if there is one."""
    path = Path(__file__).resolve().parent.parent / "campaigns" / f"{name}.toml"
    return path if path.is_file() else None


def execute(args: argparse.Namespace) -> int:
    """Validate the campaign, run what is not done yet, write the table and the summary."""
    from drivers.errors import BadValue

    from bench.campaign import engine, spec, table

    path = args.file
    if not path.exists() and path.suffix == "" and shipped(str(path)):
        path = shipped(str(path))
    if args.scheduler is not None and not args.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise BadValue("--scheduler", args.scheduler, "an address such as tcp://127.0.0.1:8786")
    campaign = spec.load(path)  # raises BadValue (exit 2) before any folder or run exists
    folder = args.out or Path("runs") / f"campaign-{campaign.name}"
    try:
        outcome = engine.run_campaign(campaign, folder, workers=args.workers, scheduler=args.scheduler,
                                       redo=args.redo)
    except engine.ClusterError as exc:
        print(f"bench: cluster error: {exc}", file=sys.stderr)
        return 3
    if campaign.source.resolve() != (folder / "campaign.toml").resolve():
        shutil.copyfile(campaign.source, folder / "campaign.toml")
    rows = table.rows(campaign, outcome.records)
    table.write_csv(folder / "results.csv", rows)
    try:
        text = table.summary_text(campaign, rows)
        table.plot_summary(campaign, rows, folder / "summary.png")
    except KeyError as exc:
        columns = [c for c in rows[0] if c not in campaign.grid_keys] if rows else []
        raise BadValue("campaign [summary] figure", exc.args[0],
                       "a column of results.csv: " + ", ".join(columns[:40])) from None
    (folder / "summary.txt").write_text(text + "\n", encoding="utf-8")
    failed = sum(1 for r in outcome.records if r["exit_code"] != 0)
    print(text, file=sys.stderr if args.json else sys.stdout)
    print(f"campaign {campaign.name}: {len(rows)} runs ({outcome.ran} run now, {outcome.skipped} already done), "
          f"{failed} not ok, {outcome.wall_s:.1f} s; table {folder / 'results.csv'}", file=sys.stderr)
    if args.json:
        print(json.dumps({"campaign": campaign.name, "folder": str(folder), "runs": len(rows), "ran": outcome.ran,
                          "skipped": outcome.skipped, "failed": failed, "workers": outcome.workers,
                          "wall_s": round(outcome.wall_s, 3), "table": str(folder / "results.csv"),
                          "summary": str(folder / "summary.png")}))
    return 0 if failed == 0 else 1
