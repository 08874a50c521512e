"""Which format a log file is in, and which reader reads it: :func:`detect_format`, the one
table :data:`READERS` (format name -> reader class), :func:`open_log`.

The format is taken from ``fmt`` when given, else from the content: BLF and MF4 by their
magic bytes, the text formats by their first non-empty lines (a header, or what the lines
look like), then from the extension (``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4``); so
``candump -L`` and screen output are told apart whatever the file is called. Any format may
be gzip-compressed (``.gz``, or detected from the gzip magic bytes), decompressed as a stream.
"""

from __future__ import annotations

import gzip
import os
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Final

from tirevs.errors import LogFormatError
from tirevs.logs.base import LogReader
from tirevs.logs.candump.reader import CandumpReader
from tirevs.logs.frames import Frame
from tirevs.logs.lineshape import screen_frame_index
from tirevs.logs.pycan import PythonCanReader
from tirevs.logs.screen import ScreenReader

__all__ = ["FORMATS", "READERS", "detect_format", "open_log", "read_frames"]


#: format name -> what it is (the ``--format`` choices)
FORMATS: Final = {
    "candump": "candump -L log lines (TIME) IFACE ID#DATA",
    "candump-screen": "candump terminal output, absolute/zero-based/date or no time stamps; "
                      "delta time stamps detected",
    "candump-screen-delta": "candump -td terminal output (delta time stamps)",
    "asc": "Vector ASC (python-can)",
    "blf": "Vector BLF (python-can)",
    "trc": "PEAK TRC (python-can)",
    "csv": "python-can CSV",
    "mf4": "ASAM MDF4 (python-can, needs asammdf)",
}
_SUFFIX_FORMAT: Final = {".asc": "asc", ".blf": "blf", ".trc": "trc", ".csv": "csv",
                         ".mf4": "mf4"}
_DETECT_BYTES: Final = 1 << 16
_GZIP_MAGIC: Final = b"\x1f\x8b"


def _is_gzip(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(2) == _GZIP_MAGIC
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _head(path: Path, compressed: bool, limit: int = _DETECT_BYTES) -> bytes:
    """The first ``limit`` bytes (decompressed); of a truncated .gz, what there is."""
    try:
        with (gzip.open(path, "rb") if compressed else open(path, "rb")) as f:
            parts: list[bytes] = []
            size = 0
            try:
                while size < limit:
                    part = f.read(min(4096, limit - size))
                    if not part:
                        break
                    parts.append(part)
                    size += len(part)
            except (EOFError, zlib.error):
                if not parts:
                    raise
            return b"".join(parts)
    except (OSError, EOFError, zlib.error) as exc:
        raise LogFormatError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}"
                             ) from None


def _classify_line(line: bytes) -> str | None:
    """The format one non-empty line looks like, or None."""
    s = line.strip()
    low = s.lower()
    if low.startswith((b"date ", b"base hex", b"base dec", b"begin triggerblock")):
        return "asc"
    if s.startswith((b";$FILEVERSION", b";   Start time")):
        return "trc"
    if low.startswith(b"timestamp,arbitration_id"):
        return "csv"
    p = s.split()
    if s.startswith(b"(") and len(p) in (3, 4) and b"#" in p[2] and p[0].endswith(b")"):
        return "candump"
    if screen_frame_index(p) is not None:
        return "candump-screen"
    return None


def detect_format(path: str | os.PathLike, fmt: str | None = None) -> tuple[str, bool]:
    """Return ``(format, compressed)`` of a log file.

    Parameters
    ----------
    path : path
        The log file.
    fmt : str, optional
        Force the format (one of :data:`FORMATS`); compression is still detected.

    Raises
    ------
    LogFormatError
        The file cannot be read, ``fmt`` is unknown, or the content is not recognised.
    """
    path = Path(path)
    compressed = _is_gzip(path)
    if fmt is not None:
        if fmt not in FORMATS:
            raise LogFormatError(f"unknown log format {fmt!r} (known: {', '.join(FORMATS)})")
        return fmt, compressed
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    suffix = suffixes[-1] if suffixes else ""
    if suffix in (".blf", ".mf4"):  # binary: nothing to look at
        return _SUFFIX_FORMAT[suffix], compressed
    head = _head(path, compressed)
    if head.startswith(b"LOGG"):
        return "blf", compressed
    if head.startswith(b"MDF "):
        return "mf4", compressed
    votes: dict[str, int] = {}
    seen = 0
    for line in head.splitlines()[:-1] if len(head) == _DETECT_BYTES else head.splitlines():
        if not line.strip():
            continue
        kind = _classify_line(line)
        if kind in ("asc", "trc", "csv"):
            return kind, compressed
        if kind is not None:
            votes[kind] = votes.get(kind, 0) + 1
        seen += 1
        if seen >= 20:
            break
    if votes:
        return max(votes, key=lambda k: votes[k]), compressed
    if suffix in _SUFFIX_FORMAT:
        return _SUFFIX_FORMAT[suffix], compressed
    if not head.strip():
        # an empty file: nothing to read whatever the format; candump gives an empty reader
        return "candump", compressed
    first = next((ln for ln in head.splitlines() if ln.strip()), b"")[:60]
    what = "binary data" if any(b < 9 for b in first) else \
        f"first line {first.decode('ascii', 'replace')!r}"
    raise LogFormatError(
        f"{path}: unknown log format ({what}); "
        f"name it .asc/.blf/.trc/.csv/.mf4 or give the format (one of {', '.join(FORMATS)})")


#: format name -> the class that reads it
READERS: Final[dict[str, type[LogReader]]] = {
    "candump": CandumpReader,
    "candump-screen": ScreenReader,
    "candump-screen-delta": ScreenReader,
    "asc": PythonCanReader,
    "blf": PythonCanReader,
    "trc": PythonCanReader,
    "csv": PythonCanReader,
    "mf4": PythonCanReader,
}


def open_log(path: str | os.PathLike, fmt: str | None = None, *, strict: bool = False,
             max_messages: int = 5,
             progress: Callable[[LogReader], None] | None = None) -> LogReader:
    """Detect the format of a log file and return its reader (from :data:`READERS`).

    Parameters
    ----------
    path : path
        The log file (may be gzip-compressed).
    fmt : str, optional
        Force the format (one of :data:`FORMATS`).
    strict : bool
        Raise :class:`LogFormatError` at the first malformed line.
    max_messages : int
        How many malformed lines to keep as messages.
    progress : callable, optional
        Called with the reader about once per megabyte read and at the end.

    Raises
    ------
    LogFormatError
        Unreadable file, unknown format, or MF4 without asammdf.
    """
    fmt, compressed = detect_format(path, fmt)
    return READERS[fmt](path, fmt, compressed, strict=strict, max_messages=max_messages,
                     progress=progress)


def read_frames(path: str | os.PathLike, fmt: str | None = None, *,
                strict: bool = False) -> Iterator[Frame]:
    """The frames of one log file (see :func:`open_log`)."""
    return iter(open_log(path, fmt, strict=strict))
