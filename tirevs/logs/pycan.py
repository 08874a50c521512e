"""Reading the log formats python-can reads: Vector ASC and BLF, PEAK TRC, python-can CSV and
ASAM MDF4 (``mf4`` needs the optional ``asammdf`` package).

ASC and TRC keep python-can's default of time stamps relative to the start of the
measurement. python-can cannot resume after a line it cannot read: reading stops there, and
the text formats report it with its line number.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Iterator
from typing import IO, Any, Final

from tirevs.errors import LogFormatError
from tirevs.logs.base import LogReader
from tirevs.logs.frames import Frame, FrameBatch

__all__ = ["PythonCanReader"]

#: formats without lines: no line numbers, no text decoding
_BINARY_FORMATS: Final = frozenset({"blf", "mf4"})
#: frames per batch (and per progress call)
_BATCH_FRAMES: Final = 0x4000


class _CountingText:
    """A text stream that counts the lines python-can's text readers take from it."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self.line = 0

    def __iter__(self) -> _CountingText:
        return self

    def __next__(self) -> str:
        line = next(self._stream)
        self.line += 1
        return line

    def readline(self, *args: Any) -> str:
        line = self._stream.readline(*args)
        if line:
            self.line += 1
        return line

    def read(self, *args: Any) -> str:
        return self._stream.read(*args)

    def close(self) -> None:
        self._stream.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


class PythonCanReader(LogReader):
    """A log in one of python-can's formats, :data:`_BATCH_FRAMES` frames per batch.

    ``frames`` and ``lines`` are brought up to date at each progress call and at the end.
    """

    numbers_lines = False
    names_interfaces = False

    def __init__(self, path: str | os.PathLike, fmt: str, compressed: bool, *,
                 strict: bool = False, max_messages: int = 5,
                 progress: Callable[[LogReader], None] | None = None) -> None:
        super().__init__(path, fmt, compressed, strict=strict, max_messages=max_messages,
                         progress=progress)
        if fmt == "mf4":
            from can.io import mf4
            if mf4.asammdf is None:
                raise LogFormatError(f"{self.path}: reading MF4 needs the asammdf package "
                                     "(pip install asammdf), which is not installed")

    def read_batches(self, stream: IO[bytes]) -> Iterator[FrameBatch]:
        import can  # python-can takes a while to import: only when one of its logs is read

        cls = {"asc": can.ASCReader, "blf": can.BLFReader, "trc": can.TRCReader,
               "csv": can.CSVReader, "mf4": can.MF4Reader}[self.format]
        counter: _CountingText | None = None
        if self.format in _BINARY_FORMATS:
            fobj: Any = stream
        else:
            counter = _CountingText(io.TextIOWrapper(stream, encoding="utf-8",
                                                     errors="replace", newline=None))
            fobj = counter
        progress = self.progress
        n = 0
        chans: dict[str, None] = {}
        group: list[Frame] = []
        try:
            for msg in cls(fobj):
                ch = msg.channel
                if ch is not None and ch not in chans:
                    chans[ch] = None
                    self.channels.append(str(ch))
                n += 1
                group.append((msg.timestamp, msg.arbitration_id, bytes(msg.data or b""),
                              msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
                              msg.is_fd))
                if not n % _BATCH_FRAMES:
                    yield FrameBatch.of_frames(group)
                    group = []
                    if progress is not None:
                        self.frames = n
                        if counter is not None:
                            self.lines = counter.line
                        progress(self)
        except Exception as exc:  # noqa: BLE001 - python-can raises whatever its parser hits
            self.frames = n
            self.stopped_early = True
            line = counter.line if counter is not None else None
            self.lines = line or 0
            if group:
                yield FrameBatch.of_frames(group)
            self.report(line, f"python-can {cls.__name__} cannot read this line "
                        f"({type(exc).__name__}: {exc}); the rest of the file is skipped")
            return
        if group:
            yield FrameBatch.of_frames(group)
        self.frames = n
        if counter is not None:
            self.lines = counter.line
