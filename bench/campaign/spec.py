"""A campaign file (TOML): parse it, expand its grid into ordinary ``bench run`` command lines, check them all.

A campaign is a base run, a grid and a list of seeds::

    [campaign]
    name = "prbs-amplitude-clock"     # optional: the file's stem
    seeds = [0, 1]

    [run]
    procedure = "identify"
    rig = "mill"
    [run.options]                     # any option of `bench run identify`, by its long name
    periods = 2

    [grid]                            # every combination of these values is one grid point
    amplitude = [12, 25, 50, 100, 200]
    clock = [30, 100, 300]
    # "param.rise" = [2.0, 1.5]       → --param rise=…   (a motion parameter)
    # "plant-param.payload_kg" = [0]  → --plant-param payload_kg=…
    # fault = ["", "mux-slip:rate=0.01"]  → --fault …  ("" arms none)

    [summary]
    figure = "fit_pct"                # a column of the results table, or a list of them
    rows = "amplitude"                # the grid key along the plot's x axis
    columns = "clock"                 # optional: one line per value of this grid key

Each grid point × seed becomes the argv of one ``bench run`` (without ``--out``, which the
engine adds), and every argv is parsed by the real ``bench`` parser before anything runs, so
a misspelt option or a bad value is a one-line error (exit 2) and no run or folder starts.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.errors import BadValue

_TOP_KEYS = {"campaign", "run", "grid", "summary"}
_CAMPAIGN_KEYS = {"name", "description", "seeds"}
_RUN_KEYS = {"procedure", "rig", "options"}
_SUMMARY_KEYS = {"figure", "rows", "columns"}
# The engine owns these: every run is on the embedded rig in lockstep, logged where the
# campaign says, its result read from --json; seeds come from [campaign] seeds.
_OWNED_OPTIONS = {
    "seed": "give seeds in [campaign] seeds",
    "out": "each run's log goes to the campaign's folder",
    "json": "the engine reads every run's JSON result",
    "quiet": "the engine reports progress across runs",
    "transport": "a campaign runs each point on an embedded virtual rig",
    "mode": "a campaign runs in lockstep so every row is reproducible",
    "save-table": "the tuned table is attached to each run's log",
    "save-model": "the model is attached to each run's log",
    "help": "not a run setting",
}
# Options whose value names a file: relative paths are taken from the campaign file's folder.
_PATH_OPTIONS = {"rig", "motion", "table", "initial-table"}
_PREFIXED = ("param.", "plant-param.")
_OPTION_NAME = re.compile(r"[a-zA-Z][a-zA-Z0-9-]*\Z")


@dataclass(frozen=True)
class Run:
    """One grid point × seed: an ordinary ``bench run`` command line.

    Attributes:
        run_id: stable name of the run (its grid values, seed and a hash of its argv), used
            for its log file and its row; a changed base run gives new ids, so resuming never
            reuses a result of different settings.
        point: the grid values of this run, ``{grid key: value}``.
        seed: the embedded rig's seed.
        argv: ``["run", PROCEDURE, …, "--seed", S]``; the engine appends ``--out``,
            ``--json`` and ``--quiet``.
    """

    run_id: str
    point: dict[str, Any]
    seed: int
    argv: tuple[str, ...]


@dataclass(frozen=True)
class Summary:
    """What the summary pivots: figures (table columns) over the ``rows`` (× ``columns``) grid keys."""

    figures: tuple[str, ...]
    rows: str
    columns: str | None = None


@dataclass(frozen=True)
class Campaign:
    """A validated campaign: its name, the runs of its grid × seeds in order, and its summary."""

    name: str
    description: str
    procedure: str
    grid_keys: tuple[str, ...]
    seeds: tuple[int, ...]
    runs: tuple[Run, ...]
    summary: Summary
    source: Path = field(compare=False)


def load(path: str | Path) -> Campaign:
    """Read and validate a campaign file; every run's argv is parsed by the real ``bench`` parser.

    Raises:
        BadValue: naming the first thing that is wrong (unknown key, bad procedure, an option
            ``bench run`` does not take or a value it refuses, a bad summary).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise BadValue("campaign file", str(path), f"a readable TOML file ({exc.strerror})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadValue(f"campaign {path}", "invalid TOML", f"TOML ({exc})") from None
    where = f"campaign {path.name}"
    _only(doc, _TOP_KEYS, where)
    head = _table(doc, "campaign", where, required=False)
    _only(head, _CAMPAIGN_KEYS, f"{where} [campaign]")
    run = _table(doc, "run", where)
    _only(run, _RUN_KEYS, f"{where} [run]")
    grid = _table(doc, "grid", where)
    summary_doc = _table(doc, "summary", where)
    _only(summary_doc, _SUMMARY_KEYS, f"{where} [summary]")

    name = head.get("name", path.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
        raise BadValue(f"{where} [campaign] name", name, "letters, digits, '.', '_' or '-'")
    description = head.get("description", "")
    seeds = head.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds)
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        raise BadValue(f"{where} [campaign] seeds", seeds, "a list of distinct whole numbers ≥ 0")

    procedure = run.get("procedure")
    if not isinstance(procedure, str) or not procedure:
        raise BadValue(f"{where} [run] procedure", procedure, "a procedure name, e.g. \"identify\"")
    if not isinstance(run.get("options", {}), dict):
        raise BadValue(f"{where} [run] options", run["options"], "a table of option = value")
    base = dict(run.get("options", {}))
    if "rig" in run:
        base["rig"] = run["rig"]
    if procedure == "identify" and base.get("method") == "sine-sweep":
        raise BadValue(f"{where} [run] options method", "sine-sweep", "procedure = \"sweep\" for the stepped-sine test")

    if not grid:
        raise BadValue(f"{where} [grid]", "empty", "at least one key with a list of values")
    for key, values in grid.items():
        _check_key(key, f"{where} [grid]")
        if not isinstance(values, list) or not values:
            raise BadValue(f"{where} [grid] {key}", values, "a non-empty list of values")
        if key in base:
            raise BadValue(f"{where} [grid] {key}", "also in [run]", "each setting either in the grid or in the base run")
    for key in base:
        _check_key(key, f"{where} [run] options")

    runs = []
    parser = _RunParser()
    keys = tuple(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        point = dict(zip(keys, values))
        for seed in seeds:
            argv = _argv(procedure, base, point, seed, path.parent)
            parser.check(argv, [*base, *point], f"{where}: run {_describe(point, seed)}")
            runs.append(Run(_run_id(point, seed, argv), point, seed, tuple(argv)))
    summary = _summary(summary_doc, keys, f"{where} [summary]")
    return Campaign(name, description, procedure, keys, tuple(seeds), tuple(runs), summary, path)


def _only(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise BadValue(f"{where}", f"unknown key {unknown[0]!r}", "one of " + ", ".join(sorted(allowed)))


def _table(doc: dict[str, Any], key: str, where: str, required: bool = True) -> dict[str, Any]:
    value = doc.get(key, None if required else {})
    if not isinstance(value, dict):
        raise BadValue(f"{where} [{key}]", "missing" if value is None else value, "a table")
    return value


def _check_key(key: str, where: str) -> None:
    name = key.split(".", 1)[0] if key.startswith(_PREFIXED) else key
    if key.startswith(_PREFIXED) and not key.split(".", 1)[1]:
        raise BadValue(f"{where} {key}", key, "param.NAME or plant-param.KEY")
    if not _OPTION_NAME.match(name):
        raise BadValue(f"{where} {key}", key, "an option's long name without dashes, e.g. amplitude")
    if name in _OWNED_OPTIONS:
        raise BadValue(f"{where} {key}", "not allowed in a campaign", _OWNED_OPTIONS[name])


def _text(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return str(value)
    raise BadValue(f"campaign value of {key}", value, "a number, a string or true/false")


def _option_args(key: str, value: Any, folder: Path) -> list[str]:
    """The argv words of one setting: ``--key value`` (repeated for a list), a bare flag for true."""
    for prefix in _PREFIXED:
        if key.startswith(prefix):
            return [f"--{prefix[:-1]}", f"{key[len(prefix):]}={_text(key, value)}"]
    if isinstance(value, bool):
        return [f"--{key}"] if value else []
    if isinstance(value, list):  # a repeatable option (--fault, --param, --segment)
        return [word for item in value for word in _option_args(key, item, folder)]
    if key == "fault" and value == "":
        return []  # the grid's "no fault" point
    text = _text(key, value)
    if key in _PATH_OPTIONS and ("/" in text or text.endswith((".toml", ".csv"))):
        text = str((folder / text).resolve())
    return [f"--{key}", text]


def _argv(procedure: str, base: dict[str, Any], point: dict[str, Any], seed: int, folder: Path) -> list[str]:
    argv = ["run", procedure]
    for key, value in [*base.items(), *point.items()]:
        argv += _option_args(key, value, folder)
    return [*argv, "--seed", str(seed)]


def _describe(point: dict[str, Any], seed: int) -> str:
    return ",".join(f"{k}={v}" for k, v in point.items()) + f",seed={seed}"


def _run_id(point: dict[str, Any], seed: int, argv: list[str]) -> str:
    digest = hashlib.sha1("\0".join(argv).encode()).hexdigest()[:8]
    slug = re.sub(r"[^A-Za-z0-9.=-]+", "_", _describe(point, seed))[:80]
    return f"{slug}-{digest}"


class _RunParser:
    """The real ``bench`` parser, asked to parse (never run) a campaign's command lines."""

    def __init__(self) -> None:
        self._help: dict[str, str] = {}

    def check(self, argv: list[str], names: list[str], where: str) -> None:
        """Raise BadValue with argparse's own message if ``bench`` would refuse ``argv``.

        ``names`` are the settings the campaign gave: each must be an option of the
        procedure by its exact long name, as ``bench run PROCEDURE --help`` lists it
        (argparse would take an abbreviation silently, and the table's column would lie).
        """
        _parse([*argv, "--json", "--quiet"], where, " ".join(argv))
        procedure = argv[1]
        if procedure not in self._help:
            self._help[procedure] = _parse(["run", procedure, "--help"], where, procedure)
        for name in names:
            option = "--" + name.split(".", 1)[0]
            if not re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", self._help[procedure]):
                raise BadValue(where, name, f"an option of `bench run {procedure}` by its full name (see --help)")


def _parse(words: list[str], where: str, shown: str) -> str:
    """Parse ``words`` with the ``bench`` parser; its stdout (a --help text), or BadValue with argparse's message."""
    from bench.cli import build_parser

    stdout, stderr = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
            build_parser(words).parse_args(words)
    except SystemExit as exc:
        if exc.code == 0:  # --help printed
            return stdout.getvalue()
        lines = [line for line in stderr.getvalue().splitlines() if line.strip()]
        message = lines[-1] if lines else "refused by the bench run parser"
        raise BadValue(where, shown, f"options bench accepts ({message})") from None
    return stdout.getvalue()


def _summary(doc: dict[str, Any], grid_keys: tuple[str, ...], where: str) -> Summary:
    figures = doc.get("figure")
    figures = [figures] if isinstance(figures, str) else figures
    if not isinstance(figures, list) or not figures or not all(isinstance(f, str) and f for f in figures):
        raise BadValue(f"{where} figure", doc.get("figure"), "a result column name, or a list of them")
    rows = doc.get("rows", grid_keys[0])
    if rows not in grid_keys:
        raise BadValue(f"{where} rows", rows, "a key of [grid]: " + ", ".join(grid_keys))
    columns = doc.get("columns")
    if columns is not None and (columns not in grid_keys or columns == rows):
        raise BadValue(f"{where} columns", columns, "another key of [grid]: " + ", ".join(grid_keys))
    return Summary(tuple(figures), rows, columns)

