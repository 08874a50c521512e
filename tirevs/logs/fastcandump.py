"""``candump -L`` logs -> numpy arrays per chunk, parsed by a compiled kernel.

:meth:`tirevs.logs.reader.LogReader.batches` reads a ``candump -L`` log a chunk (about a megabyte)
at a time, like iterating the reader, but yields one :class:`FrameBatch` per chunk instead of
one tuple per frame: the ordinary frames (classical data frames of 0-8 bytes, the bulk of any
J1939 log) as arrays, the others as a short list of tuples. The consumer never runs Python per
ordinary frame.

The kernel :func:`parse_chunk` takes a line only when it can decide it exactly as
:meth:`LogReader._candump <tirevs.logs.reader.LogReader>` would; every other non-blank line (CAN
FD, remote and error frames, direction flags, ``.`` separators, malformed lines, time stamps
it cannot convert exactly) goes through the same Python code as in the tuple reader, so the
frames, their order, the counters, the messages and the channels are the same as iterating
the reader, bit for bit.

Time stamps
-----------
``(S.F)`` with ``N`` the integer of all digits and ``k`` the number of fraction digits is
``N / 10**k``: when ``N < 2**53`` and ``k <= 9`` both operands are exact doubles and one IEEE
division is correctly rounded, so the result equals Python's ``float()`` of the decimal text
(also correctly rounded). Other time stamps are converted by Python.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Final

import numpy as np
import numpy.typing as npt
from numba import njit

from tirevs.errors import LogFormatError
from tirevs.logs import reader as canlog
from tirevs.logs.candump import CAN_EFF_MASK, CAN_SFF_MASK
from tirevs.logs.reader import Frame

if TYPE_CHECKING:
    from tirevs.logs.reader import LogReader

__all__ = ["FrameBatch", "candump_batches", "parse_chunk"]

#: distinct interface names per chunk the kernel remembers; beyond them it reports every
#: change of interface (still correct, only more Python work)
_CHANNEL_TABLE: Final = 32


@dataclass(frozen=True, slots=True, eq=False)
class FrameBatch:
    """The frames of one chunk of a ``candump -L`` log, in file order.

    Attributes
    ----------
    t : ndarray of float64, shape (n,)
        Time stamps [s] of the ordinary frames, equal to ``float()`` of the log's text.
    arb : ndarray of uint32, shape (n,)
        Identifiers, without flag bits.
    length : ndarray of uint8, shape (n,)
        Data lengths [bytes], 0-8.
    payload : ndarray of uint64, shape (n,)
        Data bytes as a little-endian integer, ``int.from_bytes(data, "little")``.
    ext : ndarray of bool, shape (n,)
        29-bit identifier.
    extras : list of (int, Frame)
        Every other frame (CAN FD, remote, error, and the lines read by Python) as
        ``(index, frame)``: ``frame`` comes right before the ordinary frame ``index``
        (``index == n``: after all of them). Indices never decrease.

    Ordinary frames are classical data frames with 0-8 data bytes, not remote, not error,
    not FD: ``(t[i], arb[i], payload[i].to_bytes(length[i], "little"), ext[i], False,
    False, False)`` as a :data:`~tirevs.logs.reader.Frame`.
    """

    t: npt.NDArray[np.float64]
    arb: npt.NDArray[np.uint32]
    length: npt.NDArray[np.uint8]
    payload: npt.NDArray[np.uint64]
    ext: npt.NDArray[np.bool_]
    extras: list[tuple[int, Frame]]

    def __len__(self) -> int:
        """Number of frames, ordinary ones and extras."""
        return len(self.t) + len(self.extras)

    def frames(self) -> Iterator[Frame]:
        """All frames of the batch as :data:`~tirevs.logs.reader.Frame` tuples, in file order."""
        ts, arbs, lengths = self.t.tolist(), self.arb.tolist(), self.length.tolist()
        payloads, exts = self.payload.tolist(), self.ext.tolist()
        i = 0
        for index, frame in [*self.extras, (len(ts), None)]:
            for j in range(i, index):
                yield (ts[j], arbs[j], payloads[j].to_bytes(lengths[j], "little"), exts[j],
                       False, False, False)
            i = index
            if frame is not None:
                yield frame


# ---------------------------------------------------------------------------------------------
# Kernel
# ---------------------------------------------------------------------------------------------

# The kernel compiles the globals it reads in as constants (these, the tables and the CAN id
# masks); numba's cache would not notice a change of the masks in canlog, fixed by the standard.

#: byte classes as ``bytes.split()`` sees them (``_SPACE``: ASCII whitespace but ``\\n``)
_OTHER: Final = 0
_SPACE: Final = 1
_NEWLINE: Final = 2
_EXACT_INT: Final = 1 << 53  # integers below are exact doubles


def _byte_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Byte classes (as ``bytes.split()`` sees them), hex digit values, powers of ten."""
    kind = np.zeros(256, np.uint8)
    for c in b" \t\x0b\x0c\r":
        kind[c] = _SPACE
    kind[10] = _NEWLINE
    value = np.full(256, -1, np.int8)
    for k, c in enumerate(b"0123456789abcdef"):
        value[c] = k
    for k, c in enumerate(b"ABCDEF", 10):
        value[c] = k
    return kind, value, 10.0 ** np.arange(10)


