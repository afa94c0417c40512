"""A procedure's settings as form fields, read from its spec as `bench run NAME`'s options are.

The console builds each procedure tab from the procedure's `ProcedureSpec`: its own settings
and the per-run common ones (`bench.start.RunSettings`: mode, interval, window, cycle cap,
log file), so every setting a procedure declares gets a field, its default (on the connected
rig), its help and its validation with no console code per procedure. A field turns its
text into a value with the same `SettingField.parse` the command line uses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from textual.validation import ValidationResult, Validator

from bench.procedures.spec import ProcedureSpec, SettingError, SettingField, fields_of, format_value
from bench.start import RunSettings
from drivers.errors import BadValue
from drivers.profile import RigProfile

RUN_SCOPE = "run"
"""The common settings a form shows; the connection ones are fixed when the console connects
(shown in the rig panel) and the motion comes from the motion panel."""


@dataclass(frozen=True)
class OptionField:
    """One setting of a procedure, as the form shows it.

    Attributes:
        setting: the declared setting.
        kind: ``"flag"`` (a checkbox), ``"choice"`` (a select) or ``"text"`` (an input).
        own: True for the procedure's own settings, False for the common run settings.
        default: its default on the rig the console is connected to.
    """

    setting: SettingField
    kind: str
    own: bool
    default: Any

    @property
    def dest(self) -> str:
        """The setting's name (``"max_cycles"``)."""
        return self.setting.name

    @property
    def flag(self) -> str:
        """The command-line option it is (``"--max-cycles"``), its label."""
        return self.setting.flag

    @property
    def many(self) -> bool:
        """True when the value is a list typed as space-separated items (a repeatable option)."""
        return self.setting.takes_list

    @property
    def choices(self) -> tuple[Any, ...] | None:
        """The values a choice allows."""
        return self.setting.setting.choices

    @property
    def default_text(self) -> str:
        """The default as the input shows it ("" for None)."""
        if self.many:
            return " ".join(format_value(v, exact=True) for v in self.default or ())
        return format_value(self.default, exact=True)

    @property
    def help(self) -> str:
        """The setting's help line: what it sets, unit, range, default."""
        return SettingField(self.dest, self.default, self.setting.setting).describe()

    def convert(self, text: str) -> Any:
        """The value ``text`` stands for (an empty text: the default).

        Raises:
            BadValue: naming the option, what was typed and what it expects.
        """
        if not text.strip():
            if self.default is None or self.many:
                return self.default
            raise BadValue(self.flag, text, "a value")
        items = text.split() if self.many else [text]
        values = [self._convert_one(item) for item in items]
        return values if self.many else values[0]

    def _convert_one(self, item: str) -> Any:
        try:
            return self.setting.parse(item)
        except SettingError as exc:
            raise BadValue(self.flag, item.strip(), str(exc).removeprefix("expected ")) from None


def _kind(field: SettingField) -> str:
    if field.is_flag:
        return "flag"
    return "choice" if field.setting.choices is not None and not field.takes_list else "text"


def option_fields(spec: ProcedureSpec, rig: RigProfile | None = None) -> list[OptionField]:
    """The fields of a procedure's form: its own settings first, then the per-run common ones.

    Args:
        spec: the procedure.
        rig: the connected rig's profile, for its per-rig defaults (`ProcedureSpec.default_of`).

    Raises:
        BadValue: the profile's defaults table for this procedure is bad.
    """
    own = [OptionField(f, _kind(f), True, spec.default_of(f, rig)) for f in spec.fields()]
    common = [OptionField(f, _kind(f), False, spec.run_defaults.get(f.name, f.default))
              for f in fields_of(RunSettings) if f.setting.scope == RUN_SCOPE]
    return own + common


class OptionValidator(Validator):
    """Validates an input's text the way the setting parses it.

    Args:
        field: the setting the input edits.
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
