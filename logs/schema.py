"""JSON Schemas of the run-log topics (SPEC §8).

One schema per topic, each an object with a ``title`` so Foxglove names it, and every
numeric field a plain number or an axis-indexed array of numbers so Foxglove can plot it by
message path (``/bench/sample.response[1]``, ``/bench/cycle.peak_error[0]``). Procedures add
their own fields (datum, sp1..sp6, duration_s, jitter, …): the schemas type the fields the
bench knows, under the names the procedures log them by, and allow any others, so a new
procedure never needs a schema change to log. ``tests/test_logs_foxglove.py`` checks every
message path logs/README.md gives against these schemas.

Validation is for tests and ``bench logs verify``; the writer never validates on the hot path.
"""

from __future__ import annotations

import json
from typing import Any

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

TOPIC_SAMPLE = "/bench/sample"
TOPIC_CYCLE = "/bench/cycle"
TOPIC_TRACE = "/bench/trace"
TOPIC_MODEL = "/bench/model"
TOPIC_EVENT = "/bench/event"
TOPIC_BUS_STATS = "/bus/stats"
PROFILE_SUFFIX = ".profile.toml"
"""The attachment ``NAME.profile.toml``: the rig profile file a run used (its channels and calibration)."""

_NUMBER = {"type": "number"}
_COUNT = {"type": "integer", "minimum": 0}
_TIME = {"type": "number", "description": "seconds since the run start on the bench tick clock"}
_PER_AXIS = {"type": "array", "items": _NUMBER, "description": "one value per axis"}
_AXIS_MAJOR = {
    "type": "array",
    "items": {"type": "array", "items": _NUMBER},
    "description": "one array per axis, one value per tick of the cycle",
}
# A scalar or one value per axis: the speed-up logs sp1..sp4 and sp6 per axis, sp5 as one
# number; learn logs its datum either way. A speed-up cycle before sp3 (sp4, sp5) can be
# computed logs it null.
_SCALAR_OR_PER_AXIS_OR_NULL = {"anyOf": [_NUMBER, _PER_AXIS, {"type": "null"}]}
_SCALAR_OR_PER_AXIS = {"anyOf": [_NUMBER, _PER_AXIS]}


def _object(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": SCHEMA_DIALECT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
        "additionalProperties": True,
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_SAMPLE: _object(
        "hil_bench.Sample",
        "One tick of the loop: the codes sent to the DACs and read back from the ADC.",
        {
            "cycle": _COUNT,
            "tick": _COUNT,
            "t": _TIME,
            "command": {**_PER_AXIS, "description": "DAC codes sent, one per axis"},
            "response": {**_PER_AXIS, "description": "ADC codes read, one per axis"},
            "ref": {**_NUMBER, "description": "ADC code of the REF multiplexer slot"},
        },
        ["cycle", "tick", "t", "command", "response"],
    ),
    TOPIC_CYCLE: _object(
        "hil_bench.Cycle",
        "Summary of one completed cycle.",
        {
            "cycle": _COUNT,
            "t": _TIME,
            "ticks": {**_COUNT, "description": "ticks the cycle took, logged or lost"},
            "first_tick": {
                **_COUNT,
                "description": "clock tick at the cycle's start; its samples are ticks first_tick+1 .. "
                "first_tick+ticks (the DAC frame of tick k is answered by the scan of tick k+1)",
            },
            "verdict": {"type": "string"},
            "peak_error": {**_PER_AXIS, "description": "peak |error| per axis, codes"},
            "mean_error": {**_PER_AXIS, "description": "mean |error| per axis, codes"},
            "rms_error": {**_PER_AXIS, "description": "RMS error per axis, codes"},
            "faults": {
                "description": "what spoiled the cycle: counts by kind, or one description per fault",
                "anyOf": [
                    {"type": "object", "additionalProperties": _COUNT},
                    {"type": "array", "items": {"type": "string"}},
                ],
            },
            "overruns": _COUNT,
            "duration_s": {**_NUMBER, "description": "speed-up: the segment's duration this cycle, s"},
            "datum": {"anyOf": [_NUMBER, _PER_AXIS]},
            "jitter": {"anyOf": [_NUMBER, {"type": "object", "additionalProperties": _NUMBER}]},
            **{f"sp{i}": {**_SCALAR_OR_PER_AXIS_OR_NULL, "description": f"speed-up saturation parameter SP{i}"}
               for i in range(1, 7)},
        },
        ["cycle", "t", "ticks", "first_tick", "verdict"],
    ),
    TOPIC_TRACE: _object(
        "hil_bench.Trace",
        "The arrays of one cycle, axis-major.",
        {"cycle": _COUNT, "t": _TIME, "command": _AXIS_MAJOR, "response": _AXIS_MAJOR, "error": _AXIS_MAJOR},
        ["cycle", "t"],
    ),
    TOPIC_MODEL: _object(
        "hil_bench.Model",
        "Model estimate and controller of an identifying or self-tuning procedure.",
        {
            "t": _TIME,
            "cycle": _COUNT,
            "theta": {"type": "array", "items": _NUMBER, "description": "parameter estimate"},
            "p_trace": {**_NUMBER, "description": "trace of the estimate covariance"},
            "controller": {"type": "object"},
        },
        ["t"],
    ),
    TOPIC_EVENT: _object(
        "hil_bench.Event",
        "A fault, an operator action or a state change.",
        {
            "t": _TIME,
            "cycle": _COUNT,
            "tick": _COUNT,
            "kind": {"type": "string"},
            "message": {"type": "string"},
            "data": {"type": "object"},
        },
        ["t", "kind", "message"],
    ),
    TOPIC_BUS_STATS: _object(
        "hil_bench.BusStats",
        "Cumulative bus and link counters.",
        {
            "t": _TIME,
            **{
                name: _COUNT
                for name in (
                    "frames_tx",
                    "frames_rx",
                    "lost",
                    "duplicate",
                    "out_of_order",
                    "mux_slips",
                    "overruns",
                    "timeouts",
                )
            },
        },
        ["t"],
    ),
}
"""Topic name → JSON Schema of its messages."""

TOPICS: tuple[str, ...] = tuple(SCHEMAS)
"""Every topic of a run log, in the order the writer registers them."""


def schema_bytes(topic: str) -> bytes:
    """The schema of ``topic`` as the UTF-8 JSON stored in the MCAP schema record."""
    return json.dumps(SCHEMAS[topic], sort_keys=True).encode()
