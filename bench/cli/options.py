"""Command-line options generated from settings declared with `bench.procedures.spec.setting`.

Every `bench run NAME` option, and the connection options of `bench console` and `bench rig
serve`, come from a Settings dataclass: the flag from the field name, the help from its
`Setting` (with unit, range and default), the conversion and range check from
`SettingField.parse`. Nothing here is per procedure.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Mapping
from typing import Any, NoReturn

from bench.procedures.spec import SettingError, SettingField, fields_of

class OneLineErrors(argparse.ArgumentParser):
    """A parser whose usage error is one line (the option, what was typed, what it expects),
    not the usage block: the long option lists of ``bench run NAME`` buried the error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


RIG_DEFAULT = argparse.SUPPRESS
"""The argparse default of a procedure's own setting (a rig profile may set its default): absent
from the Namespace unless given, so the rig's default applies once the rig is known."""


def _argument_type(field: SettingField) -> Callable[[str], Any]:
    def convert(text: str) -> Any:
        try:
            return field.parse(text)
        except SettingError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = field.name  # argparse names the type in some messages
    return convert


def add_settings(parser: argparse.ArgumentParser, fields: Iterable[SettingField],
                 defaults: Mapping[str, Any] | None = None) -> None:
    """Add one option per field to ``parser``, under each field's group.

    Args:
        parser: the parser (or subparser) to add to.
        fields: the settings (`bench.procedures.spec.fields_of`).
        defaults: overrides of the fields' defaults (a procedure's `ProcedureSpec.run_defaults`).
    """
    groups: dict[str, Any] = {}
    for field in fields:
        if defaults and field.name in defaults:
            field = SettingField(field.name, defaults[field.name], field.setting)
        s = field.setting
        group = groups.get(s.group)
        if group is None:
            group = groups[s.group] = parser.add_argument_group(s.group) if s.group else parser
        kwargs: dict[str, Any] = {"dest": field.name, "help": field.describe().replace("%", "%%")}
        if field.is_flag:
            kwargs["action"] = argparse.BooleanOptionalAction if field.default else "store_true"
            kwargs["default"] = RIG_DEFAULT if s.scope == "procedure" else field.default
        else:
            kwargs["type"] = _argument_type(field)
            # A procedure's own setting may have a default in the rig profile, known only
            # once the rig is: left absent unless given (`ProcedureSpec.make_settings`).
            kwargs["default"] = RIG_DEFAULT if s.scope == "procedure" else (
                list(field.default) if isinstance(field.default, list) else field.default)
            if s.repeat:
                kwargs["action"] = "append"
            if s.metavar:
                kwargs["metavar"] = s.metavar
            elif s.choices:
                kwargs["metavar"] = "{" + ",".join(map(str, s.choices)) + "}"
        group.add_argument(field.flag, **kwargs)


def settings_values(args: argparse.Namespace, settings: type) -> dict[str, Any]:
    """The values of ``settings``' fields in a parsed Namespace (fields left to the rig's default are absent)."""
    return {f.name: getattr(args, f.name) for f in fields_of(settings) if hasattr(args, f.name)}

