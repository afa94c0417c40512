"""Run a campaign's runs on dask.distributed: a local cluster of worker processes, or an existing one.

Each run is an ordinary ``bench run`` executed inside a Dask worker process through the
public entry ``bench.cli.main(argv)``, its stdout (the ``--json`` result) captured. In-process
rather than ``python -m bench`` per run, because a worker then imports numpy/scipy and compiles
the robot plant once for all its runs instead of once a run; it is safe because a run keeps
its state in its own objects (its embedded rig on a private channel, seeded by ``--seed``), and
one lock per process makes the runs of a worker with several threads take turns (stdout is
process-wide). The worker writes the log in its own scratch folder, checks it with
``logs.verify`` and returns its bytes, so the workers need no shared file system with the
campaign's folder; the client writes it under a temporary name and renames it when whole,
so a worker that dies mid-run leaves nothing half-kept: the scheduler gives the run to
another worker, and the run is done again from its start.

The record of a campaign is ``runs.jsonl`` in its folder, one line per finished run,
appended (and synced) as each run ends: a re-run skips every run whose record is there and
whose log verifies.
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import logging
import os
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from bench.campaign.spec import Campaign, Run

RECORDS = "runs.jsonl"
LOGS = "logs"
PARTIAL = ".partial"
# Exit 3 is a rig or link failure before the run started (nothing was logged): on a loaded
# machine a lockstep node can miss its first answer, so the run is tried again, this often.
_RIG_FAILURE_ATTEMPTS = 3
_RUN_LOCK = threading.Lock()
_WORKER_WAIT_S = 30.0


class ClusterError(Exception):
    """The Dask scheduler could not be reached or the local cluster could not start."""


def execute_run(argv: list[str], log_name: str) -> dict[str, Any]:
    """Run one ``bench run`` (on a Dask worker) and return its exit code, JSON result and log bytes.

    Args:
        argv: ``["run", PROCEDURE, …, "--seed", S]`` without ``--out``/``--json``/``--quiet``.
        log_name: file name of the log, inside the worker's scratch folder.

    Returns:
        ``{"exit_code", "report" (the parsed --json line or None), "stderr" (its last lines),
        "log_bytes" (None when no log was written), "log_problems", "attempts", "worker"}``.
        Never raises for a run that fails: the failure is in the returned record.
    """
    from bench.cli import main

    with _RUN_LOCK, tempfile.TemporaryDirectory(prefix="campaign-", dir=_scratch_folder()) as scratch:
        log = Path(scratch) / log_name
        for attempt in range(1, _RIG_FAILURE_ATTEMPTS + 1):
            log.unlink(missing_ok=True)
            stdout, stderr = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr), _worker_heap_frozen():
                try:
                    code: int | None = main([*argv, "--out", str(log), "--json", "--quiet"])
                except SystemExit as exc:  # argparse refused the argv (validated before, so rare)
                    code = exc.code if isinstance(exc.code, int) else 2
                except Exception as exc:  # a bug in a procedure: a row saying so, not a lost campaign
                    code = None
                    print(f"bench: crashed: {type(exc).__name__}: {exc}", file=sys.stderr)
            if code != 3:
                break
        lines = [line for line in stdout.getvalue().splitlines() if line.startswith("{")]
        report = json.loads(lines[-1]) if lines else None
        log_bytes, problems = None, []
        if log.exists():
            problems = _log_problems(log)
            log_bytes = log.read_bytes()
    return {"exit_code": code, "report": report, "stderr": stderr.getvalue().splitlines()[-5:],
            "log_bytes": log_bytes, "log_problems": problems, "attempts": attempt,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


@contextlib.contextmanager
def _worker_heap_frozen() -> Iterator[None]:
    """Keep the worker's own objects out of the garbage collector's passes for the length of a run.

    A Dask worker holds half again as many objects as a bare ``bench run`` (distributed,
    tornado, …) and a lockstep run's embedded node shares the interpreter lock with the bench:
    a full collection over all of them stopped the node for longer than the bench's 0.45 s
    heartbeat watchdog on a loaded host (``node 1 lost``), where ``bench run`` did not. Frozen,
    a collection during the run walks only what the run made, as in ``bench run``.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()  # what the worker let go of during the run is collected again from now on


