"""What the procedures' factories read: the motion and files named in the settings, the rig's axes.

Shared by the ``SPEC.build`` of several procedure modules. Files are read here, when a
procedure is built, so the procedures themselves hold data and do no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any


from bench.envelope import check_motion, enforce
from bench.motion import Motion, SampledMotion, load_motion, parse_params
from bench.procedures.base import Attachment
from bench.procedures.spec import path, setting, text_value
from drivers.errors import BadValue
from drivers.profile import AdcChannel, DacChannel

if TYPE_CHECKING:
    from bench.session import RigSession
    from bench.start import RunSettings


def load_sampled_motion(run: RunSettings, rig: RigSession, default: str | None = None) -> tuple[Motion, SampledMotion]:
    """The ``--motion`` (else the profile's default motion, else ``default``) sampled at the rig's interval."""
    name = (rig.profile.default_motion or default) if run.motion is None else run.motion  # '' is refused
    if name is None:
        raise BadValue("--motion", None, f"a motion name or file (rig {rig.profile.name!r} names no default)")
    motion = load_motion(name, parse_params(run.param))
    sampled = motion.sample(rig.iface.interval_s, rig.profile)
    within_envelope(check_motion(sampled, rig.profile, f"motion {motion.name}"), run, rig)
    return motion, sampled


def within_envelope(broken: list[BadValue], run: RunSettings, rig: RigSession) -> None:
    """Refuse the first limit an input breaks (`bench.envelope`), unless the run allows it; then it is recorded.

    Raises:
        BadValue: the first of ``broken``, without ``--allow-beyond-limits``.
    """
    rig.beyond_limits += enforce(broken, run.allow_beyond_limits)


def motion_attachment(source: str | Path | None) -> list[Attachment]:
    """The motion or table file (if it is one) as a run-log attachment."""
    path = Path(source) if source else None
    if path is None or not path.is_file():
        return []
    media = "text/csv" if path.suffix == ".csv" else "application/toml"
    return [Attachment(path.name, path.read_bytes(), media)]


def per_axis(values: list[float], n_axes: int, what: str) -> list[float]:
    """One value for every axis, or one per axis."""
    if len(values) == 1:
        return list(values) * n_axes
    if len(values) != n_axes:
        raise BadValue(what, values, f"one value or {n_axes}, one per axis")
    return list(values)


def loop_axis(channel: str | None, rig: RigSession) -> tuple[int, DacChannel, AdcChannel, int]:
    """The ``--channel`` axis (default the rig's first): its index, DAC, feedback ADC and scan column."""
    axes = rig.profile.axes
    names = [dac.name for dac, _ in axes]
    if not axes:
        raise BadValue("rig axes", rig.profile.name, "a profile with a DAC that names its feedback channel")
    name = channel or names[0]
    if name not in names:
        raise BadValue("--channel", name, f"an axis of rig {rig.profile.name!r}: {', '.join(names)}")
    index = names.index(name)
    dac, feedback = axes[index]
    scanned = [c.name if c is not None else None for c in rig.iface.channels]
    return index, dac, feedback, scanned.index(feedback.name)


def hold_codes(rig: RigSession) -> list[int]:
    """Every axis at its safe code: the other axes stay put while one loop is tested."""
    return [dac.safe_code for dac, _ in rig.profile.axes]


def motion_facts(motion: Any, sampled: SampledMotion, procedure: str, **more: Any) -> dict[str, Any]:
    """What a tuned table's header says produced it."""
    return {"procedure": procedure, "motion": motion.name, "params": dict(motion.params), **more,
            "interval_s": sampled.interval_s}


@dataclass
class LoopOptions:
    """The loop a single-loop test works on: `bench run identify` and `bench run selftune`."""

    channel: str | None = setting(None, "the loop's input: a DAC axis of the rig", parse=text_value,
                                  default_text="the first")
    offset: float = setting(0.0, "operating point the test works about, units of the channel", min=-1e6, max=1e6)
    save_model: Path | None = setting(None, "write the model here (JSON); it is also attached to the run log",
                                      parse=path, metavar="PATH")
