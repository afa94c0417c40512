"""Every option checked before a run starts (issue 24): the cases a hostile tester found, each rerun.

Each refused case exits 2 with one ``error`` line naming the option as typed, and leaves no
log; a save that fails once the run is going keeps the output in the log instead.
"""

from __future__ import annotations

import shutil

import pytest

from bench.cli import main
from bench.files import check_input_file, check_output_path
from bench.procedures import learn
from bench.procedures.spec import SettingError, SettingField, setting
from bench.session import open_rig
from bench.start import run_settings, start_run
from drivers.errors import BadValue
from logs.reader import RunReader
from logs.verify import verify

# (command line after `bench run`, what the one error line must name)
REFUSED = [
    ("identify --rig mill --na 0", "--na"),
    ("speedup --velocity-cutoff nan", "--velocity-cutoff"),
    ("play --plant-param noise_codes=1e300", "plant.noise_codes"),
    ("play --rig robot --plant-param axis1.noise_codes=1e300", "plant.axis1.noise_codes"),
    ("selftune --rig mill --plant-param noise_um=1e300", "plant.noise_um"),
    ("play --fault mux-slip", "--fault"),
    ("play --fault mux-slip:rate=0", "rate"),
    ("play --fault stop:tick=1e99", "tick"),
    ("play --fault spike:cycle=1e99,row=3", "cycle"),
    ("play --cycles 99999999999999999999", "--cycles"),
    ("speedup --min-duration nan", "--min-duration"),
    ("speedup --min-duration -1", "--min-duration"),
    ("speedup --min-duration 0", "--min-duration"),
    ("learn --bound-sigma nan", "--bound-sigma"),
    ("identify --rig mill --min-fit 200", "--min-fit"),
    ("selftune --rig mill --step-at 1e9", "--step-at"),
    ("selftune --rig mill --reference step --step-at 5 --duration 4", "--step-at"),
    ("play --motion=", "--motion"),
    ("selftune --rig mill --duration 1e9", "--duration"),
    ("selftune --rig mill --duration 2 --na 100", "--na"),
    ("learn --gain inf", "--gain"),
    ("identify --rig mill --save-model=\x00", "--save-model"),
    ("speedup --velocity-cutoff 50", "--velocity-cutoff"),  # the demo rig's Nyquist frequency
    ("identify --rig mill --periods 1", "--periods"),
    ("play --max-spoiled-pct 101", "--max-spoiled-pct"),
]


def _bench_run(capsys, monkeypatch, folder, line: str) -> tuple[int, str]:
    monkeypatch.chdir(folder)
    try:
        code = main(["run", *line.split()])
    except SystemExit as exc:  # argparse refused it
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("line, named", REFUSED)
def test_a_bad_option_is_refused_before_any_log_naming_the_option(line, named, tmp_path, capsys, monkeypatch):
    code, err = _bench_run(capsys, monkeypatch, tmp_path, line + f" --out {tmp_path / 'run.mcap'}")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "error" in lines[0] and named in lines[0], err
    assert list(tmp_path.rglob("*.mcap")) == []


@pytest.mark.parametrize("option", ["--out", "--save-table"])
def test_an_output_path_needs_an_existing_folder_and_is_never_a_folder(option, tmp_path, capsys, monkeypatch):
    missing = tmp_path / "typo" / "deeper" / "x.csv"
    code, err = _bench_run(capsys, monkeypatch, tmp_path, f"learn {option} {missing}")
    assert code == 2 and option in err and f"{tmp_path / 'typo'} does not exist" in err
    assert not (tmp_path / "typo").exists()  # no tree made for a typo
    code, err = _bench_run(capsys, monkeypatch, tmp_path, f"learn {option} {tmp_path}")
    assert code == 2 and option in err and "not a folder" in err
    assert list(tmp_path.rglob("*.mcap")) == [] and list(tmp_path.rglob("*.partial")) == []


# Every other command that writes a file: the option, and the command line before it.
OTHER_OUTPUTS = [("--out", "dbc"), ("--out", "motion plot demo"), ("--out", "motion show demo"),
                 ("--fault-record", "rig serve --transport virtual:never-served")]


