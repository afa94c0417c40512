"""`bench run play` end to end: the CLI contract, the MCAP log read back, faults kept out of the data."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
from collections import Counter

import pytest
from mcap.reader import make_reader

from bench.cli import main
from bench.procedures.base import CyclePlan
from bench.procedures.play import Play
from bench.runner import Runner
from bench.session import open_rig, resolve_profile
from drivers.errors import BadValue
from logs.inspect import axis_names
from logs.reader import RunReader


def read_log(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(ch.topic, json.loads(msg.data)) for _, ch, msg in reader.iter_messages()]
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return messages, summary, metadata


def run_cli(capsys, *args):
    try:
        code = main(["run", "play", *args])
    except SystemExit as exc:  # argparse refused an option
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_play_json_contract_and_one_message_per_cycle_and_tick(tmp_path, capsys):
    log = tmp_path / "play.mcap"
    code, out, err = run_cli(capsys, "--rig", "demo", "--cycles", "3", "--seed", "1", "--out", str(log), "--json")
    assert code == 0, err
    result = json.loads(out)
    for key in ("procedure", "rig", "transport", "cycles", "ticks", "log", "verdict", "peak_error"):
        assert key in result
    assert (result["procedure"], result["rig"], result["transport"], result["verdict"]) == ("play", "demo", "virtual", "ok")
    assert result["cycles"] == 3 and result["log"] == str(log)
    assert err.count("cycle ") == 3  # one progress line per cycle on stderr
    messages, summary, metadata = read_log(log)
    topics = Counter(topic for topic, _ in messages)
    assert topics["/bench/cycle"] == 3
    assert topics["/bench/sample"] == result["ticks"]
    assert [m["tick"] for t, m in messages if t == "/bench/sample"] == list(range(1, result["ticks"] + 1))
    assert json.loads(metadata["run"]["procedure"]) == "play"
    assert json.loads(metadata["result"]["verdict"]) == "ok"
    assert summary is not None and summary.statistics.message_count == len(messages)


def test_same_seed_same_logged_samples(tmp_path, capsys):
    logs = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}.mcap"
        assert run_cli(capsys, "--cycles", "2", "--seed", "9", "--out", str(path), "--quiet")[0] == 0
        logs.append([m for t, m in read_log(path)[0] if t == "/bench/sample"])
    assert logs[0] == logs[1]


def test_faulted_cycles_are_repeated_and_slipped_scans_never_logged(tmp_path, capsys):
    log = tmp_path / "faults.mcap"
    # --max-spoiled-pct 0: any spoiled sample spoils its cycle (the default keeps the cycle, below).
    code, out, _ = run_cli(capsys, "--cycles", "3", "--fault", "mux-slip:tick=300", "--fault", "drop:tick=800",
                           "--max-spoiled-pct", "0", "--out", str(log), "--json", "--quiet")
    result = json.loads(out)
    assert code == 0 and result["cycles"] == 3
    assert result["cycles_attempted"] > 3
    assert result["injected"]["mux-slip"] >= 1 and result["injected"]["drop"] >= 1
    assert result["link"]["resyncs"] == result["injected"]["mux-slip"]
    assert result["link"]["lost"] == result["injected"]["drop"]
    messages, _, _ = read_log(log)
    samples = [m for t, m in messages if t == "/bench/sample"]
    assert all(m["ref"] == 3900 for m in samples)
    assert len(samples) == result["link"]["scans"] - 1  # every delivered scan but tick 0, nothing else
    verdicts = Counter(m["verdict"] for t, m in messages if t == "/bench/cycle")
    assert verdicts["ok"] == 3 and verdicts["repeat"] == result["cycles_attempted"] - 3
    assert any(t == "/bench/event" and m["kind"] == "fault" for t, m in messages)


def test_a_slip_or_a_lost_frame_spoils_its_samples_not_the_cycle_play_keeps(tmp_path, capsys):
    log = tmp_path / "kept.mcap"
    code, out, _ = run_cli(capsys, "--cycles", "3", "--fault", "mux-slip:tick=300", "--fault", "drop:tick=800",
                           "--out", str(log), "--json", "--quiet")
    result = json.loads(out)
    assert code == 0 and result["cycles"] == result["cycles_attempted"] == 3  # nothing repeated
    assert result["bad_samples_logged"] == 0
    messages, _, _ = read_log(log)
    samples = [m for t, m in messages if t == "/bench/sample"]
    assert all(m["ref"] == 3900 for m in samples)  # the slipped scans are not among them
    assert len(samples) == result["link"]["scans"] - 1
    cycles = [m for t, m in messages if t == "/bench/cycle"]
    assert [c["verdict"] for c in cycles] == ["ok"] * 3
    spoiled = [c.get("spoiled_samples", 0) for c in cycles]
    ticks = sum(c["ticks"] for c in cycles)
    assert sum(spoiled) == ticks - len(samples) and 0 < sum(spoiled) < 0.05 * ticks
    assert any(t == "/bench/event" and m["kind"] == "fault" and m["data"].get("action") == "samples marked spoiled"
               for t, m in messages)


def test_too_many_spoiled_samples_repeat_the_cycle_up_to_max_repeats(tmp_path, capsys):
    code, out, _ = run_cli(capsys, "--cycles", "2", "--fault", "mux-slip:every=20", "--max-repeats", "2",
                           "--out", str(tmp_path / "r.mcap"), "--json", "--quiet")
    result = json.loads(out)
    assert code == 1 and result["verdict"] == "fault" and result["cycles"] == 0
    assert result["cycles_attempted"] == 3 and "3 spoiled cycles in a row" in result["reason"]


def test_bad_input_is_a_clear_error_with_exit_code_2(tmp_path, capsys):
    code, _, err = run_cli(capsys, "--rig", "no-such-rig", "--out", str(tmp_path / "x.mcap"))
    assert code == 2 and "no-such-rig" in err and "Traceback" not in err
    code, _, err = run_cli(capsys, "--fault", "mux-slip:rate=2", "--out", str(tmp_path / "x.mcap"))
    assert code == 2 and "rate" in err
    code, _, err = run_cli(capsys, "--transport", "tcp:1", "--out", str(tmp_path / "x.mcap"))
    assert code == 2 and "transport" in err
    with pytest.raises(SystemExit) as exc:
        main(["run", "play", "--cycles", "0"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:  # numpy's generators take no negative seed (a traceback before)
        main(["run", "play", "--seed", "-1"])
    assert exc.value.code == 2 and "--seed" in capsys.readouterr().err
    with pytest.raises(BadValue, match="seed"):
        with open_rig("demo", seed=-1):
            pass
    for procedure, option in (("sweep", "--param=rise=1"), ("identify", "--motion=demo"), ("selftune", "--param=x=1")):
        with pytest.raises(SystemExit) as exc:  # they make their own test signals: a motion would be ignored
            main(["run", procedure, option])
        assert exc.value.code == 2 and option.split("=")[0] in capsys.readouterr().err


def test_a_rig_that_never_answers_is_exit_code_3_not_bad_input(tmp_path, capsys):
    # Nothing serves this channel: the input is fine, the rig is not (a script may retry).
    log = tmp_path / "x.mcap"
    code, _, err = run_cli(capsys, "--transport", "virtual:nobody-serves-this", "--out", str(log), "--quiet")
    assert code == 3 and "rig error: no node 1 answers" in err
    assert not log.exists()


def test_a_run_that_fails_says_why_on_stderr_and_in_its_result(tmp_path, capsys):
    code, out, err = run_cli(capsys, "--fault", "stop:tick=300", "--out", str(tmp_path / "x.mcap"), "--quiet", "--json")
    result = json.loads(out)
    assert code == 1 and result["verdict"] == "fault"
    assert result["reason"].startswith("RigFault: node 1 lost") and f"fault: {result['reason']}" in err
    code, out, err = run_cli(capsys, "--fault", "mux-slip:rate=0.5", "--out", str(tmp_path / "y.mcap"), "--quiet")
    assert code == 1 and "spoiled cycles in a row: giving up; the last: multiplexer slip at tick" in err
    assert "reference has drifted" not in err  # a slipped slot reads another input, far from REF
    code, _, err = run_cli(capsys, "--fault", "ref-drift:rate=0.01", "--out", str(tmp_path / "z.mcap"), "--quiet")
    assert code == 1 and "expected REF 3900 ± 40 (+5.0%: or the ADC reference has drifted)" in err


def test_a_command_outside_the_channel_limits_stops_before_anything_is_sent():
    with open_rig("demo") as rig:
        scans_before = rig.iface.counters.scans
        runner = Runner(rig, Play([[2048, 2048], [2048, 4095 + 1]], cycles=1))
        result = runner.run()
        assert result["verdict"] == "fault" and result["ticks"] == 0
        assert rig.iface.counters.scans == scans_before  # not one tick was played
        with pytest.raises(BadValue, match="axis u1 sample 1"):
            runner._checked(runner.procedure.table, 0)


class _ClosedLoop:
    """A proportional controller on axis 0 through the runner's closed-loop path."""

    name = "closed-loop"

    def __init__(self):
        self.cycles, self.errors, self.seen_ticks = 0, [], []

    def plan_cycle(self, cycle):
        def control(i, scan):
            self.seen_ticks.append(scan.tick)
            return [min(4095, max(0, 2048 + int(0.8 * (3000 - scan.codes[0])))), 2048]
        return CyclePlan(ticks=100, control=control)

    def finish_cycle(self, data):
        self.cycles += 1
        self.errors.append(int(abs(3000 - data.response[-1, 0])))
        return {"final_error": self.errors[-1]}

    @property
    def done(self):
        return self.cycles >= 2

    def result(self):
        return {"verdict": "ok"}


