"""Procedure forms come from the `bench run` parsers: fields, validation as typed, argv round trip."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from bench.cli import build_parser
from bench.cli.procedures import PROCEDURES, ProcedureSpec
from bench.cli.run import whole_number
from tui.app import run_console
from tui.options import FormError, OptionValidator, option_fields, parse_form


def _future_options(p: argparse.ArgumentParser) -> None:
    """Options of the kinds a procedure that lands later may declare."""
    p.add_argument("--gain", type=float, default=0.5, help="learning gain (default %(default)s)")
    p.add_argument("--law", choices=["cubic", "quintic"], default="quintic", help="command law")
    p.add_argument("--refine", action="store_true", help="refine afterwards")
    p.add_argument("--segment", action="append", default=None, help="segment to tune (repeatable)")
    p.add_argument("--orders", type=whole_number, nargs="+", default=[2, 2], help="model orders")


FUTURE = ProcedureSpec("future", "a procedure with every kind of option", _future_options, lambda args, rig: None)


def by_dest(spec: ProcedureSpec):
    return {f.dest: f for f in option_fields(spec)}


def test_every_procedure_gets_its_own_options_first_then_the_run_options():
    for spec in PROCEDURES:
        fields = option_fields(spec)
        dests = [f.dest for f in fields]
        own = [f.own for f in fields]
        assert own == sorted(own, reverse=True), spec.name  # own options first
        assert {"mode", "interval", "window", "max_cycles", "out"} <= set(dests)
        assert not {"rig", "transport", "seed", "motion", "param", "json", "quiet"} & set(dests)


def test_field_kinds_defaults_and_help_come_from_the_actions():
    fields = by_dest(FUTURE)
    assert (fields["gain"].kind, fields["gain"].default_text, fields["gain"].help) == (
        "text", "0.5", "learning gain (default 0.5)")
    assert fields["law"].kind == "choice" and fields["refine"].kind == "flag"
    assert fields["segment"].many and fields["orders"].many and fields["orders"].default_text == "2 2"
    assert by_dest(FUTURE)["mode"].kind == "choice"


@pytest.mark.parametrize(("dest", "text", "complaint"), [
    ("gain", "fast", "expected a number"),
    ("orders", "2 0", "expected at least 1, got 0"),
    ("orders", "2 x", "expected a whole number, got 'x'"),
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


def test_form_values_parse_back_through_the_procedure_parser():
    fields = by_dest(FUTURE)
    argv = [*fields["gain"].argv("0.25"), *fields["law"].argv("cubic"), *fields["refine"].argv(True),
            *fields["segment"].argv("rise fall"), *fields["orders"].argv("3 1"), *fields["interval"].argv(""),
            *fields["out"].argv("x.mcap")]
    args = parse_form(FUTURE, argv)
    assert (args.gain, args.law, args.refine, args.segment, args.orders) == (
        0.25, "cubic", True, ["rise", "fall"], [3, 1])
    assert args.interval is None and args.out == Path("x.mcap") and args.rig == "demo"


@pytest.mark.parametrize("spec", PROCEDURES, ids=lambda spec: spec.name)
def test_every_form_at_its_defaults_parses_back_to_the_procedure_defaults(spec):
    # The console starts a run from these tokens: selftune's --u-min -inf once read as an
    # option, and its tab could not start at all.
    fields = option_fields(spec)
    args = parse_form(spec, [token for f in fields
                             for token in f.argv(f.action.default if f.kind != "text" else f.default_text)])
    for field in fields:
        assert getattr(args, field.dest) == field.action.default, field.flag


def test_a_bad_form_raises_instead_of_exiting():
    with pytest.raises(FormError, match="--gain"):
        parse_form(FUTURE, ["--gain", "fast"])


def test_bench_console_options_and_a_bad_rig():
    args = build_parser().parse_args(["console", "--rig", "robot", "--transport", "virtual", "--seed", "2"])
    assert (args.rig, args.transport, args.seed) == ("robot", "virtual", 2)
    assert run_console(argparse.Namespace(command=None, rig="no-such-rig")) == 2  # refused before any screen
