"""The MCAP run-log writer: what the runner logs is what any MCAP reader reads back.

``write_run`` (also used by the other ``test_logs_*`` files) logs a synthetic run the way
the runner does — a sample per tick, a trace, a model, bus stats and a summary per cycle —
so the log format is tested before and independently of the runner.
"""

from __future__ import annotations

import json
import queue
import threading
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from logs.reader import RunReader
from logs.schema import SCHEMAS, TOPICS
from logs.writer import LogWriteError, RunLog

START_NS = 1_700_000_000_000_000_000
DT = 0.01


def write_run(
    path: Path,
    cycles: int = 3,
    ticks: int = 50,
    axes: int = 2,
    seed: int = 0,
    *,
    skip_cycle: int | None = None,
    drop_tick: int | None = None,
    drop_counted: bool = False,
    bad_sample: dict[str, Any] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Log a synthetic run whose tracking error shrinks every cycle; returns what was logged.

    Args:
        skip_cycle: log this cycle's samples but not its summary (a missing cycle).
        drop_tick: leave this global tick out of the samples.
        drop_counted: count the dropped tick as a lost frame in the cycle's faults.
        bad_sample: fields merged into the first sample (a schema violation).
    """
    rng = np.random.default_rng(seed)
    logged: dict[str, list[dict[str, Any]]] = {topic: [] for topic in TOPICS}
    run = {"procedure": "learn", "rig": "demo", "transport": "virtual", "seed": seed, "parameters": {"gain": 0.5}}
    log = RunLog(path, run, start_ns=START_NS)
    log.attach("motion.toml", b"[motion]\nlaw = 'quintic'\n", "application/toml")
    table = np.round(2048 + 1000 * np.sin(np.linspace(0, np.pi, ticks))[None, :] * np.ones((axes, 1))).astype(int)
    tick = 0  # the clock: a cycle starting at tick n logs the scans of ticks n+1 .. n+ticks
    for cycle in range(cycles):
        first_tick, gain = tick, 0.5**cycle
        commands, responses = [], []
        for k in range(ticks):
            tick += 1
            command = table[:, k]
            response = np.round(command - gain * 40 * np.sin(k / 5) + rng.normal(0, 1, axes)).astype(int)
            commands.append(command)
            responses.append(response)
            sample = {
                "cycle": cycle,
                "tick": tick,
                "t": tick * DT,
                "command": command.tolist(),
                "response": response.tolist(),
                "ref": 3900,
            }
            if bad_sample and tick == 1:
                sample.update(bad_sample)
            if tick != drop_tick:
                log.sample(sample)
                logged["/bench/sample"].append(sample)
        error = np.array(commands).T - np.array(responses).T
        t_end = tick * DT
        trace = {"cycle": cycle, "t": t_end, "command": np.array(commands).T.tolist(),
                 "response": np.array(responses).T.tolist(), "error": error.tolist()}
        model = {"t": t_end, "cycle": cycle, "theta": [0.9 - 0.1 * gain, 0.1 * (1 + cycle)], "p_trace": 100 * gain,
                 "controller": {"kp": 1.0 + cycle}}
        stats = {"t": t_end, "frames_tx": tick, "frames_rx": tick, "lost": 0, "duplicate": 0, "out_of_order": 0,
                 "mux_slips": 0, "overruns": 0, "timeouts": 0}
        dropped_here = drop_tick is not None and first_tick < drop_tick <= tick
        summary = {
            "cycle": cycle, "t": t_end, "ticks": ticks, "first_tick": first_tick, "verdict": "ok",
            "peak_error": np.abs(error).max(axis=1).tolist(), "mean_error": np.abs(error).mean(axis=1).tolist(),
            "faults": {"lost": 1 if dropped_here and drop_counted else 0, "mux_slips": 0},
            "sp1": 1.0 + 0.1 * cycle, "duration_s": ticks * DT,
        }
        for topic, message, send in (
            ("/bench/trace", trace, log.trace),
            ("/bench/model", model, log.model),
            ("/bus/stats", stats, log.bus_stats),
        ):
            send(message)
            logged[topic].append(message)
        if cycle == 1:
            event = {"t": t_end, "cycle": cycle, "kind": "note", "message": "half way", "data": {"k": 1}}
            log.event(event)
            logged["/bench/event"].append(event)
        if cycle != skip_cycle:
            log.cycle(summary)
            logged["/bench/cycle"].append(summary)
    log.close(result={"verdict": "ok", "cycles": cycles, "ticks": tick})
    return logged


def _mcap_messages(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """Every message through the mcap library's own reader, CRCs checked."""
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as handle:
        for _, channel, message in make_reader(handle, validate_crcs=True).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


def test_every_logged_message_reads_back_through_the_mcap_library(tmp_path: Path) -> None:
    logged = write_run(tmp_path / "run.mcap", cycles=3, ticks=40)
    read = _mcap_messages(tmp_path / "run.mcap")
    for topic in TOPICS:
        assert [m for _, m in read.get(topic, [])] == logged[topic], topic
    assert len(read["/bench/cycle"]) == 3
    assert len(read["/bench/sample"]) == 3 * 40
    # log time is the run's start plus the tick clock's t
    for log_time, message in read["/bench/sample"]:
        assert log_time == START_NS + round(message["t"] * 1e9)


def test_metadata_and_attachments_are_stored_json_encoded(tmp_path: Path) -> None:
    write_run(tmp_path / "run.mcap")
    with open(tmp_path / "run.mcap", "rb") as handle:
        reader = make_reader(handle)
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    assert json.loads(metadata["run"]["parameters"]) == {"gain": 0.5}
    assert json.loads(metadata["run"]["procedure"]) == "learn"
    assert json.loads(metadata["run"]["start_ns"]) == START_NS
    assert json.loads(metadata["result"]["cycles"]) == 3
    assert [(a.name, a.media_type) for a in attachments] == [("motion.toml", "application/toml")]
    assert attachments[0].data.startswith(b"[motion]")


def test_every_message_of_a_run_validates_against_its_topic_schema(tmp_path: Path) -> None:
    logged = write_run(tmp_path / "run.mcap")
    for topic in TOPICS:
        validator = jsonschema.Draft202012Validator(SCHEMAS[topic])
        assert SCHEMAS[topic]["title"]
        for message in logged[topic]:
            validator.validate(message)
    with open(tmp_path / "run.mcap", "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == dict.fromkeys(TOPICS, "json")
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}


def test_schemas_type_numbers_as_plottable_paths_and_accept_procedure_fields() -> None:
    sample = jsonschema.Draft202012Validator(SCHEMAS["/bench/sample"])
    cycle = jsonschema.Draft202012Validator(SCHEMAS["/bench/cycle"])
    assert SCHEMAS["/bench/sample"]["properties"]["response"]["items"] == {"type": "number"}
    ok = {"cycle": 0, "t": 1.0, "ticks": 10, "first_tick": 0, "verdict": "ok", "datum": [1, 2], "sp3": 0.5, "extra": "x"}
    assert cycle.is_valid(ok)
    assert not cycle.is_valid({**ok, "sp3": "fast"})
    assert not sample.is_valid({"cycle": 0, "tick": -1, "t": 0.0, "command": [1], "response": [1]})


def test_each_completed_cycle_is_in_the_file_before_close(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    log = RunLog(path, {"procedure": "play"}, start_ns=START_NS)
    for cycle in range(2):
        for k in range(30):
            tick = 30 * cycle + k + 1
            log.sample({"cycle": cycle, "tick": tick, "t": tick * DT, "command": [1], "response": [1]})
        log.cycle({"cycle": cycle, "t": 0.3 * (cycle + 1), "ticks": 30, "first_tick": 30 * cycle, "verdict": "ok"})
        # A second reader sees the cycle at once, as it would after a SIGKILL here.
        with RunReader(path) as reader:
            assert not reader.finished
            assert [c["cycle"] for c in reader.cycles()] == list(range(cycle + 1))
            assert reader.counts()["/bench/sample"] == 30 * (cycle + 1)
    log.close()
    with RunReader(path) as reader:
        assert reader.finished


def test_a_message_the_writer_thread_cannot_encode_is_raised_at_the_next_call(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "run.mcap", {"procedure": "play"}, start_ns=START_NS)
    log.sample({"cycle": 0, "tick": 0, "t": 0.0, "command": [1], "response": [object()]})
    with pytest.raises(LogWriteError, match="object is not JSON serialisable"):
        log.flush()  # waits for the writer thread, so the error is there by now
    log.sample({"cycle": 0, "tick": 2, "t": 0.02, "command": [1], "response": [1]})  # the writer goes on
    log.close()
    with RunReader(tmp_path / "run.mcap") as reader:
        assert reader.finished
        assert [m["tick"] for m in reader.messages("/bench/sample")] == [2]


def test_an_error_not_yet_raised_is_raised_by_close_after_the_file_is_finished(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "run.mcap", {"procedure": "play"}, start_ns=START_NS)
    log.event({"kind": "fault", "message": "no time"})
    with pytest.raises(LogWriteError, match=r"a /bench/event message needs 't'"):
        log.close(result={"verdict": "error"})
    log.close()  # idempotent
    with RunReader(tmp_path / "run.mcap") as reader:
        assert reader.finished and reader.result == {"verdict": "error"}


def test_close_in_a_finally_after_a_failure_still_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError, match="rig fault"):
        log = RunLog(path, {"procedure": "play"}, start_ns=START_NS)
        try:
            log.sample({"cycle": 0, "tick": 0, "t": 0.0, "command": [1], "response": [1]})
            raise RuntimeError("rig fault")
        finally:
            log.close(result={"verdict": "aborted"})
    with pytest.raises(LogWriteError, match="closed"):
        log.sample({"cycle": 0, "tick": 1, "t": 0.01, "command": [1], "response": [1]})
    with RunReader(path) as reader:
        # The cycle in progress is closed with a summary saying so, and the result counts it.
        assert reader.finished and reader.result == {"verdict": "aborted", "cycles_logged": 1}
        assert reader.counts()["/bench/sample"] == 1
        (summary,) = reader.cycles()
        assert summary["verdict"] == "interrupted" and summary["ticks"] == 1


def test_numpy_values_are_logged_and_non_finite_numbers_become_null(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "run.mcap", {"parameters": {"table": np.arange(3)}}, start_ns=START_NS)
    log.sample({"cycle": np.int64(0), "tick": 0, "t": np.float64(0.0), "command": np.array([1, 2]),
                "response": [float("nan"), 2.0]})
    log.close()
    with RunReader(tmp_path / "run.mcap") as reader:
        assert reader.messages("/bench/sample") == [
            {"cycle": 0, "tick": 0, "t": 0.0, "command": [1, 2], "response": [None, 2.0]}
        ]
        assert reader.run["parameters"] == {"table": [0, 1, 2]}


@pytest.mark.parametrize("encoder", ["orjson", "stdlib"])
def test_both_encoders_give_the_same_values(monkeypatch: pytest.MonkeyPatch, encoder: str) -> None:
    import logs.writer

    if encoder == "stdlib":
        monkeypatch.setattr(logs.writer, "orjson", None)
    elif logs.writer.orjson is None:
        pytest.skip("orjson is not installed (the standard library encodes instead)")
    message = {"t": 0.1, "x": [1e-5, 1 / 3, -0.0, 2**53], "n": np.float32(0.5), "a": np.arange(3).reshape(3, 1)[::2],
               "bad": [float("inf"), np.nan], 7: "int key", "s": "µs ✓"}
    assert json.loads(logs.writer.encode(message)) == {
        "t": 0.1, "x": [1e-5, 1 / 3, -0.0, 2**53], "n": 0.5, "a": [[0], [2]], "bad": [None, None], "7": "int key",
        "s": "µs ✓",
    }
    with pytest.raises(TypeError, match="object is not JSON serialisable"):
        logs.writer.encode({"t": object()})


def test_a_log_that_cannot_be_created_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(LogWriteError, match="cannot create run log"):
        RunLog(tmp_path / "file" / "run.mcap", {})


def test_bench_sample_call_cost(benchmark: Any, tmp_path: Path) -> None:
    """Caller-side cost of ``sample`` (the writer thread's work is measured by the loop benchmarks)."""
    log = RunLog(tmp_path / "run.mcap", {"procedure": "bench"}, start_ns=START_NS)
    message = {"cycle": 0, "tick": 0, "t": 0.0, "command": [2048, 2048, 2048], "response": [2047, 2049, 2050], "ref": 3900}

    def thousand_samples() -> None:
        for _ in range(1000):
            log.sample(message)

    # Drain between rounds, as every cycle does: a backlog of millions is no real run.
    benchmark.pedantic(thousand_samples, setup=log.flush, rounds=200, iterations=1)
    log.close()


def _lockstep(ticks: int, log: RunLog | None) -> None:
    """A loop shaped like the runner's: send a command, block for the rig's reply, log."""
    to_rig: queue.SimpleQueue = queue.SimpleQueue()
    to_bench: queue.SimpleQueue = queue.SimpleQueue()
    a = np.array([[0.9, 0.05], [0.0, 0.95]])

    def rig() -> None:
        state = np.zeros(2)
        while (command := to_rig.get()) is not None:
            for _ in range(30):  # sub-steps: ~60 µs a tick in all, a loop of ~10 kHz
                state = a @ state + 0.1 * command
            to_bench.put(np.round(state).astype(int))

    thread = threading.Thread(target=rig)
    thread.start()
    command = np.array([2048, 2048])
    for tick in range(ticks):
        to_rig.put(command)
        response = to_bench.get()
        if log is not None:
            log.sample({"cycle": tick // 1000, "tick": tick, "t": tick * 1e-3, "command": command.tolist(),
                        "response": response.tolist()})
            if tick % 1000 == 999:
                log.cycle({"cycle": tick // 1000, "t": tick * 1e-3, "ticks": 1000, "first_tick": tick - 999,
                           "verdict": "ok"})
    to_rig.put(None)
    thread.join()


def test_bench_lockstep_loop_without_logging(benchmark: Any) -> None:
    benchmark.pedantic(_lockstep, args=(5000, None), rounds=3, iterations=1)


def test_bench_lockstep_loop_with_logging(benchmark: Any, tmp_path: Path) -> None:
    log = RunLog(tmp_path / "run.mcap", {"procedure": "bench"}, start_ns=START_NS)
    benchmark.pedantic(_lockstep, args=(5000, log), rounds=3, iterations=1)
    log.close()
