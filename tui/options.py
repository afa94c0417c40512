"""A procedure's `bench run` options read back as form fields, and form values back to argv.

The console builds each procedure tab from the same argparse parser `bench run NAME` uses
(`bench.cli.run.add_common` plus the spec's ``add_options``), so every option a procedure
declares gets a field, its default, its help and its validation with no console code per
procedure. A run is started by parsing the form's argv with that parser, so the console
hands ``spec.build`` exactly the Namespace the command line would.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from textual.validation import ValidationResult, Validator

from bench.cli.procedures import ProcedureSpec
from bench.cli.run import add_common
from drivers.errors import BadValue

CONNECTION_DESTS = frozenset({"rig", "transport", "node", "seed", "fault", "plant_param"})
"""Common options fixed when the console connects (shown in the rig panel, not per run)."""
MOTION_DESTS = frozenset({"motion", "param"})
"""Common options that come from the motion panel."""
HIDDEN_DESTS = frozenset({"help", "json", "quiet"})
"""Options that only mean something on a command line."""


class FormError(BadValue):
    """The form's values do not parse as the procedure's options."""


class _RaisingParser(argparse.ArgumentParser):
    """An argparse parser that raises `FormError` instead of printing and exiting."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise FormError("parameters", self.prog, message)


def procedure_parser(spec: ProcedureSpec) -> argparse.ArgumentParser:
    """The parser of ``bench run <spec.name>``, raising `FormError` on bad input."""
    parser = _RaisingParser(prog=f"bench run {spec.name}", add_help=False)
    add_common(parser, spec.plays_motion)
    spec.add_options(parser)
    return parser


@dataclass(frozen=True)
class OptionField:
    """One option of a procedure, as the form shows it.

    Attributes:
        action: the argparse action it came from.
        kind: ``"flag"`` (a checkbox), ``"choice"`` (a select) or ``"text"`` (an input).
        own: True for the procedure's own options, False for the common run options.
    """

    action: argparse.Action
    kind: str
    own: bool

    @property
    def dest(self) -> str:
        """The Namespace attribute (``"max_cycles"``)."""
        return self.action.dest

    @property
    def flag(self) -> str:
        """The long option string (``"--max-cycles"``)."""
        return max(self.action.option_strings, key=len)

    @property
    def many(self) -> bool:
        """True when the option takes a list (``append`` or ``nargs``): the text is split on spaces."""
        return isinstance(self.action, argparse._AppendAction) or self.action.nargs in ("*", "+") or (
            isinstance(self.action.nargs, int) and self.action.nargs > 1)

    @property
    def default_text(self) -> str:
        """The default as the input shows it ("" for None)."""
        default = self.action.default
        if default is None or default is argparse.SUPPRESS:
            return ""
        if isinstance(default, (list, tuple)):
            # A list option takes one value per token; a list-valued type (``1,2,3``) takes one token.
            return (" " if self.many else ",").join(str(v) for v in default)
        return str(default)

    @property
    def help(self) -> str:
        """The option's help text, with ``%(default)s`` filled in."""
        text = self.action.help or ""
        try:
            return text % {"default": self.action.default, "prog": "bench"}
        except (KeyError, TypeError, ValueError):
            return text

    def convert(self, text: str) -> Any:
        """The value ``text`` stands for, as argparse would convert it.

        Raises:
            BadValue: naming the option, what was typed and what it expects.
        """
        items = text.split() if self.many else [text.strip()]
        values = [self._convert_one(item) for item in items]
        return values if self.many else values[0]

    def argv(self, value: Any) -> list[str]:
        """The command-line tokens for a form value (a bool for a flag, text otherwise)."""
        if self.kind == "flag":
            if isinstance(self.action, argparse.BooleanOptionalAction):
                return [self.flag if value else f"--no-{self.flag[2:]}"]
            return [self.flag] if bool(value) != bool(self.action.default) else []
        text = str(value).strip()
        if not text:
            return []
        # FLAG=VALUE: a value such as -inf (selftune's --u-min) would otherwise read as an option.
        if isinstance(self.action, argparse._AppendAction):
            return [f"{self.flag}={item}" for item in text.split()]
        return [self.flag, *text.split()] if self.many else [f"{self.flag}={text}"]

    def _convert_one(self, item: str) -> Any:
        if not item:
            if self.action.default is None and not self.action.required:
                return None
            raise BadValue(self.flag, item, "a value")
        convert = self.action.type or str
        try:
            value = convert(item)
        except argparse.ArgumentTypeError as exc:
            raise BadValue(self.flag, item, str(exc).removeprefix("expected ")) from None
        except (TypeError, ValueError):
            raise BadValue(self.flag, item, f"a {_type_name(convert)}") from None
        if self.action.choices is not None and value not in self.action.choices:
            raise BadValue(self.flag, item, f"one of {list(self.action.choices)}")
        return value


def _type_name(convert: Any) -> str:
    names = {int: "whole number", float: "number", str: "text", Path: "path"}
    return names.get(convert, getattr(convert, "__name__", "value").replace("_", " "))


def option_fields(spec: ProcedureSpec) -> list[OptionField]:
    """The fields of a procedure's form: its own options first, then the per-run common ones."""
    common = argparse.ArgumentParser(add_help=False)
    add_common(common)
    common_dests = {a.dest for a in common._actions}
    fields = []
    for action in procedure_parser(spec)._actions:
        if not action.option_strings or action.dest in CONNECTION_DESTS | MOTION_DESTS | HIDDEN_DESTS:
            continue
        if action.nargs == 0:
            kind = "flag"
        elif action.choices is not None and not isinstance(action, argparse._AppendAction):
            kind = "choice"
        else:
            kind = "text"
        fields.append(OptionField(action, kind, own=action.dest not in common_dests))
    return sorted(fields, key=lambda f: not f.own)


class OptionValidator(Validator):
    """Validates an input's text the way argparse would convert it for one option.

    Args:
        field: the option the input edits.
    """

    def __init__(self, field: OptionField) -> None:
        super().__init__(failure_description=f"invalid {field.flag}")
        self.field = field

    def validate(self, value: str) -> ValidationResult:
        """Success, or a failure whose description names the option and what it expects."""
        try:
            self.field.convert(value)
        except BadValue as exc:
            return self.failure(str(exc), value)
        return self.success()


def parse_form(spec: ProcedureSpec, argv: Sequence[str]) -> argparse.Namespace:
    """Parse the form's argv with the procedure's own parser (raises `FormError`)."""
    return procedure_parser(spec).parse_args(list(argv))
