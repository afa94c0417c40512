"""A setting's help range is the truth: every value it declares valid builds the procedure.

`bench run NAME --help` says ``(≥ 1; ≤ 10)`` or ``(> 0; < 1)``; a value at a declared bound
that the procedure then refuses (exit 2 from a second, later check) makes the help a lie. Each
procedure is built — not run — on the rig its defaults suit with each numeric setting at each
inclusive bound it declares. Ranges that depend on the rig (its channels' span, its sample
rate's Nyquist frequency) or on other settings cannot be declared as numbers; those are listed.
"""

from __future__ import annotations

import pytest

from bench.procedures import specs
from bench.procedures.spec import SettingField
from bench.session import open_rig
from bench.start import RunSettings
from drivers.errors import BadValue

RIGS = {"identify": "mill", "selftune": "mill"}
"""The rig a procedure's defaults suit (the others play motions on the demo)."""

RIG_DEPENDENT = {
    ("speedup", "velocity_cutoff"), ("sweep", "freqs"), ("sweep", "fmin"), ("sweep", "fmax"),  # Nyquist
    ("sweep", "amplitude"), ("sweep", "hold"), ("identify", "offset"), ("identify", "amplitude"),  # the channel
    ("selftune", "offset"), ("selftune", "amplitude"),
    ("identify", "clock"), ("identify", "lags"), ("selftune", "hz"),  # whole samples at the rig's rate
    ("sweep", "fit"), ("mracs", "q"),  # a count of numbers, not a range
    ("selftune", "settle_samples"),  # −1 needs --converge-tol: a rule of two settings
}


def edges(field: SettingField) -> list[float]:
    """The inclusive bounds a numeric setting declares."""
    s = field.setting
    if field.is_flag or s.choices is not None:
        return []
    return [b for b in (s.min, s.max) if b is not None]


CASES = [(spec.name, field.name, value) for spec in specs() for field in spec.fields()
         if (spec.name, field.name) not in RIG_DEPENDENT for value in edges(field)]


@pytest.mark.parametrize("name, field, value", CASES, ids=[f"{n}-{f}-{v:g}" for n, f, v in CASES])
def test_a_declared_bound_is_accepted_by_the_procedure(name, field, value):
    spec = next(s for s in specs() if s.name == name)
    f = next(f for f in spec.fields() if f.name == field)
    text = str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else f"{value:g}"
    typed = f.parse(text)  # as the command line gives it (a list setting: one number)
    with open_rig(RIGS.get(name, "demo")) as rig:
        options = spec.make_settings({field: typed}, rig.profile)
        try:
            spec.build(options, RunSettings(rig=rig.profile.name, allow_beyond_limits=True), rig)
        except BadValue as exc:
            pytest.fail(f"--{field.replace('_', '-')} {text} is inside its declared range but refused: {exc}")
