"""Files a run writes: checked before the run starts, then written whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path

from drivers.errors import BadValue
from drivers.textfile import read_text


MAX_INPUT_BYTES = 16 * 2**20
"""The largest file a run reads (a profile, a motion, a table): the shipped ones are a few kB,
and a table of 16 MiB is already some 10⁶ rows."""


def check_input_file(option: str, path: Path) -> None:
    """Refuse ``path`` as the text file ``option`` reads unless it is one: a readable regular
    file of at most `MAX_INPUT_BYTES`, in UTF-8.

    Raises:
        BadValue: naming ``option`` and saying what is wrong with ``path``.
    """
    path = Path(path)
    if "\0" in str(path):
        raise BadValue(option, str(path), "a path without a NUL character")
    if not path.is_file():
        raise BadValue(option, str(path), "an existing file" + (", not a folder" if path.is_dir() else ""))
    read_text(path, f"{option} {path}", "text file", MAX_INPUT_BYTES,
              too_big=f"a file of at most {MAX_INPUT_BYTES // 2**20} MiB")


def check_output_path(option: str, path: Path) -> None:
    """Refuse ``path`` as the file ``option`` writes unless it can be written there.

    Its folder must exist already (a typo must not grow directory trees) and be writable, and
    the path must not be a folder or another file that cannot be replaced.

    Raises:
        BadValue: naming ``option`` and saying what is wrong with ``path``.
    """
    path = Path(path)
    parent = path.parent
    if "\0" in str(path):
        raise BadValue(option, str(path), "a path without a NUL character")
    if path.is_dir():
        raise BadValue(option, str(path), "a file name, not a folder")
    if not parent.is_dir():
        missing = next((p for p in reversed(path.parents) if not p.is_dir()), parent)
        what = "is not a folder" if missing.exists() else "does not exist"
        raise BadValue(option, str(path), f"a file in an existing folder ({missing} {what})")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BadValue(option, str(path), f"a file in a folder this user can write ({parent} is not writable)")
    if path.exists() and not (path.is_file() and os.access(path, os.W_OK)):
        raise BadValue(option, str(path), "a regular file this user can replace")


def write_atomically(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a sibling ``.partial`` file renamed over it.

    A reader (or a run killed mid-write) never sees half a file: the old file stays until the
    new one is complete. The folder must exist (`check_output_path` says so before a run);
    a failed write leaves no ``.partial`` file behind.

    Raises:
        OSError: the file could not be written.
    """
    partial = path.with_name(path.name + ".partial")
    try:
        if isinstance(data, str):
            partial.write_text(data)
        else:
            partial.write_bytes(data)
        partial.replace(path)
    except OSError:
        partial.unlink(missing_ok=True)
        raise