def test_emergency_stop_puts_dacs_safe_and_stops_the_clock():
    with open_rig("demo") as rig:
        proc = _ClosedLoop()
        runner = Runner(rig, proc, on_cycle=lambda state, summary: runner.emergency_stop())
        result = runner.run()
        assert result["verdict"] == "estop" and result["cycles"] == 1
        assert rig.iface.dac.read() == tuple(rig.profile.safe_codes)
        assert rig.iface.tick is None  # clock stopped


class _CollectorWatch(Play):
    """`Play`, noting inside each cycle whether the garbage collector may run there."""

    def finish_cycle(self, data):
        self.collector_on.append(gc.isenabled())
        return super().finish_cycle(data)


def test_realtime_runs_collect_garbage_between_cycles_never_inside_one():
    full_collections = []

    def record(phase, info):
        if phase == "stop" and info["generation"] == 2:
            full_collections.append(info)

    gc.callbacks.append(record)
    try:
        for mode, expected in (("realtime", False), ("lockstep", True)):
            full_collections.clear()
            with open_rig("demo", mode=mode, interval_s=0.005) as rig:
                proc = _CollectorWatch([[2048, 2048]] * 20, 3)
                proc.collector_on = []
                assert Runner(rig, proc).run()["verdict"] == "ok"
            assert proc.collector_on == [expected] * 3, mode
            if mode == "realtime":
                assert len(full_collections) >= 3  # one before each cycle
            assert gc.isenabled()  # given back after the run
    finally:
        gc.callbacks.remove(record)


