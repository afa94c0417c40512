"""Procedure forms come from the procedure specs: fields, validation as typed, values back to settings."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pytest

from bench.cli import build_parser
from bench.cli.options import add_settings, settings_values
from bench.procedures import specs
from bench.procedures.spec import ProcedureSpec, fields_of, number, path, setting, text_value, whole
from bench.start import RunSettings, run_settings
from drivers.errors import BadValue
from drivers.profile import RigProfile
from drivers.profiles import load_profile
from tui.app import run_console
from tui.options import OptionValidator, option_fields


@dataclass
class FutureOptions:
    """Settings of the kinds a procedure that lands later may declare."""

    gain: float = setting(0.5, "learning gain", min=0, max=1)
    law: str = setting("quintic", "command law", choices=("cubic", "quintic"))
    refine: bool = setting(False, "refine afterwards")
    segment: list[str] | None = setting(None, "segment to tune", parse=text_value, repeat=True)
    orders: list[int] = setting([2, 2], "model orders", parse=whole, repeat=True, min=1)
    settle: float | None = setting(None, "settling time", unit="s", parse=number, default_text="one period")
    table: Path | None = setting(None, "a table", parse=path)


FUTURE = ProcedureSpec("future", "a procedure with every kind of setting", "", FutureOptions,
                       lambda options, run, rig: None)


def by_dest(spec: ProcedureSpec, rig: RigProfile | None = None):
    return {f.dest: f for f in option_fields(spec, rig)}


# The robot with a defaults table for the procedure above, as its profile would carry one.
ROBOT_WITH_FUTURE = dataclasses.replace(load_profile("robot"), procedure_defaults={"future": {"settle": 0.25}})


def test_every_procedure_gets_its_own_settings_first_then_the_run_settings():
    for spec in specs():
        fields = option_fields(spec)
        dests = [f.dest for f in fields]
        own = [f.own for f in fields]
        assert own == sorted(own, reverse=True), spec.name  # own settings first
        assert {"mode", "interval", "window", "max_cycles", "out"} <= set(dests)
        assert not {"rig", "transport", "seed", "motion", "param", "json", "quiet"} & set(dests)


def test_field_kinds_defaults_and_help_come_from_the_settings():
    fields = by_dest(FUTURE)
    assert (fields["gain"].kind, fields["gain"].default_text, fields["gain"].help) == (
        "text", "0.5", "learning gain (≥ 0; ≤ 1; default 0.5)")
    assert fields["law"].kind == "choice" and fields["refine"].kind == "flag"
    assert fields["segment"].many and fields["orders"].many and fields["orders"].default_text == "2 2"
    assert fields["mode"].kind == "choice"
    assert fields["settle"].help == "settling time, s (default one period)"


def test_a_per_rig_default_fills_the_form_on_that_rig_only():
    assert by_dest(FUTURE)["settle"].default_text == ""
    assert by_dest(FUTURE, ROBOT_WITH_FUTURE)["settle"].default_text == "0.25"
    assert FUTURE.make_settings({}, ROBOT_WITH_FUTURE).settle == 0.25
    assert FUTURE.make_settings({}, load_profile("demo")).settle is None


@pytest.mark.parametrize(("dest", "text", "complaint"), [
    ("gain", "fast", "expected a number"),
    ("gain", "1.5", "at most 1, got 1.5"),
    ("orders", "2 0", "at least 1, got 0"),
    ("orders", "2 x", "a whole number, got 'x'"),
    ("law", "septic", "one of cubic, quintic"),
    ("max_cycles", "", "expected a value"),
])
def test_the_validator_names_the_option_and_what_it_expects(dest, text, complaint):
    field = by_dest(FUTURE)[dest]
    result = OptionValidator(field).validate(text)
    assert not result.is_valid
    assert field.flag in result.failure_descriptions[0] and complaint in result.failure_descriptions[0]


def test_valid_text_passes_and_an_empty_optional_value_means_the_default():
    fields = by_dest(FUTURE)
    assert OptionValidator(fields["orders"]).validate("3 1").is_valid
    assert OptionValidator(fields["interval"]).validate("").is_valid
    assert fields["orders"].convert("3 1") == [3, 1]
    assert fields["interval"].convert("") is None and fields["segment"].convert("") is None


def test_form_values_make_the_procedure_settings_and_the_run_settings():
    fields = by_dest(FUTURE)
    values = {"gain": fields["gain"].convert("0.25"), "law": "cubic", "refine": True,
              "segment": fields["segment"].convert("rise fall"), "orders": fields["orders"].convert("3 1"),
              "interval": fields["interval"].convert(""), "out": fields["out"].convert("x.mcap")}
    options = FUTURE.make_settings(values)
    assert (options.gain, options.law, options.refine, options.segment, options.orders) == (
        0.25, "cubic", True, ["rise", "fall"], [3, 1])
    run = run_settings(values, FUTURE)
    assert run.interval is None and run.out == Path("x.mcap") and run.rig == "demo"


@pytest.mark.parametrize("spec", specs(), ids=lambda spec: spec.name)
def test_every_form_at_its_defaults_gives_the_procedure_defaults(spec):
    fields = [f for f in option_fields(spec) if f.own]
    values = {f.dest: (f.default if f.kind != "text" else f.convert(f.default_text)) for f in fields}
    assert spec.make_settings(values) == spec.make_settings({}), spec.name


@pytest.mark.parametrize("spec", specs(), ids=lambda spec: spec.name)
def test_the_command_line_at_its_defaults_gives_the_same_settings_as_the_form(spec):
    parser = argparse.ArgumentParser()
    add_settings(parser, spec.fields())
    assert spec.make_settings(settings_values(parser.parse_args([]), spec.settings)) == spec.make_settings({})


def test_a_bad_value_raises_naming_the_option():
    with pytest.raises(BadValue, match="--gain"):
        by_dest(FUTURE)["gain"].convert("fast")


def test_the_transport_help_names_every_scheme_the_drivers_know():
    from drivers.transports import schemes

    help_text = next(f for f in fields_of(RunSettings) if f.name == "transport").describe()
    assert all(f"{scheme}:" in help_text for scheme in schemes())


def test_bench_console_options_and_a_bad_rig():
    args = build_parser().parse_args(["console", "--rig", "robot", "--transport", "virtual", "--seed", "2"])
    assert (args.rig, args.transport, args.seed) == ("robot", "virtual", 2)
    assert run_console(rig="no-such-rig") == 2  # refused before any screen
