"""Reading what ``candump`` prints on a terminal (and what people save with ``candump ... > x``).

``(000.000000)  can0  18FEBF0B   [8]  70 36 00 ...``, with absolute (``-ta``), zero-based
(``-tz``), date-time (``-tA``, ``(2024-01-02 10:11:12.123456)``, read as UTC) or no time
stamps; the ``-x`` extra columns (``RX - -``), ``[NN]`` CAN FD lengths, ``{X}`` raw DLCs,
``remote request``, ``ERRORFRAME`` and the indented ``-e`` error explanations, the ``-a``
ASCII column, ``-c`` colours. Delta time stamps (``-td``) are recognised from the first lines
or forced with the format ``candump-screen-delta``, and accumulated. A log without time
stamps gives every frame ``t = 0`` (``has_timestamps`` is False).
"""

from __future__ import annotations

import calendar
import enum
import itertools
from collections.abc import Iterator
from typing import IO

from tirevs.errors import LogFormatError
from tirevs.logs.base import LogReader
from tirevs.logs.frames import Frame, FrameBatch
from tirevs.logs.lineshape import classify_identifier, screen_frame_index

__all__ = ["ScreenReader"]


class _Stamps(enum.Enum):
    """The time stamps of a screen log."""

    NONE = "none"  # candump without -t: every frame at t = 0
    DATE = "date"  # -tA, date and time of day, read as UTC
    ABSOLUTE = "absolute"  # -ta or -tz
    DELTA = "delta"  # -td: accumulated


class ScreenReader(LogReader):
    """A candump screen log (formats ``candump-screen`` and ``candump-screen-delta``), a
    chunk of lines per batch."""

    def read_batches(self, stream: IO[bytes]) -> Iterator[FrameBatch]:
        chans: set[bytes] = set()

        def numbered() -> Iterator[tuple[int, bytes] | None]:
            for chunk in self.line_chunks(stream):
                yield from enumerate(chunk, self.lines + 1)
                yield None  # the chunk ends: its batch goes out before its names are noted
                self.note_channels(chans)

        lines = numbered()
        pending: list[tuple[int, bytes]] = []
        mode = _Stamps.DELTA if self.format == "candump-screen-delta" else None
        if mode is None:
            # absolute or delta time stamps: decided on the first lines
            for item in lines:
                if item is None:
                    continue
                pending.append(item)
                mode = self._mode(pending, final=len(pending) >= 1000)
                if mode is not None:
                    break
            else:
                mode = self._mode(pending, final=True)
        date_cache: dict[bytes, float] = {}
        t_acc = 0.0
        last_error = False
        n = 0
        group: list[Frame] = []
        try:
            for item in itertools.chain(pending, lines):
                if item is None:
                    if group:
                        yield FrameBatch.of_frames(group)
                        group = []
                    continue
                lineno, line = item
                if last_error and line[:1] == b"\t":
                    continue  # candump -e explanation of the error frame above
                fr = self._frame(line, lineno, mode, date_cache, chans)
                if fr is None:
                    continue
                if mode is _Stamps.DELTA:
                    t_acc += fr[0]
                    fr = (t_acc, *fr[1:])
                last_error = fr[5]
                n += 1
                self.frames = n
                group.append(fr)
        except LogFormatError:
            if group:  # strict: the frames before the malformed line first
                yield FrameBatch.of_frames(group)
            raise
        if group:
            yield FrameBatch.of_frames(group)
        self.note_channels(chans)

    def _mode(self, pending: list[tuple[int, bytes]], final: bool) -> _Stamps | None:
        """The kind of time stamps from the first lines; None: not sure yet."""
        stamps: list[float] = []
        for _, line in pending:
            s = line.strip()
            if not s:
                continue
            if not s.startswith(b"("):
                if screen_frame_index(s.split()) is not None:
                    self.has_timestamps = False
                    return _Stamps.NONE
                continue
            close = s.find(b")")
            inner = s[1:close]
            if b"-" in inner and b":" in inner:
                return _Stamps.DATE
            try:
                stamps.append(float(inner))
            except ValueError:
                continue
        if len(stamps) < 50 and not final:
            return None
        if any(b < a for a, b in itertools.pairwise(stamps)):
            return _Stamps.DELTA
        rising = sum(b > a for a, b in itertools.pairwise(stamps))
        if len(stamps) >= 10 and rising < (len(stamps) - 1) / 2:
            return _Stamps.DELTA  # mostly repeated values: the deltas of a periodic message
        return _Stamps.ABSOLUTE

    def _frame(self, line: bytes, lineno: int, mode: _Stamps, date_cache: dict[bytes, float],
               chans: set[bytes]) -> Frame | None:
        """The frame of one line, or None for a blank or malformed line (reported)."""
        s = line.strip()
        if not s:
            return None
        got = _stamp_and_fields(s, mode, date_cache)
        fr = got if isinstance(got, str) else _fields_frame(*got)
        if isinstance(fr, str):
            self.report(lineno, fr)
            return None
        chans.add(got[1][0])
        return fr


