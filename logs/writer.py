"""The MCAP run-log writer (SPEC §8): one file per run, fed from one writer thread.

The runner calls :class:`RunLog` from its loop. Every call on the loop's side only appends
the message to a deque (a fraction of a microsecond, and no thread wake-up); JSON encoding
and MCAP chunking (a few µs per message) happen on the writer thread, which drains the
deque every few milliseconds. That work still shares the GIL with the loop, so it is the
loop's real cost of logging; ``tests/test_logs_writer.py`` measures it. :meth:`RunLog.cycle` is the one
call that waits: it returns once every message of the cycle is in the file (the chunk
finished and handed to the operating system), so a run killed with SIGKILL afterwards keeps
every completed cycle. No fsync: that protects against a power cut, not a killed process, and
costs milliseconds per cycle.

Layout written: header; one JSON Schema and one JSON channel per topic of
:mod:`logs.schema`; metadata ``run`` (each value JSON-encoded, MCAP metadata being
str → str); the messages, zstd-chunked, one chunk per cycle at least; attachments;
metadata ``result``; the summary with chunk, message, attachment and metadata indexes and a
data-section CRC, which :mod:`logs.reader` and ``bench logs verify`` check.

A log closed in the middle of a cycle (Ctrl-C, an exception in a procedure or a save, or a
process that exits with the log still open, which an ``atexit`` hook closes) still passes
``verify``: the writer closes the cycle in progress with a summary of verdict
``interrupted`` covering the samples it holds, and the ``result`` record then says how many
cycle summaries the file holds (``cycles_logged``). It says so too for a result of verdict
``interrupted``: an interrupt can fall between a summary reaching the file and the runner
counting that cycle, so the runner's ``cycles_attempted`` may be one short.
"""

from __future__ import annotations

import atexit
import json
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

try:  # optional: encodes a sample about five times faster than the standard library
    import orjson
except ImportError:
    orjson = None

from drivers.errors import BenchError
from logs.chunk_indexes import spill_chunk_indexes
from logs.schema import (
    TOPIC_BUS_STATS,
    TOPIC_CYCLE,
    TOPIC_EVENT,
    TOPIC_MODEL,
    TOPIC_SAMPLE,
    TOPIC_TRACE,
    TOPICS,
    SCHEMAS,
    schema_bytes,
)

try:
    _VERSION = version("hil-bench")
except PackageNotFoundError:  # running from a source tree that was never installed
    _VERSION = "0+unknown"

LIBRARY = f"hil-bench/{_VERSION}"
"""The MCAP header's library field of every run log."""

# A chunk is finished at every cycle anyway; the size cap only bounds memory on long cycles.
_CHUNK_BYTES = 1 << 20
# How often the writer thread looks for new messages, s: a few hundred samples per wake-up.
# At 1-2 kHz realtime that is 5-10 messages of ~8 µs each, so the loop never waits long
# behind the writer for the GIL.
_POLL_S = 0.005


class LogWriteError(BenchError):
    """Writing the run log failed; the message names the file and the cause."""


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays arrive from the algorithms; everything else is a caller bug.
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(item) for item in value]
    if hasattr(value, "tolist"):
        return _finite(value.tolist())
    return value


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)
_ORJSON_OPTIONS = (orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS) if orjson is not None else 0


def encode(message: Any) -> bytes:
    """A message (or any JSON value) as compact UTF-8 JSON; NaN and infinities become ``null``.

    A ``null`` where the schema wants a number is then caught by ``bench logs verify``:
    a non-finite value in a run is a problem to see, not to hide. Uses orjson when it is
    installed (the hot path's main cost) and the standard library otherwise; both give the
    same values back.
    """
    if orjson is not None:
        try:
            return orjson.dumps(message, default=_json_default, option=_ORJSON_OPTIONS)
        except TypeError:
            pass  # what orjson will not take (a strided array, a huge int): the slow path decides
    try:
        return _ENCODER.encode(message).encode()
    except ValueError:
        return _ENCODER.encode(_finite(message)).encode()


def _metadata(values: Mapping[str, Any]) -> dict[str, str]:
    return {str(key): encode(value).decode() for key, value in values.items()}


_FLUSH = object()
_STOP = object()

INTERRUPTED = "interrupted"
"""Verdict of a cycle the log was closed in the middle of (and of a run stopped by Ctrl-C)."""


