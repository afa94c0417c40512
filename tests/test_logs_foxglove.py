"""Every Foxglove message path logs/README.md gives names fields the topic schemas define (issue 25)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from logs.schema import SCHEMAS

README = Path(__file__).resolve().parents[1] / "logs" / "README.md"
# `/topic/name.field[0].sub`: a topic, then fields, each optionally indexed.
_PATH = re.compile(r"`(/[a-z_]+(?:/[a-z_]+)*)((?:\.[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])?)+)`")
_STEP = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])?)")


def _paths() -> list[tuple[str, str]]:
    return _PATH.findall(README.read_text())


def _alternatives(schema: dict[str, Any]) -> list[dict[str, Any]]:
    return [alt for option in schema.get("anyOf", [schema]) for alt in _alternatives(option)] if "anyOf" in schema \
        else [schema]


def _resolve(schema: dict[str, Any], fields: str) -> list[dict[str, Any]]:
    """The schemas a field path can end at; raises AssertionError naming the first step that fails."""
    current = [schema]
    for name, index in _STEP.findall(fields):
        found = [alt["properties"][name] for s in current for alt in _alternatives(s)
                 if name in alt.get("properties", {})]
        assert found, f"no field {name!r}"
        current = found
        if index:
            items = [alt["items"] for s in current for alt in _alternatives(s) if alt.get("type") == "array"]
            assert items, f"{name!r} is not an array, so {name}{index} names nothing"
            current = items
    return current


def test_the_readme_gives_paths_for_every_kind_of_topic() -> None:
    topics = {topic for topic, _ in _paths()}
    assert {"/bench/sample", "/bench/cycle", "/bench/model", "/bus/stats"} <= topics


@pytest.mark.parametrize(("topic", "fields"), _paths())
def test_each_readme_path_names_a_plottable_field_of_its_topic_schema(topic: str, fields: str) -> None:
    assert topic in SCHEMAS, f"{topic} is no topic of logs/schema.py"
    ends = _resolve(SCHEMAS[topic], fields)
    kinds = {alt.get("type") for end in ends for alt in _alternatives(end)}
    # A Plot panel draws numbers; State Transitions shows strings (the verdict).
    assert kinds & {"number", "integer", "string"}, f"{topic}{fields} ends at {kinds}, not a value"


def test_a_wrong_path_is_caught() -> None:
    with pytest.raises(AssertionError, match="no field 'SP3'"):
        _resolve(SCHEMAS["/bench/cycle"], ".SP3")
    with pytest.raises(AssertionError, match="not an array"):
        _resolve(SCHEMAS["/bench/cycle"], ".verdict[0]")
