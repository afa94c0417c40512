"""The fault campaign (issue 12, SPEC §5.3, §12): every fault injected, detected, acted on; no bad sample kept.

Each case runs `bench run PROCEDURE … --fault SPEC --json` through the real CLI against the
embedded rig (or, cross-process, a `bench rig serve` over interface-local UDP multicast) and
checks the ``faults`` accounting of the result: what the node injected, what the bench
detected, the action, and ``bad_samples_logged == 0`` — no scan a fault spoiled reached a
procedure as good data. A rig in another process cannot tell the bench which scans it
spoiled: there the case gives `bench rig serve` a ``--fault-record``, and the record (what
the node injected, which ticks it spoiled) is compared with the run's log, read back. Faults
fire at fixed ticks (or every N ticks) placed in the cycle the case wants, so every case is
deterministic.

CI runs a representative subset (`CASES`): every fault once on each rig with ``play`` in
lockstep, each procedure with a couple of faults (the stuck valve in all four), realtime and
cross-process with a few each. The full matrix — every fault × rig × procedure × clock mode
— and the no-false-finding sweep are a script::

    python tests/test_campaign_faults.py --full      # both tables of docs/reliability.md
    python tests/test_campaign_faults.py --clean     # the no-false-finding sweep alone
    python tests/test_campaign_faults.py --sticks    # which sticks the valve test finds, by their effect
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.motion import load_motion, parse_params
from bench.procedures.speedup import SpeedupSettings
from bench.runner import bad_samples, logged_good_ticks
from bench.session import resolve_profile, rig_process
from logs.reader import RunReader

RIGS = ("demo", "robot", "mill")
NODE_FAULTS = ("mux-slip", "drop", "duplicate", "delay", "ref-drift", "stop", "error-frame")
PLANT_FAULTS = {"demo": (), "robot": ("spike", "valve-stick"), "mill": ("spike", "valve-stick")}


@dataclass(frozen=True)
class Case:
    """One campaign run: a fault on a rig during a procedure, in a clock mode, in or across processes."""

    fault: str
    rig: str
    procedure: str = "play"
    mode: str = "lockstep"
    remote: bool = False
    params: tuple[str, ...] = field(default=())
    """Motion parameters (``--param``), e.g. a shorter rise for realtime cases."""
    cycles: int = 6
    """Cycles of play / learning cycles + 1 of learn / speed-up cycles of speedup."""

    @property
    def id(self) -> str:
        return f"{self.fault}-{self.rig}-{self.procedure}-{self.mode}{'-udp' if self.remote else ''}"


def cycle_lengths(case: Case) -> list[int]:
    """Ticks of each of the case's cycles (selftune: its 0.5 s cycles; speedup: re-timed each cycle)."""
    return [n for n, _ in _cycles(case)]


def _cycles(case: Case) -> list[tuple[int, tuple[int, int] | None]]:
    """Per cycle of the case: its ticks, and the rows of its motion's first tuned segment (None for selftune)."""
    profile = resolve_profile(case.rig)
    if case.procedure == "selftune":
        return [(round(0.5 / profile.sample_interval_s), None)] * case.cycles
    name = "mill-square" if case.rig == "mill" else profile.default_motion
    motion = load_motion(name, parse_params(case.params)).sample(profile.sample_interval_s, profile)
    tuned = next((span.name for span in motion.segments if span.tuned), None)
    out = []
    for _ in range(case.cycles):
        span = motion.segment(tuned) if tuned else None
        out.append((len(motion.codes), (span.start, span.stop) if span else None))
        if case.procedure == "speedup":  # as `Speedup` does it: the tuned segment re-timed by R each cycle
            motion = motion.time_scaled(tuned, SpeedupSettings().R)
    return out