class RunLog:
    """One run's MCAP log, written by a background thread.

    Messages are dictionaries; each needs ``t`` (s since the run start on the bench tick
    clock). Its MCAP log and publish time is ``start_ns + t``. A message is encoded later on
    the writer thread, so the caller must not mutate it after handing it over.

    Args:
        path: the ``.mcap`` file to create; parent directories are created.
        run: the run description stored as metadata ``run`` (procedure, rig, transport,
            parameters, seed, versions, profile, …); each value JSON-encoded, with
            ``start_ns`` added.
        start_ns: wall-clock time of tick 0, ns since the Unix epoch (default: now).

    Raises:
        LogWriteError: the file cannot be created or written; also raised by the next call
            (or by :meth:`close`) after the writer thread failed on a message.
    """

    def __init__(self, path: str | Path, run: Mapping[str, Any], *, start_ns: int | None = None) -> None:
        self.path = Path(path)
        """The file being written."""
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        """Wall-clock ns of t = 0."""
        self._error: BaseException | None = None
        self._closed = False
        self._last_t = 0.0
        # The cycle whose samples are in but whose summary is not: [cycle, first tick, last tick, t].
        self._open_cycle: list[Any] | None = None
        self._cycles_logged = 0
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise LogWriteError(f"cannot create run log {self.path}: {exc}") from exc
        try:
            self._mcap = Writer(
                self._file, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD, enable_data_crcs=True
            )
            # One chunk a cycle: the writer's in-memory list of chunk indexes grew without end.
            self._chunk_indexes = spill_chunk_indexes(self._mcap)
            self._mcap.start(profile="", library=LIBRARY)
            self._channels: dict[str, int] = {}
            for topic in TOPICS:
                schema_id = self._mcap.register_schema(SCHEMAS[topic]["title"], "jsonschema", schema_bytes(topic))
                self._channels[topic] = self._mcap.register_channel(topic, "json", schema_id)
            self._mcap.add_metadata("run", _metadata({"start_ns": self.start_ns, **run}))
            self._file.flush()
        except (OSError, TypeError, ValueError) as exc:
            self._file.close()
            raise LogWriteError(f"cannot start run log {self.path}: {exc}") from exc
        self._sequence = dict.fromkeys(self._channels.values(), 0)
        # A deque the loop appends to without waking anyone; the writer thread drains it
        # every _POLL_S or when a cycle asks. A queue that signals every put would cost the
        # loop a thread switch per tick.
        self._pending: deque = deque()
        self._put = self._pending.append
        self._wake = threading.Event()
        self._ch_sample = self._channels[TOPIC_SAMPLE]
        self._ch_cycle = self._channels[TOPIC_CYCLE]
        self._thread = threading.Thread(target=self._drain, name=f"runlog:{self.path.name}", daemon=True)
        self._thread.start()
        # A process that ends with the log open (an uncaught exception) still finishes the file.
        atexit.register(self._close_at_exit)

    # --- the loop's side -------------------------------------------------------------

    def sample(self, message: Mapping[str, Any]) -> None:
        """Log one tick on ``/bench/sample`` (cycle, tick, t, command, response, ref, …)."""
        if self._error is not None or self._closed:
            self._raise()
        self._put((self._ch_sample, message))

    def trace(self, message: Mapping[str, Any]) -> None:
        """Log one cycle's axis-major arrays on ``/bench/trace``."""
        self._send(TOPIC_TRACE, message)

    def model(self, message: Mapping[str, Any]) -> None:
        """Log a model estimate / controller on ``/bench/model``."""
        self._send(TOPIC_MODEL, message)

    def event(self, message: Mapping[str, Any]) -> None:
        """Log a fault, operator action or state change on ``/bench/event``."""
        self._send(TOPIC_EVENT, message)

    def bus_stats(self, message: Mapping[str, Any]) -> None:
        """Log the cumulative bus counters on ``/bus/stats``."""
        self._send(TOPIC_BUS_STATS, message)

    def cycle(self, message: Mapping[str, Any]) -> None:
        """Log a cycle's summary on ``/bench/cycle`` and wait until the cycle is in the file.

        Raises:
            LogWriteError: the writer thread failed on this or an earlier message.
        """
        self._send(TOPIC_CYCLE, message)
        self._sync()

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Attach a file (motion table, tuned table, model) to the log.

        Args:
            name: the attachment's file name (``"motion.toml"``).
            data: its content.
            media_type: its MIME type (``"application/toml"``).
        """
        self._send(None, (str(name), bytes(data), str(media_type)))

    def flush(self) -> None:
        """Wait until every message handed over so far is in the file."""
        self._sync()

    def close(self, result: Mapping[str, Any] | None = None) -> None:
        """Write metadata ``result``, finish the file (summary and indexes) and close it.

        Idempotent, and safe from a ``finally`` after an exception: the file is finished
        whatever failed before. A writer-thread error not yet raised is raised here, after
        the file is closed.

        Args:
            result: the run's outcome (verdict, cycles, ticks, …), each value JSON-encoded.
        """
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self._close_at_exit)
        self._put((_STOP, None if result is None else dict(result)))
        self._wake.set()
        self._thread.join()
        try:
            self._mcap.finish()
        except (OSError, ValueError) as exc:
            self._remember(exc)
        finally:
            try:
                self._file.close()
            except OSError as exc:
                self._remember(exc)
            if self._chunk_indexes is not None:
                self._chunk_indexes.close()
        if self._error is not None:
            self._raise()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- internals --------------------------------------------------------------------

    def _close_at_exit(self) -> None:
        try:
            self.close({"verdict": "unfinished", "reason": "the process exited with its run log still open"})
        except LogWriteError:
            pass  # at exit there is no one left to tell; `bench logs verify` will

    def _send(self, topic: str | None, message: Any) -> None:
        if self._error is not None or self._closed:
            self._raise()
        self._put((self._channels[topic] if topic else None, message))

    def _sync(self) -> None:
        done = threading.Event()
        self._send(None, (_FLUSH, done))
        self._wake.set()
        while not done.wait(1.0):
            if not self._thread.is_alive():
                break
        if self._error is not None:
            self._raise()

    def _remember(self, exc: BaseException) -> None:
        if self._error is None:
            self._error = exc

    def _raise(self) -> None:
        error, self._error = self._error, None
        if error is None:
            raise LogWriteError(f"run log {self.path} is closed")
        raise LogWriteError(f"run log {self.path}: {error}") from error

    def _drain(self) -> None:
        """The writer thread: encode and write until ``close`` says stop."""
        pending, write, wake = self._pending, self._write, self._wake
        while True:
            if not pending:
                wake.wait(_POLL_S)
                wake.clear()
                continue
            channel_id, message = pending.popleft()
            if channel_id is _STOP:
                self._guarded(self._finish, message)
                return
            if channel_id is not None:
                self._guarded(write, channel_id, message)
            elif message[0] is _FLUSH:
                self._guarded(self._mcap.flush)
                message[1].set()
            else:
                name, data, media_type = message
                log_time = self.start_ns + round(self._last_t * 1e9)
                self._guarded(self._mcap.add_attachment, log_time, log_time, name, media_type, data)

    def _guarded(self, call: Any, *args: Any) -> None:
        try:
            call(*args)
        except Exception as exc:  # noqa: BLE001 - kept for the loop's next call, never lost
            self._remember(exc)

    def _finish(self, result: dict[str, Any] | None) -> None:
        """Close a cycle left open, then write metadata ``result`` (when there is one)."""
        closed_one = self._open_cycle is not None
        if closed_one:
            cycle, first, last, t = self._open_cycle
            self._write(self._channels[TOPIC_CYCLE], {
                "cycle": cycle, "t": t, "ticks": last - first + 1, "first_tick": first - 1, "verdict": INTERRUPTED,
                "reason": "the log was closed before the cycle ended; ticks counts the samples logged"})
        if result is None:
            return
        if closed_one or result.get("verdict") in (INTERRUPTED, "unfinished"):
            result = {**result, "cycles_logged": self._cycles_logged}
        self._mcap.add_metadata("result", _metadata(result))

    def _write(self, channel_id: int, message: Mapping[str, Any]) -> None:
        try:
            t = message["t"]
        except (KeyError, TypeError):
            topic = next(name for name, cid in self._channels.items() if cid == channel_id)
            raise ValueError(f"a {topic} message needs 't' (s since the run start): {message!r:.120}") from None
        self._last_t = t
        stamp = self.start_ns + round(t * 1e9)
        sequence = self._sequence[channel_id]
        self._sequence[channel_id] = sequence + 1
        self._mcap.add_message(channel_id, stamp, encode(message), stamp, sequence)
        if channel_id == self._ch_sample:
            cycle, tick = message.get("cycle"), message.get("tick")
            if isinstance(cycle, int) and isinstance(tick, int):
                if self._open_cycle is None or self._open_cycle[0] != cycle:
                    self._open_cycle = [cycle, tick, tick, t]
                else:
                    self._open_cycle[2:] = [tick, t]
        elif channel_id == self._ch_cycle:
            self._cycles_logged += 1
            self._open_cycle = None
