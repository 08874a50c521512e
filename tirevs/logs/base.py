"""The part every log reader shares: opening (and decompressing) the file once, the counters,
malformed-line reports, progress, and reading whole lines a chunk at a time.

A format's reader subclasses :class:`LogReader` and implements :meth:`LogReader.read_batches`;
:func:`tirevs.logs.open_log` picks the subclass.
"""

from __future__ import annotations

import gzip
import os
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, ClassVar

from tirevs.errors import LogFormatError
from tirevs.logs.frames import Frame, FrameBatch
from tirevs.logs.lineshape import first_interface

__all__ = ["LogReader"]


class LogReader:
    """The frames of one log file, read once, with its counts and progress as attributes.

    Use :func:`tirevs.logs.open_log` to build one. :meth:`batches` yields one
    :class:`~tirevs.logs.frames.FrameBatch` per chunk; iterating yields the same frames as
    :data:`~tirevs.logs.frames.Frame` tuples. A reader is read once, either way.

    Attributes
    ----------
    path : Path
    format : str
        One of :data:`tirevs.logs.FORMATS`.
    compressed : bool
        gzip-compressed file.
    size_bytes : int
        Size of the file on disk (compressed size for ``.gz``).
    lines : int
        Lines read so far (text formats).
    frames : int
        Frames read so far.
    malformed : int
        Lines that could not be read.
    messages : list of str
        The first ``max_messages`` malformed lines as ``FILE:LINE: reason``.
    channels : list of str
        Interface or channel names seen, in order of appearance (candump formats; python-can
        formats: the channels the reader reports, as text).
    has_timestamps : bool
        False for a candump screen log printed without time stamps.
    stopped_early : bool
        Reading ended before the end of the file (a read error, or python-can gave up).
    """

    #: bytes asked of the file per read (a chunk is about this size)
    chunk_bytes: ClassVar[int] = 1 << 20
    #: malformed lines and read errors are reported with their line number
    numbers_lines: ClassVar[bool] = True
    #: the channel names are interface names (``can0``), which replay writes back
    names_interfaces: ClassVar[bool] = True

    def __init__(self, path: str | os.PathLike, fmt: str, compressed: bool, *,
                 strict: bool = False, max_messages: int = 5,
                 progress: Callable[[LogReader], None] | None = None) -> None:
        self.path = Path(path)
        self.format = fmt
        self.compressed = compressed
        self.strict = strict
        self.max_messages = max_messages
        self.progress = progress
        try:
            self.size_bytes = self.path.stat().st_size
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        self.lines = 0
        self.frames = 0
        self.malformed = 0
        self.messages: list[str] = []
        self.channels: list[str] = []
        self.has_timestamps = True
        self.stopped_early = False
        self._raw: IO[bytes] | None = None
        self._used = False

    # ------------------------------------------------------------------ progress
    @property
    def bytes_read(self) -> int:
        """Bytes of the file on disk consumed so far (compressed bytes for ``.gz``)."""
        raw = self._raw
        if raw is None or raw.closed:
            return self.size_bytes if self._used else 0
        try:
            return raw.tell()
        except (OSError, ValueError):
            return 0

    @property
    def fraction_read(self) -> float:
        return self.bytes_read / self.size_bytes if self.size_bytes else 1.0

    # ------------------------------------------------------------------ for the formats
    def report(self, lineno: int | None, reason: str) -> None:
        """Count a malformed line and keep its message; in strict mode raise it.

        Raises
        ------
        LogFormatError
            ``strict`` is set.
        """
        self.malformed += 1
        where = f"{self.path}:{lineno}" if lineno is not None else f"{self.path}"
        msg = f"{where}: {reason}"
        if self.strict:
            raise LogFormatError(msg)
        if len(self.messages) < self.max_messages:
            self.messages.append(msg)

    def note_channels(self, names: set[bytes]) -> None:
        """Add the interface names of ``names`` not listed yet (sorted, as a chunk's names
        come as a set)."""
        if len(names) != len(self.channels):
            known = set(self.channels)
            self.channels.extend(sorted(c.decode("ascii", "replace") for c in names
                                        if c.decode("ascii", "replace") not in known))

    def peek_channel(self, lines: list[bytes]) -> None:
        """Note the interface of the first frame line of the first chunk before any frame is
        read, so that it comes first in :attr:`channels`."""
        name = first_interface(lines)
        if name is not None:
            self.channels.append(name)

    def line_chunks(self, stream: IO[bytes]) -> Iterator[list[bytes]]:
        """Lists of whole lines (without their ``\\n``), about :attr:`chunk_bytes` at a time.

        :attr:`lines` counts a chunk once the consumer asks for the next one; progress is
        reported then. ``read1``: a damaged .gz gives the lines before the damage, then the
        error.
        """
        read = getattr(stream, "read1", stream.read)
        progress = self.progress
        first = True
        rest = b""
        while True:
            block = read(self.chunk_bytes)  # a damaged .gz raises here: batches() reports it
            if not block:
                if rest:
                    yield [rest]
                    self.lines += 1
                return
            lines = (rest + block).split(b"\n") if rest else block.split(b"\n")
            rest = lines.pop()
            if not lines:
                continue
            if first:
                first = False
                self.peek_channel(lines)
            yield lines
            self.lines += len(lines)
            if progress is not None:
                progress(self)

    def read_batches(self, stream: IO[bytes]) -> Iterator[FrameBatch]:
        """The batches of the opened, decompressed file; what a format implements.

        In strict mode the frames before a malformed line come as a batch of their own
        before the error is raised, so that nothing read is lost.
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ reading
    def batches(self) -> Iterator[FrameBatch]:
        """The frames of the log as :class:`~tirevs.logs.frames.FrameBatch` es, one per chunk
        (a batch may be empty); once per reader.

        A generator: nothing happens before the first batch is asked for. A read error or a
        truncated .gz ends it, counted as a malformed line.

        Raises
        ------
        RuntimeError
            The reader was read before.
        LogFormatError
            The file cannot be opened, or (strict) a malformed line.
        """
        if self._used:
            raise RuntimeError(f"{self.path}: a LogReader can be iterated only once")
        self._used = True
        try:
            # closed in the finally below: the generator may stop anywhere
            self._raw = open(self.path, "rb")  # noqa: SIM115
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        raw = self._raw
        stream: IO[bytes] = gzip.GzipFile(fileobj=raw, mode="rb") if self.compressed else raw
        try:
            yield from self.read_batches(stream)
        except (OSError, EOFError, zlib.error) as exc:
            # a truncated .gz or a read error: keep what was read, say where it stopped
            self.stopped_early = True
            self.report(self.lines + 1 if self.numbers_lines else None,
                        f"read error, stopped: {exc}")
        finally:
            if stream is not raw:
                stream.close()
            raw.close()
            if self.progress is not None:
                self.progress(self)

    def __iter__(self) -> Iterator[Frame]:
        for batch in self.batches():
            yield from batch.frames()