@pytest.mark.parametrize("option, command", OTHER_OUTPUTS, ids=[" ".join(c.split()[:2]) for _, c in OTHER_OUTPUTS])
def test_every_command_refuses_an_output_in_a_missing_folder_or_a_folder(option, command, tmp_path, capsys,
                                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    for target, says in ((tmp_path / "typo" / "x.png", f"{tmp_path / 'typo'} does not exist"),
                         (tmp_path, "not a folder")):
        try:
            code = main([*command.split(), option, str(target)])
        except SystemExit as exc:  # argparse refused it
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and option in err and says in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written, no tree made


def test_logs_export_makes_its_folder_but_not_a_tree(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    assert main(["run", "play", "--cycles", "1", "--quiet", "--out", str(log)]) == 0
    assert main(["logs", "export", str(log), "--out", str(tmp_path / "typo" / "csv")]) == 2
    assert "typo does not exist" in capsys.readouterr().err and not (tmp_path / "typo").exists()
    assert main(["logs", "export", str(log), "--out", str(tmp_path / "csv")]) == 0
    assert (tmp_path / "csv" / "samples.csv").is_file()


def test_a_folder_as_save_model_is_refused_before_the_test(tmp_path, capsys, monkeypatch):
    code, err = _bench_run(capsys, monkeypatch, tmp_path, f"identify --rig mill --save-model {tmp_path}")
    assert code == 2 and "--save-model" in err and list(tmp_path.rglob("*.mcap")) == []


def test_output_path_checks_name_what_is_wrong(tmp_path):
    check_output_path("--out", tmp_path / "new.mcap")  # a new file in an existing folder is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(BadValue, match=r"--out.*file is not a folder"):
        check_output_path("--out", tmp_path / "file" / "x.mcap")


@pytest.mark.parametrize("content, expected", [(b"\xff\xfe rig", "UTF-8"), ("café".encode("latin-1"), "UTF-8")])
def test_an_input_file_must_be_utf8_text(content, expected, tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(content)
    with pytest.raises(BadValue, match=expected):
        check_input_file("--rig", path)
    with pytest.raises(BadValue, match="not a folder"):
        check_input_file("--rig", tmp_path)


def test_non_finite_numbers_are_refused_unless_the_setting_takes_them():
    plain = SettingField("x", 1.0, setting(1.0, "x").metadata["bench.setting"])
    for text in ("nan", "inf", "-inf"):
        with pytest.raises(SettingError, match="finite"):
            plain.parse(text)
    unbounded = SettingField("u_min", -float("inf"), setting(-float("inf"), "u", finite=False).metadata["bench.setting"])
    assert unbounded.parse("-inf") == -float("inf")
    with pytest.raises(SettingError, match="finite"):
        unbounded.parse("nan")  # nan is never a value


def test_selftune_takes_an_infinite_control_limit(tmp_path, capsys, monkeypatch):
    code, err = _bench_run(capsys, monkeypatch, tmp_path,
                           f"selftune --rig mill --u-min=-inf --duration 0.5 --quiet --out {tmp_path / 'a.mcap'}")
    # Taken (a refused option is exit 2) and run to a judgement; a 0.5 s loop's verdict is its own matter.
    assert code in (0, 1) and (tmp_path / "a.mcap").is_file(), err


def test_a_save_that_fails_mid_run_keeps_the_table_in_the_log_and_says_where(tmp_path):
    folder = tmp_path / "tables"
    folder.mkdir()
    run = run_settings({"out": tmp_path / "run.mcap", "max_cycles": 2})
    with open_rig("demo") as rig:
        handle = start_run(learn.SPEC, {"save_table": folder / "tuned.csv"}, run, rig)
        shutil.rmtree(folder)  # the folder goes away once the run is under way
        result = handle.run()
    why = result["save_failed"][str(folder / "tuned.csv")]
    assert "kept in the log as attachment" in why
    attached = why.rsplit("attachment ", 1)[1]
    with RunReader(tmp_path / "run.mcap") as reader:
        assert attached in [a.name for a in reader.attachments]
        events = reader.messages("/bench/event")
    assert any("could not write" in e["message"] for e in events)
    assert verify(str(tmp_path / "run.mcap"))["ok"]
    assert not list(tmp_path.rglob("*.partial"))
