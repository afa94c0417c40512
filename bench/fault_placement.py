"""Faults placed at a row of a cycle, for the embedded rig: ``NAME:cycle=C,row=R[,KEY=VALUE...]``.

A rig's faults fire at a scan tick (``tick=T``), which the node counts from its clock's start.
In lockstep a cycle's ticks follow from the cycles before it, but a realtime clock ticks on
through the pause between two cycles (the runner logs and plans while the node runs), so the
tick at which a given row of a given cycle is scanned is known only once that cycle starts.
``cycle=C,row=R`` is turned into ``tick=`` there by the runner, which arms the fault on the
embedded node: the fault first shapes the scan of row ``R`` of the cycle numbered ``C`` (as
logged, repeats included), in either clock mode.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from drivers.errors import BadValue

_PLACEMENT = ("cycle", "row")
_TICK_TRIGGERS = ("tick", "rate", "every")


@dataclass(frozen=True)
class CycleFault:
    """A fault to arm when cycle ``cycle`` starts, firing at its row ``row``.

    Attributes:
        cycle: the cycle's number, as the runner numbers (and logs) cycles.
        row: the row (sample) of that cycle whose scan the fault first shapes.
        spec: the fault without its placement, e.g. ``"valve-stick:ticks=30"``.
    """

    cycle: int
    row: int
    spec: str

    @classmethod
    def parse(cls, text: str) -> CycleFault | None:
        """The placement in ``text``, or None when it has neither ``cycle`` nor ``row``.

        Only the placement is read here; the rest of the spec is kept as written, for the
        node to check (the runner has it check every placed fault before the run starts).

        Raises:
            BadValue: only one of ``cycle`` and ``row``, either not a whole number ≥ 0, or a
                tick trigger (``tick``, ``rate``, ``every``) beside them.
        """
        name, _, rest = text.strip().partition(":")
        items = [item.strip() for item in rest.split(",") if item.strip()]
        keys = [item.partition("=")[0].strip() for item in items]
        if not any(key in keys for key in _PLACEMENT):
            return None
        place = {}
        for key in _PLACEMENT:
            values = [item.partition("=")[2].strip() for item, k in zip(items, keys) if k == key]
            try:
                value = int(values[0]) if len(values) == 1 else None
            except ValueError:
                value = None
            if value is None or value < 0:
                raise BadValue(f"fault {name!r} {key}", values[0] if values else None,
                               "a whole number ≥ 0, given once (cycle= and row= go together)")
            place[key] = value
        clash = [key for key in keys if key in _TICK_TRIGGERS]
        if clash:
            raise BadValue(f"fault {name!r} parameter", clash[0], "cycle= and row= place the fault; no tick trigger")
        kept = [item for item, key in zip(items, keys) if key not in _PLACEMENT]
        return cls(place["cycle"], place["row"], f"{name}:{','.join(kept)}" if kept else name)

    def at_tick(self, tick: int) -> str:
        """The fault spec firing at scan ``tick`` (``NAME:...,tick=T``)."""
        return f"{self.spec}{',' if ':' in self.spec else ':'}tick={tick}"


def split_faults(texts: Iterable[str]) -> tuple[list[str], list[CycleFault]]:
    """``(armed from the start, placed in cycles)`` of the ``--fault`` specs, in their order."""
    now, later = [], []
    for text in texts:
        placed = CycleFault.parse(text)
        if placed is None:
            now.append(text)
        else:
            later.append(placed)
    return now, later