def _log_problems(log: Path) -> list[str]:
    """What ``logs.verify`` finds wrong with a log ([] when it verifies)."""
    from drivers.errors import BadValue
    from logs.verify import verify

    try:
        return [p["problem"] for p in verify(str(log))["problems"]]
    except BadValue as exc:  # empty, or not MCAP at all
        return [str(exc)]


def _scratch_folder() -> str | None:
    """The Dask worker's own local directory (purged by Dask when a dead worker leaves one), else the system's."""
    try:
        from distributed import get_worker

        return get_worker().local_directory
    except (ImportError, ValueError):
        return None


@dataclass
class Outcome:
    """What one call of :func:`run_campaign` did."""

    records: list[dict[str, Any]]  # one per run of the campaign, in grid order
    ran: int
    skipped: int
    wall_s: float
    workers: int


def load_records(folder: Path) -> dict[str, dict[str, Any]]:
    """The recorded runs of a campaign folder by run id (a torn last line, from a killed client, is ignored)."""
    records: dict[str, dict[str, Any]] = {}
    path = folder / RECORDS
    if not path.exists():
        return records
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        records[record["run_id"]] = record
    return records


def finished_runs(campaign: Campaign, folder: Path, redo: Iterable[str] = ()) -> dict[str, dict[str, Any]]:
    """Recorded runs of ``campaign`` whose log is in the folder and verifies (a run with no log is done again).

    Args:
        redo: verdicts whose runs count as not finished (``fault``: runs spoiled by a host so
            loaded that the embedded node's wall-clock heartbeat missed the bench's watchdog).
    """
    recorded = load_records(folder)
    redo = set(redo)
    done = {}
    for run in campaign.runs:
        record = recorded.get(run.run_id)
        if record is None or not record.get("log") or record["verdict"] in redo:
            continue
        log = folder / record["log"]
        if log.exists() and not _log_problems(log):
            done[run.run_id] = record
    return done


def run_campaign(campaign: Campaign, folder: Path, workers: int | None = None, scheduler: str | None = None,
                 redo: Iterable[str] = (), progress: TextIO | None = sys.stderr) -> Outcome:
    """Run every run of ``campaign`` not already finished in ``folder``; return one record per run.

    Args:
        campaign: a validated campaign (:func:`bench.campaign.spec.load`).
        folder: the campaign's folder (created): ``runs.jsonl``, ``logs/``.
        workers: worker processes of the local cluster (default: one per core); ignored
            with ``scheduler``.
        scheduler: ``tcp://HOST:PORT`` of an existing Dask scheduler, instead of a local cluster.
        redo: verdicts whose recorded runs are done again (see :func:`finished_runs`).
        progress: where the progress lines go (None: nowhere).

    Raises:
        ClusterError: the scheduler cannot be reached, or the local cluster cannot start.
    """
    started = time.monotonic()
    done = finished_runs(campaign, folder, redo)
    todo = [run for run in campaign.runs if run.run_id not in done]
    report = _Progress(len(campaign.runs), len(done), len(todo), progress)
    used_workers = 0
    if todo:
        with _client(workers, scheduler) as client:  # first, so an unreachable cluster leaves no folder
            (folder / LOGS).mkdir(parents=True, exist_ok=True)
            for stale in (folder / LOGS).glob(f"*{PARTIAL}"):  # a client killed while writing a log
                stale.unlink()
            used_workers = len(client.scheduler_info()["workers"])
            report.start(used_workers, scheduler)
            for record in _results(client, todo, folder):
                _append(folder / RECORDS, record)
                done[record["run_id"]] = record
                report.finished(record)
    else:
        report.start(0, scheduler)
    records = [done[run.run_id] for run in campaign.runs]
    return Outcome(records, len(todo), len(campaign.runs) - len(todo), time.monotonic() - started, used_workers)


