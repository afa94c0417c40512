"""A text file the user named, read bounded and checked, so every reader refuses one way.

Profiles (`drivers.profile`), motions (`bench.motion.loader`) and command tables
(`bench.procedures.tablefile`) are all small UTF-8 files named on the command line: a wrong
one must be a one-line error naming the option and the file, never a traceback or a read of
gigabytes.
"""

from __future__ import annotations

from pathlib import Path

from drivers.errors import BadValue


def read_text(path: str | Path, where: str, kind: str, max_bytes: int, *,
              error: type[BadValue] = BadValue, too_big: str | None = None) -> str:
    """The UTF-8 text of ``path``, at most ``max_bytes`` long.

    Args:
        path: the file.
        where: what named it, for the message (``"--motion demo.toml"``).
        kind: what it should be (``"TOML motion file"``), for the message.
        max_bytes: the largest file read, bytes.
        error: the error raised (`BadValue`, or a subclass such as `ProfileError`).
        too_big: what a file over ``max_bytes`` is told was expected (default: the size).

    Raises:
        BadValue: (``error``) the file cannot be opened (missing, a directory, no
            permission), is larger than ``max_bytes``, or is not UTF-8.
    """
    try:
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(where, type(exc).__name__, f"a readable {kind} ({exc.strerror})") from None
    if len(raw) > max_bytes:
        raise error(where, f"more than {max_bytes} bytes", too_big or f"a {kind} of at most {max_bytes} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(where, f"byte 0x{raw[exc.start]:02x} at offset {exc.start}", f"a UTF-8 {kind}") from None
