"""A procedure declared once: `ProcedureSpec` and the `Setting` each of its options carries.

A procedure module exports one ``SPEC``: its name, a one-line summary, the thesis section it
follows, a Settings dataclass and the factory that builds the procedure for an open rig. Each
field of the Settings dataclass is made with `setting`, which records its help, unit, range
and per-rig defaults as field metadata (as pymeasure's ``Parameter`` does for an
instrument's settings). ``bench run NAME`` (`bench.cli.options`) and the console's form
(`tui.options`) are both generated from these fields, and both turn typed text into values
with `SettingField.parse`, so a value means the same wherever it is typed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.errors import BadValue

if TYPE_CHECKING:
    from bench.procedures.base import Procedure
    from bench.session import RigSession
    from drivers.profile import RigProfile

_METADATA_KEY = "bench.setting"
SCOPES = ("procedure", "connection", "motion", "run")
"""Where a setting belongs: the procedure's own; how the rig is reached (fixed while the
console is connected); the motion played (the console's motion panel); the run itself."""


class SettingError(ValueError):
    """Text that is not a value of a setting; the message says what was expected (``"expected …"``)."""


@dataclass(frozen=True)
class Setting:
    """What a Settings field declares beyond its name and default.

    Attributes:
        help: what it sets, in a phrase (no unit, range or default: those are added).
        unit: the unit of its value (``"s"``, ``"Hz"``, ``"codes"``), or "".
        min, max: inclusive bounds of a number (each number of a list), checked on parsing.
        above, below: exclusive lower and upper bounds, checked on parsing.
        finite: a number must be finite (nan and ±inf are refused); False where an infinite
            value means something (``--u-min -inf``: no lower limit). nan is always refused.
        parse: text → value, raising `SettingError` (default: from the default's type).
        choices: the values allowed.
        repeat: the option may be given many times; the value is the list of them.
        flag: the command-line option (default ``--`` + the field name with dashes).
        group: heading of the option in ``--help`` and in the form.
        metavar: the value's name in ``--help``.
        default_text: says what a default of None means (``"the profile's"``).
        scope: one of `SCOPES`.
    """

    help: str
    unit: str = ""
    min: float | None = None
    max: float | None = None
    above: float | None = None
    below: float | None = None
    finite: bool = True
    parse: Callable[[str], Any] | None = None
    choices: tuple[Any, ...] | None = None
    repeat: bool = False
    flag: str | None = None
    group: str = ""
    metavar: str | None = None
    default_text: str | None = None
    scope: str = "procedure"

    def __post_init__(self) -> None:
        if self.scope not in SCOPES:
            raise ValueError(f"setting scope {self.scope!r} is not one of {SCOPES}")


def setting(default: Any, help: str, **declared: Any) -> Any:
    """A Settings dataclass field: ``gain: float = setting(0.5, "learning gain", min=0, max=1)``.

    Args:
        default: the value when nothing is given (a list is copied for every instance).
        help: what it sets; ``declared`` are the other `Setting` attributes.
    """
    meta = {_METADATA_KEY: Setting(help, **declared)}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class SettingField:
    """One field of a Settings dataclass with its `Setting`: what a form row or an option is made of."""

    name: str
    default: Any
    setting: Setting

    @property
    def flag(self) -> str:
        """The command-line option (``"--max-cycles"``)."""
        return self.setting.flag or "--" + self.name.replace("_", "-")

    @property
    def is_flag(self) -> bool:
        """A yes/no setting (a checkbox, a ``store_true`` option)."""
        return isinstance(self.default, bool)

    @property
    def takes_list(self) -> bool:
        """The value is a list of several typed values (``repeat``), not one."""
        return self.setting.repeat

    def describe(self) -> str:
        """The help line: what it sets, the unit, the range and the default(s)."""
        s = self.setting
        text = s.help + (f", {s.unit}" if s.unit else "")
        notes = [f"{sign} {_bound(bound)}" for sign, bound in (("≥", s.min), (">", s.above), ("≤", s.max),
                                                                ("<", s.below))
                 if bound is not None]
        default = s.default_text if self.default is None else format_value(self.default)
        if default and not self.is_flag:
            notes.append(f"default {default}")
        return f"{text} ({'; '.join(notes)})" if notes else text

    def parse(self, text: str) -> Any:
        """One typed value (one item of a ``repeat`` setting), converted and range-checked.

        Raises:
            SettingError: saying what was expected (``"expected at least 1, got 0"``).
        """
        convert = self.setting.parse or _parser_for(self.default)
        value = convert(text.strip())
        if self.setting.choices is not None and value not in self.setting.choices:
            raise SettingError(f"expected one of {', '.join(map(str, self.setting.choices))}, got {text!r}")
        for number in value if isinstance(value, (list, tuple)) else [value]:
            self._check_range(number)
        return value

    def _check_range(self, number: Any) -> None:
        if not isinstance(number, (int, float)) or isinstance(number, bool):
            return
        s = self.setting
        if number != number or (s.finite and number in (math.inf, -math.inf)):
            raise SettingError(f"expected a finite number, got {number}")
        got = format_value(number)  # a whole number in full, as typed
        if s.min is not None and number < s.min:
            raise SettingError(f"expected at least {_bound(s.min)}, got {got}")
        if s.max is not None and number > s.max:
            raise SettingError(f"expected at most {_bound(s.max)}, got {got}")
        if s.above is not None and number <= s.above:
            raise SettingError(f"expected more than {_bound(s.above)}, got {got}")
        if s.below is not None and number >= s.below:
            raise SettingError(f"expected less than {_bound(s.below)}, got {got}")


def _bound(bound: float) -> str:
    """A range bound as it reads best: ``1000000`` for a whole number, else ``0.001``, ``1e+12``."""
    return str(int(bound)) if float(bound).is_integer() and abs(bound) < 1e9 else f"{bound:g}"


def format_value(value: Any, exact: bool = False) -> str:
    """A value as it is typed: ``0.5``, ``1,2,3`` for a list-valued one, "" for None.

    Floats are shown to 6 significant digits, or in full with ``exact`` (a form's text, which
    must read back as the same value).
    """
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return ",".join(format_value(v, exact) for v in value)
    if isinstance(value, float):
        short = f"{value:g}"
        return repr(value) if exact and float(short) != value and value == value else short
    return str(value)


def fields_of(settings: type) -> list[SettingField]:
    """Every field of a Settings dataclass, in declaration order (each must be made by `setting`)."""
    out = []
    for f in dataclasses.fields(settings):
        declared = f.metadata.get(_METADATA_KEY)
        if declared is None:
            raise TypeError(f"{settings.__name__}.{f.name} is not declared with bench.procedures.spec.setting")
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        out.append(SettingField(f.name, default, declared))
    return out


def make_settings(settings: type, values: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> Any:
    """An instance of ``settings``: ``values`` given, the rest at ``defaults`` or the declared defaults.

    Args:
        settings: a Settings dataclass.
        values: the values the operator gave (names not fields of ``settings`` are ignored).
        defaults: overrides of the declared defaults (a rig profile's table, `ProcedureSpec.defaults_on`;
            a procedure's `ProcedureSpec.run_defaults`).
    """
    chosen = {}
    for f in fields_of(settings):
        if f.name in values:
            chosen[f.name] = values[f.name]
        elif defaults and f.name in defaults:
            chosen[f.name] = defaults[f.name]
        else:
            chosen[f.name] = f.default
    return settings(**chosen)


# --- parsers of typed text ----------------------------------------------------------------------

def whole(text: str) -> int:
    """A whole number (``"12"``)."""
    try:
        return int(text)
    except ValueError:
        raise SettingError(f"expected a whole number, got {text!r}") from None


def number(text: str) -> float:
    """A number (``"0.5"``, ``"-inf"``)."""
    try:
        return float(text)
    except ValueError:
        raise SettingError(f"expected a number, got {text!r}") from None


def numbers(text: str) -> list[float]:
    """One number or a comma-separated list (one per axis)."""
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        raise SettingError(f"expected a number or comma-separated numbers, got {text!r}") from None


def whole_list(text: str) -> list[int]:
    """``5``, ``1,2,3`` or a range ``1-6``."""
    try:
        if "-" in text.strip("-"):
            low, high = text.split("-")
            return list(range(int(low), int(high) + 1))
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise SettingError(f"expected N, N,M,… or N-M, got {text!r}") from None


def text_value(text: str) -> str:
    """Text as typed (not empty)."""
    if not text:
        raise SettingError("expected some text, got nothing")
    return text


def path(text: str) -> Path:
    """A file path."""
    if not text:
        raise SettingError("expected a path")
    if "\0" in text:  # no file system takes one
        raise SettingError(f"expected a path without a NUL character, got {text!r}")
    return Path(text)


def _parser_for(default: Any) -> Callable[[str], Any]:
    if isinstance(default, bool):
        raise TypeError("a yes/no setting is not parsed from text")
    if isinstance(default, int):
        return whole
    if isinstance(default, float):
        return number
    if isinstance(default, Path):
        return path
    return text_value


# --- verdicts -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Verdict:
    """One word a procedure's result can say and what it means on the data (SPEC §14).

    Attributes:
        word: the verdict as it is printed and logged (``"tuned"``).
        success: the run met its engineering goal: ``bench run`` exits 0 only for these.
        criterion: the test on the measured data that gives this word, in a sentence.
    """

    word: str
    success: bool
    criterion: str


@dataclass(frozen=True)
class Figure:
    """A key figure of a procedure's result, for the result block ``bench run`` prints.

    Attributes:
        key: its field in the result (and ``--json``).
        label: what it is, in a few words (saying what it covers: ``"peak error, tuned window"``).
        unit: its unit, or "".
    """

    key: str
    label: str
    unit: str = ""


RUNNER_VERDICTS = (
    Verdict("fault", False, "the rig or link failed, or too many cycles in a row were spoiled; "
            "the run stopped at safe codes"),
    Verdict("estop", False, "an emergency stop: DACs at safe codes, clock stopped"),
    Verdict("stopped", False, "stopped by the operator at a cycle boundary"),
    Verdict("interrupted", False, "Ctrl-C or SIGTERM; the log is finished"),
    Verdict("cycle-limit", False, "the run's --max-cycles was reached before the procedure finished"),
)
"""The runner's own outcomes, the same for every procedure: the run did not reach a judgement."""

FINISHED = (Verdict("ok", True, "the procedure ran to its end (it declares no criterion of its own)"),)
"""The vocabulary of a procedure that declares none: it can only say it finished."""


def verdict_table(verdicts: Sequence[Verdict]) -> str:
    """The verdicts as a plain-text table (``--help``'s epilog, `docs/verdicts.md`'s rows)."""
    width = max((len(v.word) for v in verdicts), default=0)
    return "\n".join(f"  {v.word:<{width}}  {'pass' if v.success else 'fail'}  {v.criterion}" for v in verdicts)


def _cell(text: str) -> str:
    """Text in a Markdown table cell (its ``|`` escaped)."""
    return text.replace("|", "\\|")


def verdicts_markdown(specs: Sequence[ProcedureSpec]) -> str:
    """`docs/verdicts.md`: every procedure's verdict table, then the runner's (tests/test_verdicts.py
    checks the file against this, so the doc cannot drift from the specs)."""
    def rows(verdicts: Sequence[Verdict]) -> list[str]:
        return ["| word | result | criterion on the data |", "|---|---|---|",
                *(f"| `{v.word}` | {'pass (exit 0)' if v.success else 'fail (exit 1)'} | {_cell(v.criterion)} |"
                  for v in verdicts)]
    out = ["# Verdicts", "",
           "What each procedure's verdict word means on the measured data (SPEC §14). `bench run NAME --help`",
           "prints the same table. Generated from each procedure's `SPEC.verdicts`",
           "(`bench.procedures.spec.verdicts_markdown`); `tests/test_verdicts.py` checks this file against",
           "it and runs every word on the rig.", ""]
    for spec in specs:
        out += [f"## {spec.name}", "", *rows(spec.verdicts), ""]
    out += ["## any procedure: the runner's outcomes", "",
            "A run that did not reach its procedure's judgement ends with one of these (130 for `interrupted`).",
            "", *rows(RUNNER_VERDICTS), ""]
    return "\n".join(out)


# --- the spec -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class ProcedureSpec:
    """One entry of the catalogue: everything `bench run NAME` and the console know of a procedure.

    Attributes:
        name: ``bench run NAME``.
        summary: one line saying what it does.
        source: the thesis section it follows (``"Vernon ch. 6"``), or "".
        settings: its Settings dataclass (every field made with `setting`).
        build: ``build(settings, run, rig)`` → the procedure, for an open rig; raises
            `BadValue` for settings the rig cannot take.
        plays_motion: it plays a motion, so it takes ``--motion`` and ``--param`` (the others
            make their own test signals).
        run_defaults: its defaults of the common run settings (``{"interval": 0.015}``).
        saves: the name of its setting holding a path its output (`HasOutput`) is written to
            after every cycle, or None.
        verdicts: every verdict word its result can give, with its criterion (the runner's
            own outcomes, `RUNNER_VERDICTS`, come on top); `FINISHED` when it declares none.
        figures: the key figures of its result, printed after a run.
        error_fields: fields of its per-cycle summary that are tracking errors in feedback
            codes, one number per axis (the console shows them in the axes' units too).
    """

    name: str
    summary: str
    source: str
    settings: type
    build: Callable[[Any, Any, RigSession], Procedure]
    plays_motion: bool = True
    run_defaults: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    saves: str | None = None
    verdicts: tuple[Verdict, ...] = FINISHED
    figures: tuple[Figure, ...] = ()
    error_fields: tuple[str, ...] = ()

    @property
    def help(self) -> str:
        """The summary with its source: the line ``bench run --help`` and the form show."""
        return f"{self.summary} ({self.source})" if self.source else self.summary

    @property
    def success_words(self) -> frozenset[str]:
        """The verdict words that mean the run met its goal (exit code 0)."""
        return frozenset(v.word for v in self.verdicts if v.success)

    def verdict_help(self) -> str:
        """The ``--help`` epilog: its verdicts with their criteria, then the runner's."""
        return (f"verdicts of {self.name} (pass: exit 0; fail: exit 1):\n{verdict_table(self.verdicts)}\n"
                f"outcomes of any run (exit 1; 130 when interrupted):\n{verdict_table(RUNNER_VERDICTS)}")

    def fields(self) -> list[SettingField]:
        """Its own settings, in declaration order."""
        return fields_of(self.settings)

    def defaults_on(self, profile: RigProfile | None) -> dict[str, Any]:
        """Its defaults on a rig: the profile's ``[defaults.NAME]`` table, checked against its settings.

        The table is in the channels' units and its keys are setting names (``amplitude``,
        ``learn_cycles``); a key this procedure does not have, or a value its setting would
        refuse from the command line, is an error naming the profile, table and key.

        Raises:
            BadValue: a bad key or value in the table.
        """
        table = profile.procedure_defaults.get(self.name, {}) if profile is not None else {}
        fields = {f.name: f for f in self.fields()}
        checked = {}
        for key, value in table.items():
            where = f"{profile.source}: defaults.{self.name}.{key}"
            if key not in fields:
                raise BadValue(where, key, f"a setting of {self.name}: {', '.join(fields)}")
            checked[key] = _profile_value(fields[key], value, where)
        return checked

    def make_settings(self, values: Mapping[str, Any], rig: RigProfile | None = None) -> Any:
        """Its Settings from the values given, the rest at the defaults on ``rig``.

        Args:
            values: the values the operator gave.
            rig: the rig's profile (its ``[defaults.NAME]`` table applies, `defaults_on`), or
                None (the declared defaults).
        """
        return make_settings(self.settings, values, defaults=self.defaults_on(rig))

    def default_of(self, field: SettingField, rig: RigProfile | None) -> Any:
        """One setting's default on a rig (a form's initial value): the profile's table's, else the declared.

        Args:
            field: one of its settings.
            rig: as `make_settings` takes it.
        """
        return self.defaults_on(rig).get(field.name, field.default)


def _profile_value(field: SettingField, value: Any, where: str) -> Any:
    """A TOML value of a profile's defaults table, checked as the setting checks typed text."""
    if field.is_flag:
        if not isinstance(value, bool):
            raise BadValue(where, value, "true or false")
        return value
    items = value if field.takes_list and isinstance(value, list) else [value]
    try:
        parsed = [field.parse(format_value(item, exact=True)) for item in items]
    except SettingError as exc:
        raise BadValue(where, value, str(exc).removeprefix("expected ")) from None
    return parsed if field.takes_list else parsed[0]

