"""Fault specs as written on a command line (SPEC §5.3): ``NAME[:KEY=VALUE,...]``.

The rig fires faults (``virtual_rig.faults``) and the bench places some of them at a row of
a cycle (``bench.fault_placement``); the syntax lives here, under both, so one parser serves
them and a spec the bench rewrites reads back the same on the rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from drivers.errors import BadValue

# A fault placed by the bench at a row of a cycle rather than at a tick of the rig's clock.
PLACEMENT_KEYS = ("cycle", "row")
# When a rig fires a fault: with a probability per tick, once at a tick, or every so many ticks.
TICK_TRIGGER_KEYS = ("rate", "tick", "every")
LAST_TICK = 2**31 - 1
"""The largest ``tick``/``every`` (or placed ``row``) a fault may name: 248 days of ticks at
100 Hz. A larger one is never reached by a run, so the fault would be armed and never fire."""


def trigger_keys(name: str) -> tuple[str, ...]:
    """The keys of `TICK_TRIGGER_KEYS` that say when fault ``name`` fires.

    A ``ref-drift`` starts once, when armed or at ``tick=``: its ``rate`` is how fast the
    reference drifts (gain per second), not a probability.
    """
    return ("tick", "every") if name == "ref-drift" else TICK_TRIGGER_KEYS


@dataclass(frozen=True)
class FaultSpec:
    """A parsed fault: its name and numeric parameters (``str()`` writes it back)."""

    name: str
    params: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse ``NAME[:KEY=VALUE,...]``.

        Raises:
            BadValue: no name, an item that is not ``KEY=NUMBER`` (finite), a key given twice, or
                a ``tick``, ``every`` or ``row`` past `LAST_TICK`.
        """
        name, _, rest = text.partition(":")
        name = name.strip()
        if not name:
            raise BadValue("fault", text, "NAME[:KEY=VALUE,...], e.g. mux-slip:rate=0.01")
        params: dict[str, float] = {}
        for item in filter(None, (item.strip() for item in rest.split(","))):
            key, eq, value = (part.strip() for part in item.partition("="))
            try:
                if not eq or not key:
                    raise ValueError
                number = float(value)
            except ValueError:
                raise BadValue(f"fault {name!r} parameter", item, "KEY=NUMBER") from None
            if not math.isfinite(number):
                raise BadValue(f"fault {name!r} {key}", value, "a finite number")
            if key in params:
                raise BadValue(f"fault {name!r} parameter", key, "each key once")
            if key in ("tick", "every", "row") and abs(number) > LAST_TICK:
                raise BadValue(f"fault {name!r} {key}", value, f"a tick a run reaches, at most {LAST_TICK}")
            params[key] = number
        return cls(name, params)

    def __str__(self) -> str:
        items = ",".join(f"{key}={_number(value)}" for key, value in self.params.items())
        return f"{self.name}:{items}" if items else self.name


def _number(value: float) -> str:
    """``30`` for 30.0, else the shortest text that reads back as the same float."""
    return str(int(value)) if float(value).is_integer() else repr(float(value))
