"""Rig profiles as data: the shipped ones (``drivers/profiles/*.toml``) found by name, any other by path.

The driver reads profiles, so a run on real hardware needs nothing of the simulator.
"""

from __future__ import annotations

from pathlib import Path

from drivers.errors import ProfileError
from drivers.profile import RigProfile

HERE = Path(__file__).parent


def shipped() -> list[str]:
    """Names of the shipped profiles."""
    return sorted(p.stem for p in HERE.glob("*.toml"))


def load_profile(name_or_path: str) -> RigProfile:
    """Load a shipped profile by name (``"demo"``) or any profile file by path."""
    path = Path(name_or_path)
    # A directory that happens to share a profile's name (./robot) is not a profile file.
    if path.suffix == ".toml" or path.is_file():
        if not path.is_file():
            raise ProfileError("--rig", name_or_path, "an existing profile file")
        return RigProfile.load(path)
    candidate = HERE / f"{name_or_path}.toml"
    if not candidate.is_file():
        raise ProfileError("--rig", name_or_path, f"one of {shipped()} or a path to a .toml profile")
    return RigProfile.load(candidate)