#: byte -> class, byte -> hex digit value (-1: none), 10**k for k < 10
_KIND, _HEX, _POW10 = _byte_tables()


@njit(cache=True, nogil=True, error_model="numpy")
def _grown(rows):  # 2-d int64 -> 2-d int64
    """``rows`` (2-d int64) with twice the rows, the first ones copied."""
    out = np.empty((2 * rows.shape[0], rows.shape[1]), np.int64)
    for r in range(rows.shape[0]):  # loops: a slice assignment takes seconds to compile
        for c in range(rows.shape[1]):
            out[r, c] = rows[r, c]
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def parse_chunk(buf):  # numba infers the types
    """Parse the lines of one chunk in a single pass.

    Parameters
    ----------
    buf : ndarray of uint8
        Whole lines, each ending with ``\\n``.

    Returns
    -------
    t, arb, length, payload, ext : ndarray
        The ordinary frames, see :class:`FrameBatch` (longer than ``n``: rows ``[:n]``).
    slow : ndarray of int64, shape (m, 4)
        Rows ``[:n_slow]``: the lines Python must read, ``(line index, start, end, ordinary
        frames before it)``; ``buf[start:end]`` is the line without its ``\\n``.
    chan : ndarray of int64, shape (m, 2)
        Rows ``[:n_chan]``: ``(start, end)`` of interface tokens of ordinary lines, at least
        one per distinct name among them.
    n, n_slow, n_chan, lines : int
        Rows used, and the number of lines in ``buf``.

    Notes
    -----
    A line is an ordinary frame when it has three tokens, split on ASCII whitespace as
    ``bytes.split()`` does: ``(DIGITS[.DIGITS])`` with fewer than 2**53 as the integer of
    all digits and at most 9 after the point, any interface name, and 3 (<= 0x7FF) or 8 (<=
    0x1FFFFFFF) hex digits, ``#``, an even number (<= 16) of hex digits. Blank lines are
    skipped; every other line goes to ``slow``.
    """
    # buf[np.uint64(i)]: numba does not wrap an unsigned index around (negative indices),
    # a fifth faster here
    size = buf.shape[0]
    if size and buf[size - 1] != 10:
        # every scan below stops at a line end: no bounds checks in the loops
        raise ValueError("parse_chunk: the buffer must end with a line end")
    # an ordinary line has at least 11 bytes, "(0) c 123#\\n"
    most = size // 11 + 1
    t = np.empty(most, np.float64)
    arb = np.empty(most, np.uint32)
    length = np.empty(most, np.uint8)
    payload = np.empty(most, np.uint64)
    ext = np.empty(most, np.bool_)
    slow = np.empty((64, 4), np.int64)
    chan = np.empty((16, 2), np.int64)
    tab_start = np.empty(_CHANNEL_TABLE, np.int64)
    tab_len = np.empty(_CHANNEL_TABLE, np.int64)
    n_tab = 0
    prev_start = -1
    prev_len = 0
    n = n_slow = n_chan = 0
    line = 0
    pos = 0
    while pos < size:
        i = pos
        ok = blank = False
        mant = frac = ident = id_len = a1 = b1 = n_bytes = 0
        data = np.uint64(0)
        while True:  # one pass over the line; break: not an ordinary frame (or blank)
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            if buf[np.uint64(i)] == 10:
                blank = True
                break
            if buf[np.uint64(i)] != 40:  # (
                break
            i += 1
            digits = 0
            frac = -1
            while mant < _EXACT_INT:
                c = buf[np.uint64(i)]
                if 48 <= c <= 57:
                    mant = mant * 10 + (c - 48)
                    digits += 1
                    if frac >= 0:
                        frac += 1
                elif c == 46 and frac < 0:  # .
                    frac = 0
                else:
                    break
                i += 1
            if buf[np.uint64(i)] != 41 or digits == 0 or frac > 9 or mant >= _EXACT_INT:
                break
            i += 1
            if _KIND[buf[np.uint64(i)]] != _SPACE:  # ")x...", or the line ends
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            a1 = i
            while _KIND[buf[np.uint64(i)]] == _OTHER:
                i += 1
            b1 = i
            if a1 == b1 or buf[np.uint64(i)] == 10:  # fewer than three tokens
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            a2 = i
            while _HEX[buf[np.uint64(i)]] >= 0:
                ident = ident * 16 + _HEX[buf[np.uint64(i)]]
                i += 1
            id_len = i - a2
            if buf[np.uint64(i)] != 35 or not (  # #
                    (id_len == 3 and ident <= CAN_SFF_MASK)
                    or (id_len == 8 and ident <= CAN_EFF_MASK)):
                break
            i += 1
            bad = False
            while _KIND[buf[np.uint64(i)]] == _OTHER:  # then buf[i + 1] exists
                if n_bytes == 8:
                    bad = True
                    break
                hi = _HEX[buf[np.uint64(i)]]
                lo = _HEX[buf[np.uint64(i + 1)]]
                if hi < 0 or lo < 0:
                    bad = True
                    break
                data |= np.uint64(hi * 16 + lo) << np.uint64(8 * n_bytes)
                n_bytes += 1
                i += 2
            if bad:
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            ok = buf[np.uint64(i)] == 10  # else a fourth token
            break
        if not ok:
            while buf[np.uint64(i)] != 10:
                i += 1
            if not blank:
                if n_slow == slow.shape[0]:
                    slow = _grown(slow)
                slow[n_slow, 0] = line
                slow[n_slow, 1] = pos
                slow[n_slow, 2] = i
                slow[n_slow, 3] = n
                n_slow += 1
            pos = i + 1
            line += 1
            continue
        pos = i + 1
        line += 1
        t[n] = np.float64(mant) / _POW10[max(frac, 0)]
        arb[n] = ident
        length[n] = n_bytes
        payload[n] = data
        ext[n] = id_len == 8
        n += 1
        # interface: report a name not seen yet in this chunk (the usual case: the same as
        # the line before)
        ch_len = b1 - a1
        same = ch_len == prev_len and prev_start >= 0
        if same:
            for q in range(ch_len):
                if buf[a1 + q] != buf[prev_start + q]:
                    same = False
                    break
        if same:
            continue
        prev_start = a1
        prev_len = ch_len
        known = False
        for e in range(n_tab):
            if tab_len[e] == ch_len:
                known = True
                for q in range(ch_len):
                    if buf[a1 + q] != buf[tab_start[e] + q]:
                        known = False
                        break
                if known:
                    break
        if not known:
            if n_tab < _CHANNEL_TABLE:
                tab_start[n_tab] = a1
                tab_len[n_tab] = ch_len
                n_tab += 1
            if n_chan == chan.shape[0]:
                chan = _grown(chan)
            chan[n_chan, 0] = a1
            chan[n_chan, 1] = b1
            n_chan += 1
    return t, arb, length, payload, ext, slow, chan, n, n_slow, n_chan, line


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------