def _stamp_and_fields(s: bytes, mode: _Stamps, date_cache: dict[bytes, float]
                      ) -> tuple[float, list[bytes]] | str:
    """The time stamp [s] (0 without one) and the other tokens of a line, or what is wrong."""
    if s[:1] == b"\x1b":  # candump -c colours
        s = _strip_ansi(s)
    if s[:1] != b"(":
        if mode is not _Stamps.NONE:
            return "no time stamp"
        return 0.0, s.split()
    close = s.find(b")")
    if close < 0:
        return "time stamp without closing parenthesis"
    inner = s[1:close]
    try:
        t = _date_time_s(inner, date_cache) if mode is _Stamps.DATE else float(inner)
    except ValueError:
        return f"bad time stamp {inner.decode('ascii', 'replace')!r}"
    return t, s[close + 1:].split()


def _fields_frame(t: float, p: list[bytes]) -> Frame | str:
    """The frame of the tokens ``IFACE [RX|TX f f] ID [LEN] DATA...``, or what is wrong."""
    if len(p) < 3:
        return "expected 'IFACE ID [LEN] DATA'"
    i = 1
    if p[1] in (b"RX", b"TX"):  # candump -x: direction, then the FD BRS/ESI flags
        i = 4
    if len(p) < i + 2:
        return "expected 'IFACE ID [LEN] DATA'"
    ident, lentok = p[i], p[i + 1]
    try:
        arb = int(ident, 16)
        if ident[:1] in (b"-", b"+"):
            raise ValueError
    except ValueError:
        return f"bad identifier {ident.decode('ascii', 'replace')!r}"
    is_fd = False
    if lentok[:1] == b"[" and lentok[-1:] == b"]":
        inner = lentok[1:-1]
        if len(inner) == 4:
            return "CAN XL frames are not supported"
        is_fd = len(inner) == 2
    elif lentok[:1] == b"{" and lentok[-1:] == b"}":
        inner = b"8"  # raw DLC 9-F of an 8-byte classical frame
    else:
        return f"expected [LEN] after the identifier, got {lentok.decode('ascii', 'replace')!r}"
    try:
        length = int(inner)
    except ValueError:
        return f"bad length {lentok.decode('ascii', 'replace')}"
    got = classify_identifier(ident, arb)
    if isinstance(got, str):
        return got
    arb, ext, is_error = got
    rest = p[i + 2:]
    if rest[:2] == [b"remote", b"request"]:
        return (t, arb, b"", ext, True, False, False)
    if length > (64 if is_fd else 8) or len(rest) < length:
        return f"length {length} but {len(rest)} data bytes"
    try:
        data = bytes.fromhex(b" ".join(rest[:length]).decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        return "bad data bytes"
    if len(data) != length:
        return "bad data bytes"
    return (t, arb, data, ext, False, is_error, is_fd)


def _strip_ansi(s: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(s):
        if s[i] == 0x1B:
            j = s.find(b"m", i)
            i = j + 1 if j >= 0 else len(s)
            continue
        out.append(s[i])
        i += 1
    return bytes(out)


def _date_time_s(inner: bytes, cache: dict[bytes, float]) -> float:
    """Seconds since the epoch of ``YYYY-MM-DD HH:MM:SS.ffffff`` read as UTC."""
    date, _, clock = inner.strip().partition(b" ")
    day = cache.get(date)
    if day is None:
        y, m, d = (int(x) for x in date.split(b"-"))
        day = float(calendar.timegm((y, m, d, 0, 0, 0)))
        cache[date] = day
    hh, mm, ss = clock.split(b":")
    return day + int(hh) * 3600 + int(mm) * 60 + float(ss)
