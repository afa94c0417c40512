"""The dependency rules of SPEC §2, checked on the import graph of every module of ours.

Every ``import`` statement counts, wherever it is: at the top, inside a function (a
function-local import cannot hide an arrow or a loop) or under ``if TYPE_CHECKING:``. An
import ``from a.b import c`` is an arrow to the module ``a.b.c`` when there is one, else to
``a.b`` (as grimp, import-linter's graph, reads it); the parent packages Python imports on
the way are not arrows. Loops are found with the standard library's `graphlib`.
"""

from __future__ import annotations

import ast
import graphlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("drivers", "virtual_rig", "logs", "bench", "tui")

FORBIDDEN = {
    "drivers": {"bench", "virtual_rig", "logs", "tui"},
    "virtual_rig": {"bench", "logs", "tui"},
    "logs": {"bench", "virtual_rig", "tui"},
    "bench": {"tui", "virtual_rig"},
    "tui": {"bench.cli", "virtual_rig"},
}
"""Package → what it must not import (a package, or a module and everything under it)."""
EXEMPT = {
    "bench.session": {"virtual_rig"},  # the embedded session starts the simulated node
    "bench.cli.rig": {"virtual_rig"},  # `bench rig serve` serves it
    "bench.cli": {"tui"},  # bare `bench` opens the console
    "bench.cli.console": {"tui"},  # so does `bench console`
}
"""Module → the forbidden names it alone may import."""


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path) -> dict[str, Path]:
    """Every module of our packages under ``root``, by dotted name."""
    return {module_name(p, root): p for package in PACKAGES if (root / package).is_dir()
            for p in sorted((root / package).rglob("*.py"))}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The dotted names ``path`` (module ``name``) imports anywhere in its body."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in known else base)
    return found


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module → the names it imports (ours and others')."""
    mods = modules(root)
    known = set(mods)
    return {name: imports_of(name, path, known) for name, path in mods.items()}


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def layering_offences(root: Path) -> dict[str, list[str]]:
    """Module → the imports it makes that run against `FORBIDDEN` (less its `EXEMPT` names)."""
    offences = {}
    for name, imported in import_graph(root).items():
        forbidden = FORBIDDEN[name.split(".")[0]] - EXEMPT.get(name, set())
        bad = sorted(i for i in imported if any(_under(i, f) for f in forbidden))
        if bad:
            offences[name] = bad
    return offences


def import_cycle(root: Path) -> list[str] | None:
    """One loop of imports among our modules (``[a, b, …, a]``), or None when there is none."""
    graph = import_graph(root)
    ours = {name: {i for i in imported if i in graph and i != name} for name, imported in graph.items()}
    try:
        tuple(graphlib.TopologicalSorter(ours).static_order())
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def test_the_import_graph_respects_the_layering():
    offences = layering_offences(ROOT)
    assert not offences, f"imports running against SPEC §2: {offences}"


def test_the_import_graph_has_no_loop():
    assert import_cycle(ROOT) is None


def test_a_run_on_another_transport_would_not_import_the_simulator():
    """Of bench, only the embedded session and `bench rig serve` name virtual_rig at all."""
    naming = {name for name, imported in import_graph(ROOT).items()
              if name.startswith("bench") and any(_under(i, "virtual_rig") for i in imported)}
    assert naming == {"bench.session", "bench.cli.rig"}


@pytest.mark.crossprocess
def test_bench_run_on_a_bus_with_no_node_never_loads_the_simulator(tmp_path, udp_url):
    """A fresh interpreter runs `bench run` on a bus where nothing answers (exit 3): no virtual_rig."""
    script = ("import sys\nfrom bench.cli import main\n"
              f"code = main(['run', 'play', '--transport', {udp_url!r}, '--out', {str(tmp_path / 'x.mcap')!r}])\n"
              "print(code, sorted(m for m in sys.modules if m.startswith('virtual_rig')))")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.stdout.split() == ["3", "[]"], done.stderr


def _plant(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.mark.parametrize("statement", ["from bench.cli import main", "import bench.cli.run",
                                       "def later():\n    from bench.cli.run import execute\n"])
def test_the_checker_finds_a_planted_tui_to_bench_cli_import(tmp_path, statement):
    root = _plant(tmp_path, {"bench/__init__.py": "", "bench/cli/__init__.py": "", "bench/cli/run.py": "",
                             "tui/__init__.py": "", "tui/panel.py": f"import textual\n{statement}\n"})
    assert layering_offences(root) == {"tui.panel": [next(i for i in ("bench.cli.run", "bench.cli")
                                                          if i in statement)]}


def test_the_checker_finds_a_loop_hidden_in_a_function(tmp_path):
    root = _plant(tmp_path, {"bench/__init__.py": "", "bench/a.py": "from bench import b\n",
                             "bench/b.py": "def late():\n    from . import a\n"})
    cycle = import_cycle(root)
    assert cycle is not None and set(cycle) == {"bench.a", "bench.b"}


def test_algorithms_do_no_io():
    """bench.motion and bench.control are pure: no files, sockets, buses or threads."""
    io_modules = {"socket", "can", "threading", "subprocess", "mcap", "serial", "drivers.transports"}
    offenders = {name: sorted(i for i in imported if any(_under(i, m) for m in io_modules))
                 for name, imported in import_graph(ROOT).items()
                 if _under(name, "bench.motion") or _under(name, "bench.control")}
    assert not {name: bad for name, bad in offenders.items() if bad}