class _StrictStop(Exception):
    """A strict-mode error inside a chunk, with the frames of the chunk before it."""

    def __init__(self, batch: FrameBatch, error: LogFormatError) -> None:
        super().__init__(str(error))
        self.batch = batch
        self.error = error


def _parse(reader: LogReader, data: bytes, chans: set[bytes], before: int
           ) -> tuple[FrameBatch, int]:
    """The batch and the number of lines of one chunk; ``before``: frames of the chunks
    before (for the counter ``_candump`` updates at each frame of its slow path)."""
    t, arb, length, payload, ext, slow, chan, n, n_slow, n_chan, lines = parse_chunk(
        np.frombuffer(data, np.uint8))
    for start, end in chan[:n_chan].tolist():
        chans.add(data[start:end])
    extras: list[tuple[int, Frame]] = []
    base = reader.lines + 1
    for line, start, end, index in slow[:n_slow].tolist():
        try:
            got = reader._candump_line(data[start:end], base + line)
        except LogFormatError as exc:
            raise _StrictStop(FrameBatch(t[:index], arb[:index], length[:index],
                                         payload[:index], ext[:index], extras), exc) from None
        if got is None:
            continue
        frame, ch, took_slow = got
        chans.add(ch)
        extras.append((index, frame))
        if took_slow:
            reader.frames = before + index + len(extras)
    return FrameBatch(t[:n], arb[:n], length[:n], payload[:n], ext[:n], extras), lines


