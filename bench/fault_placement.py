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

import math
from collections.abc import Iterable
from dataclasses import dataclass

from drivers.errors import BadValue
from drivers.fault_spec import PLACEMENT_KEYS, FaultSpec, trigger_keys


MAX_CYCLE = 1_000_000
"""The largest cycle a fault may be placed in: the most cycles a run attempts (``--max-cycles``)."""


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

        Only the placement is checked here; the fault's own name and parameters are for the
        node to check (the runner has it check every placed fault before the run starts).

        Raises:
            BadValue: a malformed spec, only one of ``cycle`` and ``row``, either not a whole
                number ≥ 0, or a tick trigger (``tick``, ``every``, ``rate`` but a
                ``ref-drift``'s) beside them.
        """
        fault = FaultSpec.parse(text)
        params = dict(fault.params)
        if not any(key in params for key in PLACEMENT_KEYS):
            return None
        place = {key: params.pop(key, None) for key in PLACEMENT_KEYS}
        for key, value in place.items():
            if value is None or not math.isfinite(value) or not value.is_integer() or value < 0:
                raise BadValue(f"fault {fault.name!r} {key}", value,
                               "a whole number ≥ 0 (cycle= and row= go together)")
        if place["cycle"] > MAX_CYCLE:
            raise BadValue(f"fault {fault.name!r} cycle", place["cycle"], f"a cycle a run reaches, at most {MAX_CYCLE}")
        clash = [key for key in params if key in trigger_keys(fault.name)]
        if clash:
            raise BadValue(f"fault {fault.name!r} parameter", clash[0], "cycle= and row= place the fault; no tick trigger")
        return cls(int(place["cycle"]), int(place["row"]), str(FaultSpec(fault.name, params)))

    def at_tick(self, tick: int) -> str:
        """The fault spec firing at scan ``tick`` (``NAME:...,tick=T``)."""
        fault = FaultSpec.parse(self.spec)
        return str(FaultSpec(fault.name, {**fault.params, "tick": tick}))


def split_faults(texts: Iterable[str]) -> tuple[list[str], list[CycleFault]]:
    """``(armed from the start, placed in cycles)`` of the ``--fault`` specs, in their order.

    Raises:
        BadValue: a spec `CycleFault.parse` refuses, or one armed from the start that can
            never fire: no trigger (``rate=``, ``tick=``, ``every=``; a ``ref-drift`` starts
            when armed) or ``rate=0``.
    """
    now, later = [], []
    for text in texts:
        placed = CycleFault.parse(text)
        if placed is None:
            _check_fires(FaultSpec.parse(text), text)
            now.append(text)
        else:
            later.append(placed)
    return now, later


def _check_fires(fault: FaultSpec, text: str) -> None:
    if fault.name == "ref-drift":
        return
    if not any(key in fault.params for key in trigger_keys(fault.name)):
        raise BadValue("--fault", text, "a trigger saying when it fires: rate=P, tick=T or every=N "
                                        "(e.g. mux-slip:rate=0.01), or cycle=C,row=R to place it")
    if fault.params.get("rate", 1) == 0 and not any(key in fault.params for key in ("tick", "every")):
        raise BadValue(f"fault {fault.name!r} rate", 0, "a probability per tick > 0 (rate=0 never fires)")
