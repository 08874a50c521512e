"""Reading ``candump -L`` logs, ``(1700000000.123456) can0 18FEBF0B#0011223344556677``.

CAN FD ``ID##<flags><data>``, remote ``ID#R`` / ``ID#R5``, error frames (identifier with
``CAN_ERR_FLAG``), the raw-DLC suffix ``_X`` of newer can-utils, ``.`` separators between
data bytes and the trailing ``T``/``R`` direction of newer ``candump`` are read. A chunk goes
through the compiled kernel (:func:`tirevs.logs.candump.kernel.parse_chunk`), which takes the
ordinary lines; every other non-blank line goes through :func:`parse_line`, the one Python
parser, which also says what is wrong with a malformed line.
"""

from __future__ import annotations

from binascii import unhexlify
from collections.abc import Iterator
from typing import IO

from tirevs.errors import LogFormatError
from tirevs.logs.base import LogReader
from tirevs.logs.frames import Frame, FrameBatch
from tirevs.logs.lineshape import classify_identifier

__all__ = ["CandumpReader", "parse_line"]

_DIRECTIONS = (b"R", b"T", b"r", b"t")
_HEX_DIGITS = b"0123456789ABCDEFabcdef"


def _plain_data(body: bytes) -> bytes | None:
    """The bytes of a data field of hex digits only (at most 8 bytes), else None."""
    try:
        data = unhexlify(body)
    except ValueError:
        return None
    return data if len(data) <= 8 else None


def parse_line(p: list[bytes]) -> tuple[Frame, bool] | str:
    """One ``candump -L`` line split in tokens: ``(frame, plain)``, or why it is malformed.

    ``plain``: a classical data frame of three tokens with hex digits only after the ``#``
    (not FD, remote, error, no direction, ``_`` or ``.``); the reader keeps its frame count
    up to date at every other frame.
    """
    direction = len(p) == 4 and p[3] in _DIRECTIONS
    if direction:
        p = p[:3]
    if len(p) != 3:
        return f"expected '(TIME) IFACE ID#DATA', got {len(p)} fields"
    ts, _, frame = p
    if not (ts[:1] == b"(" and ts[-1:] == b")"):
        return "time stamp not in parentheses"
    try:
        t = float(ts[1:-1])
    except ValueError:
        return f"bad time stamp {ts.decode('ascii', 'replace')}"
    if b"#" not in frame:
        return "no '#' between identifier and data"
    ident, _, body = frame.partition(b"#")
    bad_ident = f"bad identifier {ident.decode('ascii', 'replace')!r}"
    try:
        arb = int(ident, 16)
    except ValueError:
        return bad_ident
    if ident.startswith((b"-", b"+")):
        # int() reads a sign; a signed identifier of a plain data frame has always been read
        # as the number it spells (outputs stay identical), anywhere else it is refused
        data = _plain_data(body) if not direction and len(ident) in (3, 8) else None
        if data is None:
            return bad_ident
        return (t, arb, data, len(ident) == 8, False, False, False), True
    got = classify_identifier(ident, arb)
    if isinstance(got, str):
        return got
    arb, ext, is_error = got
    is_fd = False
    if body.startswith(b"#"):
        if ident.find(b":") >= 0 or body.count(b"#") > 1:
            return "CAN XL frames are not supported"
        is_fd = True
        if len(body) < 2 or body[1:2] not in _HEX_DIGITS:
            return "CAN FD frame without flags after '##'"
        body = body[2:]
    elif body[:1] in (b"R", b"r"):
        rest = body[1:]
        if rest and not (rest.isdigit() and int(rest) <= 8):
            return f"bad remote frame length {rest.decode('ascii', 'replace')!r}"
        return (t, arb, b"", ext, True, False, False), False
    if b"#" in body:
        return "CAN XL frames are not supported"
    plain = not (direction or is_error or is_fd)
    if not is_fd:
        us = body.find(b"_")
        if us >= 0:  # raw DLC 9-F of an 8-byte classical frame (candump -8)
            body = body[:us]
            plain = False
    if b"." in body:
        body = body.replace(b".", b"")
        plain = False
    try:
        data = unhexlify(body)
    except ValueError:
        return (f"bad data {body[:40].decode('ascii', 'replace')!r} (need an even number of "
                "hex digits)")
    if len(data) > (64 if is_fd else 8):
        return f"{len(data)} data bytes in a {'CAN FD' if is_fd else 'CAN'} frame"
    return (t, arb, data, ext, False, is_error, is_fd), plain