def candump_batches(reader: LogReader, stream: IO[bytes]) -> Iterator[FrameBatch]:
    """One :class:`FrameBatch` per chunk of a ``candump -L`` stream (possibly empty).

    The counterpart of ``LogReader._candump`` and ``LogReader._chunks``: the same reads,
    chunks, line numbers, first-chunk channel peek and progress calls, with the same effect
    on the reader's counters, messages and channels, but a chunk is one buffer for the
    kernel instead of a list of lines. ``frames`` and ``channels`` include a batch when it
    is yielded, ``lines`` after it (as ``_chunks`` counts a chunk's lines once they are
    read). In strict mode the frames of the chunk before the first malformed line come as a
    batch of their own, then :class:`~tirevs.errors.LogFormatError` is raised, as the tuple
    reader yields those frames before raising.
    """
    read = getattr(stream, "read1", stream.read)
    progress = reader.progress
    chans: set[bytes] = set()
    n = 0
    first = True
    rest = b""
    while True:
        block = read(canlog._CHUNK_BYTES)  # a damaged .gz raises here: the caller reports it
        if not block:
            # the last line, without a line end (if there is one); the kernel needs one
            data, rest = rest + b"\n" if rest else b"", b""
        else:
            cut = block.rfind(b"\n")
            if cut < 0:
                rest += block
                continue
            data = b"".join((rest, memoryview(block)[:cut + 1])) if rest else block[:cut + 1]
            rest = block[cut + 1:]
            if first:
                first = False
                reader._peek_channel(data.split(b"\n", 1000)[:-1])
        if data:
            try:
                batch, lines = _parse(reader, data, chans, n)
            except _StrictStop as stop:
                if len(stop.batch):
                    yield stop.batch
                raise stop.error from None
            n += len(batch)
            reader.frames = n
            reader._note_channels(chans)
            yield batch
            reader.lines += lines
        if not block:
            return
        if progress is not None:
            progress(reader)
