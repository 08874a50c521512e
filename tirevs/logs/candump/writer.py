"""Writing ``candump -L`` logs: the line format ``(1700000000.123456) can0 18FEBF0B#0011...``
that can-utils' ``canplayer``, python-can's ``CanutilsLogReader`` and
:class:`~tirevs.logs.candump.reader.CandumpReader` read."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import IO, Final

from tirevs.logs.frames import CAN_EFF_MASK, CAN_ERR_FLAG

#: the simulator's bus time 0 in a written log (2023-11-14 22:13:20 UTC)
DEFAULT_EPOCH_S: Final = 1_700_000_000.0


def _line(stamp: str, channel: str, arbitration_id: int, data: bytes, is_extended: bool,
          is_remote: bool, is_error: bool, is_fd: bool, fd_flags: int) -> str:
    if is_error:
        ident = f"{(arbitration_id & CAN_EFF_MASK) | CAN_ERR_FLAG:08X}"
    elif is_extended:
        ident = f"{arbitration_id:08X}"
    else:
        ident = f"{arbitration_id:03X}"
    if is_remote:
        body = f"R{len(data)}" if data else "R"
    elif is_fd:
        body = f"#{fd_flags & 0xF:X}{data.hex().upper()}"
    else:
        body = data.hex().upper()
    return f"({stamp}) {channel} {ident}#{body}\n"


def format_candump_line(t_s: float, arbitration_id: int, data: bytes, is_extended: bool = True,
                        is_remote: bool = False, is_error: bool = False, is_fd: bool = False,
                        channel: str = "can0", fd_flags: int = 0,
                        stamp: str | None = None) -> str:
    """One ``candump -L`` line (with newline) of a frame stamped ``t_s`` [s, epoch].

    Error frames get ``CAN_ERR_FLAG`` in the identifier; CAN FD frames ``##<flags>``.
    ``stamp``: ``t_s`` formatted already (``f"{t_s:.6f}"``: frames of one instant share it).
    """
    if stamp is None:
        stamp = f"{t_s:.6f}"
    if is_extended and not (is_remote or is_error or is_fd):  # the common frame, at once
        return f"({stamp}) {channel} {arbitration_id:08X}#{data.hex().upper()}\n"
    return _line(stamp, channel, arbitration_id, data, is_extended, is_remote,
                 is_error, is_fd, fd_flags)


class TextSink:
    """A text file given as a path (opened and closed here) or as an open file (left open)."""

    def __init__(self, path_or_file: str | os.PathLike[str] | IO[str]) -> None:
        if isinstance(path_or_file, (str, os.PathLike)):
            self.file: IO[str] = open(path_or_file, "w", encoding="ascii", newline="\n")
            self._owned = True
            self.path: str | None = os.fspath(path_or_file)
        else:
            self.file = path_or_file
            self._owned = False
            self.path = getattr(path_or_file, "name", None)

    def close(self) -> None:
        if self._owned:
            self.file.close()
        else:
            self.file.flush()


class CandumpWriter(TextSink):
    """Writes frames stamped on a bus clock as ``candump -L`` lines.

    The time stamp is ``epoch_s + t_s`` with exactly six decimals, computed in integer
    microseconds so that it does not drift with the size of the epoch.
    """

    def __init__(self, path_or_file: str | os.PathLike[str] | IO[str], channel: str = "can0",
                 *, epoch_s: float = DEFAULT_EPOCH_S) -> None:
        if not channel or any(c.isspace() for c in channel):
            raise ValueError(f"channel {channel!r} must be a non-empty word")
        super().__init__(path_or_file)
        self.channel = channel
        self._epoch_us = round(epoch_s * 1e6)
        self.count = 0

    def write(self, t_s: float, arbitration_id: int, data: bytes) -> None:
        """Write a data frame with a 29-bit identifier sent at bus time ``t_s`` [s]."""
        sec, frac = divmod(self._epoch_us + round(t_s * 1e6), 1_000_000)
        self.file.write(_line(f"{sec}.{frac:06d}", self.channel, arbitration_id, data, True,
                              False, False, False, 0))
        self.count += 1

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_candump_log(frames: Iterable[tuple[float, int, bytes]],
                      path_or_file: str | os.PathLike[str] | IO[str], channel: str = "can0", *,
                      epoch_s: float = DEFAULT_EPOCH_S) -> int:
    """Write ``(t_s, arbitration_id, data)`` frames as a ``candump -L`` log (see
    :class:`CandumpWriter`); returns the count."""
    with CandumpWriter(path_or_file, channel, epoch_s=epoch_s) as out:
        for t_s, arbitration_id, data in frames:
            out.write(t_s, arbitration_id, data)
        return out.count