class _StrictStop(Exception):
    """A strict-mode error inside a chunk, with the frames of the chunk before it."""

    def __init__(self, batch: FrameBatch, error: LogFormatError) -> None:
        super().__init__(str(error))
        self.batch = batch
        self.error = error


class CandumpReader(LogReader):
    """A ``candump -L`` log, a chunk (about a megabyte) per batch.

    ``frames`` and ``channels`` include a batch when it is yielded, ``lines`` once the next
    one is asked for; within a chunk, ``frames`` is also brought up to date at each frame
    that is not plain (see :func:`parse_line`), which is what it shows after a strict-mode
    error.
    """

    def read_batches(self, stream: IO[bytes]) -> Iterator[FrameBatch]:
        # numpy and numba take about half a second to import: only when a candump log is
        # read, not when the command line starts
        import numpy as np

        from tirevs.logs.candump.kernel import parse_chunk

        read = getattr(stream, "read1", stream.read)
        progress = self.progress
        chans: set[bytes] = set()
        n = 0
        first = True
        rest = b""
        while True:
            block = read(self.chunk_bytes)  # a damaged .gz raises here: batches() reports it
            if not block:
                # the last line, without a line end (if there is one); the kernel needs one
                data, rest = rest + b"\n" if rest else b"", b""
            else:
                cut = block.rfind(b"\n")
                if cut < 0:
                    rest += block
                    continue
                data = b"".join((rest, memoryview(block)[:cut + 1])) if rest \
                    else block[:cut + 1]
                rest = block[cut + 1:]
                if first:
                    first = False
                    self.peek_channel(data.split(b"\n", 1000)[:-1])
            if data:
                try:
                    batch, lines = self._batch(parse_chunk(np.frombuffer(data, np.uint8)),
                                               data, chans, n)
                except _StrictStop as stop:
                    if len(stop.batch):
                        yield stop.batch
                    raise stop.error from None
                n += len(batch)
                self.frames = n
                self.note_channels(chans)
                yield batch
                self.lines += lines
            if not block:
                return
            if progress is not None:
                progress(self)

    def _batch(self, parsed: tuple, data: bytes, chans: set[bytes], before: int
               ) -> tuple[FrameBatch, int]:
        """The batch and the number of lines of one chunk parsed by the kernel, its other
        lines read by :func:`parse_line`; ``before``: frames of the chunks before."""
        t, arb, length, payload, ext, slow, chan, n, n_slow, n_chan, lines = parsed
        for start, end in chan[:n_chan].tolist():
            chans.add(data[start:end])
        extras: list[tuple[int, Frame]] = []
        base = self.lines + 1
        for line, start, end, index in slow[:n_slow].tolist():
            p = data[start:end].split()
            if not p:  # the kernel skips blank lines; bytes.split() agrees on what is blank
                continue
            got = parse_line(p)
            if isinstance(got, str):
                try:
                    self.report(base + line, got)
                except LogFormatError as exc:
                    raise _StrictStop(FrameBatch(t[:index], arb[:index], length[:index],
                                                 payload[:index], ext[:index], extras),
                                      exc) from None
                continue
            frame, plain = got
            chans.add(p[1])
            extras.append((index, frame))
            if not plain:
                self.frames = before + index + len(extras)
        return FrameBatch(t[:n], arb[:n], length[:n], payload[:n], ext[:n], extras), lines