def fault_spec(case: Case) -> str:
    """The ``--fault`` text placing ``case.fault`` where it tests something.

    Frame and MUX faults hit the second cycle; a spike the third (mid-cycle, away from the
    mill square wave's edges); a stuck valve the last but one, during a move — the valve
    test needs two sound reference cycles after the first (the learn cases run 8 cycles, so
    that the stick comes once learning with zero bounds has settled the rise; early on, a
    learning update can move the response there by as much as the stick). A stick changes
    the data only while the loop asks the spool to move: on the robot a quarter into its
    rise, while the axes accelerate; on the mill for 30 ticks, so that it spans a step of
    the square wave, which comes every 25 ticks.

    On the embedded rig a fault is placed at a row of its cycle (``cycle=C,row=R``): a
    realtime clock ticks on between cycles, so a tick counted from lockstep cycle lengths
    lands early in a realtime run (the mill's stick 20-odd rows early). A rig in another
    process takes ``tick=``, which is the same place in lockstep.
    """
    cycles = _cycles(case)
    starts = [sum(n for n, _ in cycles[:k]) for k in range(len(cycles))]
    n = cycles[0][0]

    def at(cycle: int, offset: int, spec: str) -> str:
        """``spec`` first shaping the scan of tick ``offset`` of ``cycle`` counted as in lockstep (row offset − 1)."""
        place = f"tick={starts[cycle] + offset}" if case.remote else f"cycle={cycle},row={offset - 1}"
        return f"{spec}:{place}" if ":" not in spec else f"{spec},{place}"

    if case.fault == "spike":
        return at(2, 98, "spike")
    if case.fault == "valve-stick":
        stuck = case.cycles - 2
        if case.rig == "robot":  # a quarter into the rise, while the axes accelerate
            first, last = cycles[stuck][1]
            return at(stuck, first + (last - first) // 4, "valve-stick")
        return at(stuck, 36, "valve-stick:ticks=30")
    placed = {"mux-slip": (1, n // 3), "drop": (1, n // 2), "duplicate": (1, 20), "delay": (1, n // 2 + 7),
              "stop": (1, n // 2)}
    if case.fault in placed:
        return at(*placed[case.fault], case.fault)
    return {"ref-drift": "ref-drift:gain=1.006", "error-frame": "error-frame:every=97"}[case.fault]


def procedure_args(case: Case) -> list[str]:
    """Short settings of each procedure (bounds 0: learn never stops early as tuned)."""
    # The short motions of `SHORT` (demo rise 0.2 s, robot 0.6 s) are faster than the rigs'
    # profile limits allow: a test that goes past them says so.
    params = [f"--param={p}" for p in case.params] + (["--allow-beyond-limits"] if case.params else [])
    if case.procedure == "play":
        return [*params, "--cycles", str(case.cycles)]
    if case.procedure == "learn":
        # The mill's default motion marks no tuned segment: learn its square wave's high half.
        seg = ["--motion", "mill-square", "--segment", "high"] if case.rig == "mill" else []
        return [*seg, *params, "--learn-cycles", str(case.cycles - 1), "--bounds", "0"]
    if case.procedure == "speedup":
        return [*params, "--speedup-cycles", str(case.cycles)]
    if case.procedure == "selftune":
        return ["--duration", str(case.cycles * 0.5), "--cycle", "0.5"]
    raise ValueError(case.procedure)


def run_case(case: Case, out_dir: Path, udp_url: str | None = None) -> dict:
    """Run one case through the CLI; its JSON result (``exit_code`` added).

    Cross-process, the rig process writes its fault record, and the result gets
    ``record_injected`` and ``record_bad_samples``: the record's counts, and the scans it
    spoiled that the run's log holds as good.
    """
    spec = fault_spec(case)
    log = out_dir / f"{case.id}.mcap"
    args = ["run", case.procedure, "--rig", case.rig, "--mode", case.mode, "--seed", "1", "--json", "--quiet",
            "--out", str(log), *procedure_args(case)]
    stdout = io.StringIO()
    if case.remote:
        assert udp_url is not None
        record_path = out_dir / f"{case.id}.record.json"
        with rig_process(case.rig, udp_url, seed=1, faults=[spec], fault_record=record_path):
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
                code = main([*args, "--transport", udp_url])
        result = {"exit_code": code, **json.loads(stdout.getvalue().strip().splitlines()[-1])}
        record = json.loads(record_path.read_text())  # written as the rig process stopped
        return {**result, "record_injected": record["injected"],
                "record_bad_samples": bad_samples(record["corrupted_ticks"], good_ticks_in(log))}
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
        code = main([*args, "--fault", spec])
    return {"exit_code": code, **json.loads(stdout.getvalue().strip().splitlines()[-1])}


def good_ticks_in(log: Path) -> list[list[int]]:
    """The scan ticks a run log holds as good data (`bench.runner.logged_good_ticks`), read back."""
    with RunReader(log) as reader:
        samples = reader.samples()
        verdicts = {c["cycle"]: c.get("verdict") for c in reader.cycles()}
    return logged_good_ticks(samples["cycle"], samples["tick"], verdicts)


def check(case: Case, result: dict) -> dict:
    """Assert the case's accounting; return its table row."""
    faults = result["faults"]
    if case.remote:
        # The run itself cannot know; the rig's record and the log read back can.
        assert result["bad_samples_logged"] is None and "another process" in result["bad_samples_basis"]
        assert result["record_bad_samples"] == 0, f"{result['record_bad_samples']} bad samples logged as good: {result}"
        injected = result["record_injected"].get(case.fault, 0)
    else:
        assert result["bad_samples_logged"] == 0, f"{result['bad_samples_logged']} bad samples logged as good: {result}"
        injected = faults.get(case.fault, {}).get("injected", 0)
    if case.fault == "stop":
        assert result["verdict"] == "fault" and result["stopped_by"] in ("RigFault", "LinkTimeout")
    else:
        assert result["verdict"] not in ("fault", "interrupted"), f"run ended {result['verdict']}: {result}"
    entry = faults.get(case.fault)
    assert entry is not None, f"{case.fault} neither injected nor detected: {faults}"
    assert injected >= 1
    if case.fault == "ref-drift":
        assert entry["detected"] >= result["cycles"]  # every scan after the drift was corrected
    else:
        assert entry["detected"] == injected, f"injected {injected}, detected {entry['detected']}"
    bad = result["record_bad_samples"] if case.remote else result["bad_samples_logged"]
    return {"case": case.id, "injected": injected, "detected": entry["detected"], "action": entry["action"],
            "verdict": result["verdict"], "cycles": result["cycles"], "attempted": result["cycles_attempted"],
            "bad_samples_logged": bad}


# Realtime cases run in wall-clock time: short rises and few cycles keep them to seconds. Learn
# needs a rise the robot can follow within learn's envelope (its fastest shipped one), and a
# speed-up one it can shorten for a few cycles before the rig saturates.
SHORT = {"play": {"demo": ("rise=0.2",), "robot": ("rise=0.6",)},
         "learn": {"demo": ("rise=0.2",), "robot": ("rise=1.26",)},
         "speedup": {"demo": ("rise=0.6",), "robot": ("rise=1.8",)}}
PROCEDURES = {"demo": ("play", "learn", "speedup"), "robot": ("play", "learn", "speedup"),
              "mill": ("play", "learn", "selftune")}


def short(rig: str, procedure: str) -> tuple[str, ...]:
    """Motion parameters of a realtime case (the mill's motions and selftune's cycles are short already)."""
    return SHORT.get(procedure, {}).get(rig, ())


def _ci_cases() -> list[Case]:
    cases = [Case(f, rig) for rig in RIGS for f in (*NODE_FAULTS, *PLANT_FAULTS[rig])]
    cases += [Case("mux-slip", "robot", "learn"), Case("spike", "robot", "learn"),
              Case("valve-stick", "robot", "learn", cycles=8)]
    cases += [Case(f, "demo", "learn") for f in ("drop", "delay")]
    cases += [Case(f, "mill", "learn") for f in ("spike", "duplicate")]
    cases += [Case(f, "robot", "speedup") for f in ("drop", "spike", "valve-stick")]
    cases += [Case(f, "mill", "selftune") for f in ("mux-slip", "spike", "drop", "valve-stick")]
    cases += [Case(f, "demo", "play", "realtime", params=short("demo", "play"), cycles=3)
              for f in ("mux-slip", "error-frame")]
    cases += [Case("spike", "mill", "play", "realtime", cycles=3)]
    cases += [Case("mux-slip", "mill", "learn", "realtime", cycles=2),
              Case("drop", "demo", "speedup", "realtime", params=short("demo", "speedup"), cycles=2)]
    return cases


CASES = _ci_cases()
REMOTE_CASES = [Case("mux-slip", "demo", remote=True, cycles=3), Case("drop", "robot", remote=True, cycles=3),
                Case("drop", "demo", "play", "realtime", remote=True, params=short("demo", "play"), cycles=3),
                Case("valve-stick", "mill", remote=True)]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_fault_is_detected_acted_on_and_never_logged_as_good(case, tmp_path):
    check(case, run_case(case, tmp_path))


@pytest.mark.crossprocess
@pytest.mark.parametrize("case", REMOTE_CASES, ids=[c.id for c in REMOTE_CASES])
def test_fault_on_a_rig_in_another_process_is_detected_and_its_record_matches_the_log(case, tmp_path, udp_url):
    check(case, run_case(case, tmp_path, udp_url))


def full_matrix() -> list[Case]:
    """Every fault × rig × procedure that runs on it, in lockstep and in realtime; every fault × rig cross-process.

    Realtime runs last as long as their motions, so the realtime half uses the short rises
    and, for the faults that need no late cycle, three cycles; cross-process runs play.
    """
    faults = {rig: (*NODE_FAULTS, *PLANT_FAULTS[rig]) for rig in RIGS}
    cases = [Case(f, rig, proc, cycles=8 if (proc, f) == ("learn", "valve-stick") else 6)
             for rig in RIGS for proc in PROCEDURES[rig] for f in faults[rig]]
    cases += [Case(f, rig, proc, "realtime", params=short(rig, proc), cycles=6 if f == "valve-stick" else 3)
              for rig in RIGS for proc in PROCEDURES[rig] for f in faults[rig]]
    cases += [Case(f, rig, remote=True, cycles=6 if f == "valve-stick" else 3) for rig in RIGS for f in faults[rig]]
    return cases


def _table(rows: list[dict]) -> str:
    head = "| case | injected | detected | action | verdict | cycles (attempted) | bad samples logged | s |"
    lines = [head, "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['case']} | {r['injected']} | {r['detected']} | {r['action']} | {r['verdict']} | "
                     f"{r['cycles']} ({r['attempted']}) | {r['bad_samples_logged']} | {r['s']:.1f} |")
    return "\n".join(lines)


def _script(argv: list[str]) -> int:
    if argv[:1] == ["--clean"]:
        return _clean()
    if argv[:1] == ["--sticks"]:
        return _sticks()
    failed = _matrix(full_matrix() if argv[:1] == ["--full"] else [*CASES, *REMOTE_CASES])
    if argv[:1] == ["--full"]:
        failed |= _clean()
    return failed


def _matrix(cases: list[Case]) -> int:
    """Run the cases, print their table; 1 if any failed."""
    ports = itertools.count(43000 + (os.getpid() % 500) * 8)  # one private group port per remote case
    rows, failed = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            start = time.perf_counter()
            result = run_case(case, Path(tmp), f"udp_multicast:ff11::4242@{next(ports)}" if case.remote else None)
            try:
                row = check(case, result)
            except AssertionError as exc:
                failed += 1
                entry = result["faults"].get(case.fault, {})
                reason = (str(exc) or "assertion").splitlines()[0].split(": {")[0][:80]  # the result dict cut off
                row = {"case": case.id + " **FAILED**", "injected": entry.get("injected"),
                       "detected": entry.get("detected"), "action": reason,
                       "verdict": result["verdict"], "cycles": result["cycles"],
                       "attempted": result["cycles_attempted"],
                       "bad_samples_logged": result.get("record_bad_samples", result["bad_samples_logged"])}
            row["s"] = time.perf_counter() - start
            rows.append(row)
            print(_table([row]).splitlines()[-1], file=sys.stderr, flush=True)
    print(_table(rows))
    print(f"\n{len(rows) - failed} of {len(rows)} cases passed")
    return 1 if failed else 0


def clean_runs() -> list[tuple[str, list[str]]]:
    """The no-false-finding sweep: ``(label, bench run arguments)`` of every shipped load case, no fault armed.

    Every shipped motion played on its rig (the robot also loaded, 16.2 kg); the robot
    learning table 6.14 at each of its rises, unloaded and loaded; speed-up of table 8.11 from
    3 s down to saturation, unloaded and loaded, with and without the learning after it; the
    demo's and the mill's tuning procedures; each with three seeds. Then a few realtime runs.
    """
    motions = {"demo": ("demo", "soak"), "robot": ("vernon-6.14", "vernon-5.14", "vernon-6.26", "vernon-7.22",
                                                    "vernon-8.11"), "mill": ("mill-square", "mill-step", "mill-prbs")}
    loads = {"demo": ("",), "robot": ("0", "16.2"), "mill": ("",)}
    runs = []
    for seed in ("0", "1", "2"):
        for rig, names in motions.items():
            for motion in names:
                for load in loads[rig]:
                    plant = ["--plant-param", f"payload_kg={load}"] if load else []
                    runs.append((f"play {rig} {motion} {load}", ["play", "--rig", rig, "--motion", motion,
                                                                "--cycles", "6", *plant, "--seed", seed]))
        for rise in ("2.0", "1.5", "1.26"):
            for load in loads["robot"]:
                runs.append((f"learn robot 6.14 rise {rise} payload {load}",
                             ["learn", "--rig", "robot", "--motion", "vernon-6.14", "--param", f"rise={rise}",
                              "--plant-param", f"payload_kg={load}", "--learn-cycles", "40", "--seed", seed]))
        for load in loads["robot"]:
            for extra in ([], ["--learn", "--learn-cycles", "15"]):
                runs.append((f"speedup robot 8.11 payload {load} {' '.join(extra)}",
                             ["speedup", "--rig", "robot", "--motion", "vernon-8.11", "--plant-param",
                              f"payload_kg={load}", *extra, "--seed", seed]))
        runs += [("learn demo", ["learn", "--learn-cycles", "10", "--seed", seed]),
                 ("speedup demo", ["speedup", "--seed", seed]),
                 ("learn mill square high", ["learn", "--rig", "mill", "--motion", "mill-square", "--segment", "high",
                                             "--learn-cycles", "15", "--seed", seed]),
                 ("selftune mill", ["selftune", "--rig", "mill", "--duration", "6", "--seed", seed])]
    runs += [("realtime learn robot rise 1.26 payload 16.2",
              ["learn", "--rig", "robot", "--motion", "vernon-6.14", "--param", "rise=1.26", "--plant-param",
               "payload_kg=16.2", "--learn-cycles", "6", "--mode", "realtime"]),
             ("realtime speedup robot 8.11 from 1.7 s payload 16.2",
              ["speedup", "--rig", "robot", "--motion", "vernon-8.11", "--param", "rise=1.7", "--plant-param",
               "payload_kg=16.2", "--mode", "realtime"]),
             ("realtime selftune mill", ["selftune", "--rig", "mill", "--duration", "4", "--mode", "realtime"]),
             ("realtime play demo", ["play", "--cycles", "6", "--mode", "realtime"])]
    return runs


def _clean() -> int:
    """Run `clean_runs`: no check may fire. Prints each run and the stuck-valve test's largest stray/allowance."""
    fired, margins = 0, []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "clean.mcap"
        for label, args in clean_runs():
            stdout = io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
                main(["run", *args, "--json", "--quiet", "--out", str(log)])
            result = json.loads(stdout.getvalue())
            with RunReader(log) as reader:
                ratios = [c["valve_stray_ratio"] for c in reader.cycles() if "valve_stray_ratio" in c]
            margins += ratios
            fired += bool(result["spoiled"])
            worst = f"{max(ratios):.2f}" if ratios else "-"
            print(f"{label:52} {' '.join(args[-2:]):10} {result['verdict']:14} cycles {result['cycles']:3} "
                  f"({result['cycles_attempted']:3})  spoiled {result['spoiled']}  valve stray/allowance max {worst}",
                  flush=True)
    print(f"\n{fired} clean runs with a finding; the stuck-valve test ran on {len(margins)} cycles, "
          f"largest stray/allowance {max(margins):.2f}")
    return 1 if fired else 0


def stick_runs() -> list[tuple[str, list[str], str, int]]:
    """The stick placements of ``--sticks``: ``(label, clean run arguments, --fault spec, stuck cycle)``.

    Sticks across the cycle of play (every axis of the robot; the mill's square wave), of a
    robot speed-up (early, and in its last, saturated, cycle; unloaded and loaded) and of the
    mill's selftune. Each stuck run is compared with the same run unfaulted (same seed, so the
    same noise up to the stick): the largest response difference in the stuck cycle is the
    stick's effect.
    """
    play = ["play", "--rig", "robot", "--cycles", "6", "--seed", "1"]
    n = cycle_lengths(Case("valve-stick", "robot"))[0]
    runs = [(f"robot play axis {axis} row {row}", play, f"valve-stick:axis={axis},tick={4 * n + row}", 4)
            for row in (110, 126, 160, 200, 260, 420, 470, 520, 560) for axis in (1, 2, 3)]
    mill = ["play", "--rig", "mill", "--motion", "mill-square", "--cycles", "6", "--seed", "1"]
    n = cycle_lengths(Case("valve-stick", "mill"))[0]
    runs += [(f"mill play row {row}", mill, f"valve-stick:tick={4 * n + row}", 4)
             for row in (10, 36, 60, 100, 150, 300)]
    selftune = ["selftune", "--rig", "mill", "--duration", "6", "--seed", "1"]
    runs += [(f"mill selftune tick {tick}", selftune, f"valve-stick:tick={tick}", tick // 100) for tick in
             (300, 424, 500, 700, 900)]
    for load in ("0", "16.2"):
        speedup = ["speedup", "--rig", "robot", "--motion", "vernon-8.11", "--plant-param", f"payload_kg={load}",
                   "--seed", "1"]
        lengths = [len(c) for c in _cycle_tables(speedup)]
        for cycle in (4, len(lengths) - 1):
            rise = lengths[cycle] - 550  # the table 8.11 cycle is 1 + rise + 1 + 3 + 0.5 s
            for row in (126, 100 + rise // 2, 100 + rise - 10, 100 + rise + 160):
                runs += [(f"robot speedup payload {load} cycle {cycle} axis {axis} row {row}", speedup,
                          f"valve-stick:axis={axis},tick={sum(lengths[:cycle]) + row}", cycle) for axis in (1, 2, 3)]
    return runs


def _cycle_tables(args: list[str]) -> list[np.ndarray]:
    """Each cycle's response of a clean run, read back from its log."""
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.mcap"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            main(["run", *args, "--json", "--quiet", "--out", str(log)])
        with RunReader(log) as reader:
            samples = reader.samples()
    return [samples["response"][samples["cycle"] == c] for c in np.unique(samples["cycle"])]


def _sticks() -> int:
    """Run `stick_runs`: per placement the stick's effect, the test's stray/allowance and the finding."""
    clean: dict[tuple[str, ...], list[np.ndarray]] = {}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "stuck.mcap"
        for label, args, spec, cycle in stick_runs():
            if tuple(args) not in clean:
                clean[tuple(args)] = _cycle_tables(args)
            reference = clean[tuple(args)]
            stdout = io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(io.StringIO()):
                main(["run", *args, "--fault", spec, "--json", "--quiet", "--out", str(log)])
            result = json.loads(stdout.getvalue())
            with RunReader(log) as reader:
                samples = reader.samples()
                ratio = next((c.get("valve_stray_ratio") for c in reader.cycles() if c["cycle"] == cycle), None)
            stuck = samples["response"][samples["cycle"] == cycle]
            both = min(len(stuck), len(reference[cycle]))
            effect = float(np.abs(stuck[:both] - reference[cycle][:both]).max())
            found = result["faults"].get("valve-stick", {}).get("detected", 0) >= 1
            rows.append((effect, found))
            print(f"{label:52} effect {effect:5.0f} codes  stray/allowance {ratio}  found {found}", flush=True)
    print()
    for low, high in ((0, 10), (10, 15), (15, 20), (20, np.inf)):
        band = [found for effect, found in rows if low <= effect < high]
        print(f"effect {low}–{high} codes: {sum(band)} of {len(band)} found")
    return 0


if __name__ == "__main__":
    sys.exit(_script(sys.argv[1:]))