def test_closed_loop_cycles_use_the_newest_scan():
    with open_rig("demo") as rig:
        proc = _ClosedLoop()
        result = Runner(rig, proc).run()
    assert result["verdict"] == "ok" and result["ticks"] == 200
    assert proc.seen_ticks == list(range(200))  # tick i's command saw the scan of tick i
    assert proc.errors[-1] == pytest.approx(3000 - 2471, abs=6)  # P-control steady state: y = (2048 + 0.8·3000) / 1.8


def test_bench_help_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "bench", "run", "play", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--transport" in out.stdout and "--fault" in out.stdout


def test_learn_logs_a_trace_per_cycle_and_attaches_motion_and_tuned_table(tmp_path, capsys):
    log = tmp_path / "learn.mcap"
    code = main(["run", "learn", "--learn-cycles", "4", "--out", str(log), "--json", "--quiet"])
    out, err = capsys.readouterr()
    assert code in (0, 1), err
    result = json.loads(out)
    messages, _, _ = read_log(log)
    traces = [m for t, m in messages if t == "/bench/trace"]
    assert len(traces) == result["cycles"] and {"command", "response", "error"} <= set(traces[0])
    with open(log, "rb") as f:
        attached = {a.name: a.data for a in make_reader(f).iter_attachments()}
    # The motion, the rig profile the run used (its calibration), the tuned table.
    assert list(attached) == ["demo.toml", "demo.profile.toml", "tuned-table.csv"]
    assert attached["demo.profile.toml"].decode() == resolve_profile("demo").text
    with RunReader(log) as reader:
        assert axis_names(reader, 2) == ["u0", "u1"] and axis_names(reader, 3) == ["axis 0", "axis 1", "axis 2"]


def test_plant_params_reach_the_embedded_rig_and_bad_keys_are_named(tmp_path, capsys):
    quiet = ["--cycles", "1", "--json", "--quiet", "--out", str(tmp_path / "p.mcap")]
    assert main(["run", "play", "--plant-param", "noise_codes=0", *quiet]) == 0
    noiseless = json.loads(capsys.readouterr()[0])
    assert main(["run", "play", "--plant-param", "noise_codes=40", *quiet]) == 0
    noisy = json.loads(capsys.readouterr()[0])
    assert noisy["mean_error"][0] > noiseless["mean_error"][0] + 10
    assert main(["run", "play", "--plant-param", "bogus=1", *quiet]) == 2
    assert "plant.bogus" in capsys.readouterr()[1]
    assert main(["run", "play", "--plant-param", "noise_codes", *quiet]) == 2


# A number beyond the range is no fault: the envelope limits it (tests/test_envelope.py).
@pytest.mark.parametrize("bad", [[float("nan"), 2048], ["x", 2048], [2048]])
def test_a_closed_loop_command_outside_the_limits_is_a_clear_fault(bad):
    class _Bad(_ClosedLoop):
        def plan_cycle(self, cycle):
            return CyclePlan(ticks=5, control=lambda i, scan: bad if i == 3 else [2048, 2048])

    with open_rig("demo") as rig:
        runner = Runner(rig, _Bad())
        result = runner.run()
        assert result["verdict"] == "fault" and result["cycles"] == 0
        with pytest.raises(BadValue, match="tick 3|sample 3"):
            runner._checked_tick(bad, 0, 3)