@contextlib.contextmanager
def _client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"no Dask scheduler at {scheduler} ({exc})") from None
        with client:
            try:  # a scheduler with no worker would take the runs and never run them
                client.wait_for_workers(1, timeout=_WORKER_WAIT_S)
            except TimeoutError:
                raise ClusterError(f"the Dask scheduler at {scheduler} has no worker "
                                   f"(none joined in {_WORKER_WAIT_S:.0f} s)") from None
            yield client
        return
    n = workers or os.cpu_count() or 1
    try:
        # Loopback only, no dashboard: a laptop's campaign opens no port to the network. The
        # scheduler's small HTTP server (health, metrics) still starts: on 127.0.0.1 and any free
        # port, not on 8787, which another user's dashboard may hold.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                               silence_logs=logging.ERROR)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"the local Dask cluster did not start ({exc})") from None
    with cluster, Client(cluster) as client:
        yield client


def _results(client: Any, runs: list[Run], folder: Path) -> Iterable[dict[str, Any]]:
    """Submit the runs; yield each one's record as it ends, its log written whole first."""
    from distributed import as_completed

    by_key = {}
    for run in runs:
        future = client.submit(execute_run, list(run.argv), f"{run.run_id}.mcap", key=f"bench-run-{run.run_id}",
                               pure=False)
        by_key[future.key] = (future, run)
    for future in as_completed([f for f, _ in by_key.values()]):
        _, run = by_key[future.key]
        try:
            outcome = future.result()
        except Exception as exc:  # KilledWorker: the run took its worker down every time it was tried
            outcome = {"exit_code": None, "report": None, "stderr": [f"{type(exc).__name__}: {exc}"],
                       "log_bytes": None, "log_problems": [], "attempts": None, "worker": None}
        future.release()
        yield _record(run, outcome, folder)


def _record(run: Run, outcome: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The run's record; its log (if any) written to the campaign's folder under a temporary name, then renamed."""
    log_rel = None
    report = outcome["report"]
    if outcome["log_bytes"] is not None:
        log_rel = f"{LOGS}/{run.run_id}.mcap"
        final = folder / log_rel
        partial = final.with_name(final.name + PARTIAL)
        with open(partial, "wb") as fh:
            fh.write(outcome["log_bytes"])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(partial, final)
        if report is not None:
            report["log"] = str(final)
    code = outcome["exit_code"]
    if report is not None:
        verdict, reason = report.get("verdict"), report.get("reason", "")
    else:  # no result: bad input, a rig that failed before the run, a crash or a lost worker
        verdict = {2: "bad-input", 3: "rig-failure", 130: "interrupted"}.get(code, "error")
        reason = " / ".join(line.strip() for line in outcome["stderr"] if line.strip())
    if outcome["log_problems"]:
        reason = (reason + "; " if reason else "") + "log: " + "; ".join(outcome["log_problems"][:3])
    return {"run_id": run.run_id, "point": run.point, "seed": run.seed, "argv": list(run.argv),
            "exit_code": code, "verdict": verdict, "reason": reason, "log": log_rel,
            "attempts": outcome["attempts"], "worker": outcome["worker"], "report": report}


def _append(path: Path, record: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(record) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


class _Progress:
    """One stderr line per finished run: done/failed/remaining and the ETA at this session's pace."""

    def __init__(self, total: int, skipped: int, todo: int, stream: TextIO | None) -> None:
        self.total, self.skipped, self.todo, self.stream = total, skipped, todo, stream
        self.done = self.failed = 0
        self.t0 = time.monotonic()

    def _say(self, text: str) -> None:
        if self.stream is not None:
            print(f"campaign: {text}", file=self.stream, flush=True)

    def start(self, workers: int, scheduler: str | None) -> None:
        where = f"scheduler {scheduler}" if scheduler else "a local cluster"
        if self.todo:
            self._say(f"{self.total} runs, {self.skipped} already done, {self.todo} to run on {workers} "
                      f"worker(s) of {where}")
        else:
            self._say(f"{self.total} runs, all already done: nothing to run")

    def finished(self, record: dict[str, Any]) -> None:
        self.done += 1
        self.failed += record["exit_code"] != 0
        remaining = self.todo - self.done
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * remaining
        self._say(f"{self.skipped + self.done}/{self.total} done, {self.failed} failed, {remaining} remaining, "
                  f"ETA {_clock(eta)}  [{record['verdict']}: {record['run_id']}]")


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"

