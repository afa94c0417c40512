"""Procedures: per-cycle state and pure update rules, driven by the runner; and their catalogue.

`REGISTRY` lists every procedure `bench run` and the console offer: its name and the module
whose ``SPEC`` (a `bench.procedures.spec.ProcedureSpec`) declares it. A module is imported
only when its procedure is asked for, as python-can's interface registry loads a backend,
so importing the runner does not import every procedure's numerics. Adding a procedure is
one module exporting ``SPEC`` and one line here (docs/architecture.md).
"""

from __future__ import annotations

import importlib

from bench.procedures.spec import ProcedureSpec
from drivers.errors import BadValue

REGISTRY: dict[str, str] = {
    "play": "bench.procedures.play",
    "learn": "bench.procedures.learn",
    "speedup": "bench.procedures.speedup",
    "sweep": "bench.procedures.sweep",
    "mracs": "bench.procedures.mracs",
    "identify": "bench.procedures.identify",
    "selftune": "bench.procedures.selftune",
}
"""Procedure name → the module exporting its ``SPEC``, in the order they are offered."""


def spec(name: str) -> ProcedureSpec:
    """The spec of the procedure ``name``.

    Raises:
        BadValue: no such procedure, or its module's ``SPEC`` names another.
    """
    if name not in REGISTRY:
        raise BadValue("procedure", name, f"one of {', '.join(REGISTRY)}")
    found = importlib.import_module(REGISTRY[name]).SPEC
    if found.name != name:
        raise BadValue(f"{REGISTRY[name]}.SPEC name", found.name, name)
    return found


def specs() -> list[ProcedureSpec]:
    """Every registered procedure's spec, in registry order."""
    return [spec(name) for name in REGISTRY]
