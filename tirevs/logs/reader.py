"""CAN log files -> lightweight frame tuples, in file order.

Formats
-------
``candump``
    ``candump -L`` lines, ``(1700000000.123456) can0 18FEBF0B#0011223344556677``: CAN FD
    ``ID##<flags><data>``, remote ``ID#R`` / ``ID#R5``, error frames (identifier with
    ``CAN_ERR_FLAG`` 0x20000000), the raw-DLC suffix ``_X`` of newer can-utils, ``.``
    separators between data bytes, and the trailing ``T``/``R`` direction of newer
    ``candump``. python-can reads this format too (``.log``); ours is a tight hand-written
    parser, several times faster than ``can.LogReader``.
``candump-screen``
    What ``candump`` prints on a terminal (and what people save with ``candump ... > x``):
    ``(000.000000)  can0  18FEBF0B   [8]  70 36 00 ...``, with absolute (``-ta``),
    zero-based (``-tz``), date-time (``-tA``, ``(2024-01-02 10:11:12.123456)``, read as
    UTC) or no time stamps; the ``-x`` extra columns (``RX - -``), ``[NN]`` CAN FD lengths,
    ``{X}`` raw DLCs, ``remote request``, ``ERRORFRAME`` and the indented ``-e`` error
    explanations, the ``-a`` ASCII column. Delta time stamps (``-td``) are recognised
    automatically (a time stamp smaller than the one before, or mostly repeated values) or
    forced with ``candump-screen-delta``; they are accumulated. A log without time stamps
    gives every frame ``t = 0`` (:attr:`LogReader.has_timestamps` is False).
``asc``, ``blf``, ``trc``, ``csv``, ``mf4``
    Read by python-can's readers (``mf4`` needs the optional ``asammdf`` package). ASC and
    TRC keep python-can's default of time stamps relative to the start of the measurement.

Any of them may be gzip-compressed (``.gz``, or detected from the gzip magic bytes); the file
is decompressed as a stream, never in full.

The format is taken from ``fmt`` when given, else from the content: BLF and MF4 by their
magic bytes, the text formats by their first non-empty lines (a header, or what the lines
look like), then from the extension (``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4``); so
``candump -L`` and screen output are told apart whatever the file is called. python-can's
own ``LogReader`` goes by the extension alone (``.log`` is ``candump -L`` to it) and handles
``X.gz`` only for names with exactly two suffixes; here any gzip file is recognised.

Frames
------
Each frame is the tuple :data:`Frame` ``(t_s, arbitration_id, data, is_extended,
is_remote, is_error, is_fd)``: time stamp [s] on the log's clock, identifier without flag
bits (for an error frame: the error class bits), payload ``bytes`` (empty for a remote
frame), and the flags as in ``can.Message``. A tuple rather than a ``can.Message`` because
building a ``Message`` costs more than parsing the line.

Errors
------
A line that cannot be parsed is counted in :attr:`LogReader.malformed`; the first
:attr:`LogReader.max_messages` are kept as ``FILE:LINE: reason`` in
:attr:`LogReader.messages`, and reading goes on with the next line. With ``strict=True`` the
first one raises :class:`~tirevs.errors.LogFormatError` with that one line. A file whose
format cannot be recognised raises :class:`~tirevs.errors.LogFormatError` when opened. For
python-can's formats the reader stops at the first line python-can cannot read (it cannot
resume), and reports it with its line number for the text formats.
"""

from __future__ import annotations

import calendar
import gzip
import io
import itertools
import os
import zlib
from binascii import unhexlify
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Final, TypeAlias

from tirevs.errors import LogFormatError
from tirevs.logs.candump import CAN_EFF_MASK, CAN_ERR_FLAG, CAN_SFF_MASK

if TYPE_CHECKING:
    from tirevs.logs.fastcandump import FrameBatch

__all__ = [
    "FORMATS",
    "Frame",
    "LogReader",
    "detect_format",
    "open_log",
    "read_frames",
]

Frame: TypeAlias = tuple[float, int, bytes, bool, bool, bool, bool]
"""``(t_s, arbitration_id, data, is_extended, is_remote, is_error, is_fd)``."""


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
_BINARY_FORMATS: Final = frozenset({"blf", "mf4"})
_CHUNK_BYTES: Final = 1 << 20
_DETECT_BYTES: Final = 1 << 16
_GZIP_MAGIC: Final = b"\x1f\x8b"


# ---------------------------------------------------------------------------------------------
# Detection
# ---------------------------------------------------------------------------------------------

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
    if _screen_frame_index(p) is not None:
        return "candump-screen"
    return None


def _screen_frame_index(p: list[bytes]) -> int | None:
    """Index of the ``[len]`` token of a screen-format line split in tokens, or None."""
    # [(ts) [...]] iface [RX|TX f f] id [len] ...: the length token is at most 7th
    for i in range(2, min(len(p), 8)):
        tok = p[i]
        if (tok[:1] == b"[" and tok[-1:] == b"]") or (tok[:1] == b"{" and tok[-1:] == b"}"):
            return i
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


# ---------------------------------------------------------------------------------------------
# Writing candump -L
# ---------------------------------------------------------------------------------------------

# ---------------------------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------------------------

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


class LogReader:
    """Iterate over the frames of one log file; counts and progress as attributes.

    Use :func:`open_log` to build one. Iterating yields :data:`Frame` tuples in file order;
    a reader can be iterated once.

    Attributes
    ----------
    path : Path
    format : str
        One of :data:`FORMATS`.
    compressed : bool
        gzip-compressed file.
    size_bytes : int
        Size of the file on disk (compressed size for ``.gz``).
    lines : int
        Lines read so far (text formats).
    frames : int
        Frames yielded so far.
    malformed : int
        Lines that could not be read.
    messages : list of str
        The first ``max_messages`` malformed lines as ``FILE:LINE: reason``.
    channels : list of str
        Interface or channel names seen, in order of appearance (candump formats; python-can
        formats: the channels the reader reports, as text).
    has_timestamps : bool
        False for a candump screen log printed without time stamps.
    """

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
        if fmt == "mf4":
            from can.io import mf4
            if mf4.asammdf is None:
                raise LogFormatError(f"{self.path}: reading MF4 needs the asammdf package "
                                     "(pip install asammdf), which is not installed")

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

    # ------------------------------------------------------------------ errors
    def _bad(self, lineno: int | None, reason: str) -> None:
        self.malformed += 1
        where = f"{self.path}:{lineno}" if lineno is not None else f"{self.path}"
        msg = f"{where}: {reason}"
        if self.strict:
            raise LogFormatError(msg)
        if len(self.messages) < self.max_messages:
            self.messages.append(msg)

    # ------------------------------------------------------------------ iteration
    def __iter__(self) -> Iterator[Frame]:
        if self.format == "candump":
            return self._reading(self._candump)
        if self.format.startswith("candump-screen"):
            delta = self.format == "candump-screen-delta"
            return self._reading(lambda stream: self._screen(stream, delta))
        return self._reading(self._python_can)

    def batches(self) -> Iterator[FrameBatch]:
        """The frames of a ``candump -L`` log as :class:`~tirevs.logs.fastcandump.FrameBatch` es, one
        per chunk (about a megabyte), parsed by a compiled kernel.

        The same frames, in the same order, and the same counters, messages, channels,
        progress calls and errors as iterating the reader; like iteration, only once. A
        batch may be empty (a chunk without frames).

        Raises
        ------
        ValueError
            The log is not in the ``candump`` format (iterate the reader for the others).
        """
        if self.format != "candump":
            raise ValueError(f"{self.path}: batches() reads only the candump format, not "
                             f"{self.format!r}; iterate the reader for its frames")
        from tirevs.logs.fastcandump import candump_batches  # imports numba: only when asked for
        return self._reading(lambda stream: candump_batches(self, stream))

    def _reading(self, body: Callable[[IO[bytes]], Iterator[Any]]) -> Iterator[Any]:
        """What ``body(stream)`` yields from the opened (and decompressed) file, once per
        reader (a generator: nothing happens before the first item is asked for); a read
        error or a truncated .gz ends it, counted as a malformed line."""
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
            yield from body(stream)
        except (OSError, EOFError, zlib.error) as exc:
            # a truncated .gz or a read error: keep what was read, say where it stopped
            self.stopped_early = True
            self._bad(self.lines + 1 if self.format.startswith("candump") else None,
                      f"read error, stopped: {exc}")
        finally:
            if stream is not raw:
                stream.close()
            raw.close()
            if self.progress is not None:
                self.progress(self)

    def _chunks(self, stream: IO[bytes]) -> Iterator[list[bytes]]:
        """Lists of whole lines, about a megabyte at a time (``read1``: a damaged .gz gives
        the lines before the damage, then the error)."""
        read = getattr(stream, "read1", stream.read)
        progress = self.progress
        first = True
        rest = b""
        while True:
            block = read(_CHUNK_BYTES)  # a damaged .gz raises here: __iter__ reports it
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
                self._peek_channel(lines)
            yield lines
            self.lines += len(lines)
            if progress is not None:
                progress(self)

    def _candump(self, stream: IO[bytes]) -> Iterator[Frame]:
        """``candump -L``, line by line (``batches`` reads it faster, with the same result)."""
        chans: set[bytes] = set()
        add_chan = chans.add
        line_frame = self._candump_line
        n = 0
        for chunk in self._chunks(stream):
            for lineno, line in enumerate(chunk, self.lines + 1):
                got = line_frame(line, lineno)
                if got is None:
                    continue
                fr, ch, slow = got
                add_chan(ch)
                n += 1
                if slow:
                    self.frames = n
                yield fr
            self.frames = n
            self._note_channels(chans)
        self.frames = n
        self._note_channels(chans)

    def _candump_line(self, line: bytes, lineno: int) -> tuple[Frame, bytes, bool] | None:
        """One ``candump -L`` line: ``(frame, interface, slow)``, or None for a blank or
        malformed line (reported). The common form is checked here; any other line is
        retried by :meth:`_candump_slow` (``slow``), which says what is wrong with it."""
        p = line.split()
        try:
            ts, ch, frame = p
            if ts[0] != 40 or ts[-1] != 41:  # "(" ... ")"
                raise ValueError
            t = float(ts[1:-1])
            ident, body = frame.split(b"#", 1)
            arb = int(ident, 16)
            data = unhexlify(body)
            if len(ident) == 8:
                if arb > CAN_EFF_MASK or len(data) > 8:
                    raise ValueError
                ext = True
            elif len(ident) == 3 and arb <= CAN_SFF_MASK and len(data) <= 8:
                ext = False
            else:
                raise ValueError
        except (ValueError, IndexError):
            if not p:
                return None
            fr = self._candump_slow(p, lineno)
            return None if fr is None else (fr, p[1], True)
        return (t, arb, data, ext, False, False, False), ch, False

    def _peek_channel(self, chunk: list[bytes]) -> None:
        """Note the interface of the first frame line before any frame is yielded."""
        for line in chunk[:1000]:
            s = line.strip()
            if s.startswith(b"("):
                s = s[s.find(b")") + 1:]
            p = s.split()
            if len(p) >= 2 and (b"#" in p[1] or _screen_frame_index([b"", b""] + p[1:])
                                is not None):
                self.channels.append(p[0].decode("ascii", "replace"))
                return

    def _note_channels(self, chans: set[bytes]) -> None:
        if len(chans) != len(self.channels):
            known = set(self.channels)
            self.channels.extend(sorted(c.decode("ascii", "replace") for c in chans
                                        if c.decode("ascii", "replace") not in known))

    def _candump_slow(self, p: list[bytes], lineno: int) -> Frame | None:
        """Parse a ``candump -L`` line the fast path refused; report and return None if it is
        malformed."""
        if len(p) == 4 and p[3] in (b"R", b"T", b"r", b"t"):
            p = p[:3]
        if len(p) != 3:
            self._bad(lineno, f"expected '(TIME) IFACE ID#DATA', got {len(p)} fields")
            return None
        ts, _, frame = p
        if not (ts[:1] == b"(" and ts[-1:] == b")"):
            self._bad(lineno, "time stamp not in parentheses")
            return None
        try:
            t = float(ts[1:-1])
        except ValueError:
            self._bad(lineno, f"bad time stamp {ts.decode('ascii', 'replace')}")
            return None
        if b"#" not in frame:
            self._bad(lineno, "no '#' between identifier and data")
            return None
        ident, _, body = frame.partition(b"#")
        try:
            arb = int(ident, 16)
        except ValueError:
            self._bad(lineno, f"bad identifier {ident.decode('ascii', 'replace')!r}")
            return None
        if ident.startswith((b"-", b"+")):
            self._bad(lineno, f"bad identifier {ident.decode('ascii', 'replace')!r}")
            return None
        is_error = bool(arb & CAN_ERR_FLAG) and len(ident) == 8
        if is_error:
            arb &= CAN_EFF_MASK
            ext = True
        elif len(ident) == 8:
            if arb > CAN_EFF_MASK:
                self._bad(lineno, f"identifier {ident.decode()} has more than 29 bits")
                return None
            ext = True
        elif len(ident) == 3:
            if arb > CAN_SFF_MASK:
                self._bad(lineno, f"11-bit identifier {ident.decode()} out of range")
                return None
            ext = False
        else:
            self._bad(lineno, f"identifier {ident.decode('ascii', 'replace')!r} must have 3 "
                      "or 8 hex digits")
            return None
        is_fd = is_remote = False
        if body.startswith(b"#"):
            if ident.find(b":") >= 0 or body.count(b"#") > 1:
                self._bad(lineno, "CAN XL frames are not supported")
                return None
            is_fd = True
            if len(body) < 2 or body[1:2] not in b"0123456789ABCDEFabcdef":
                self._bad(lineno, "CAN FD frame without flags after '##'")
                return None
            body = body[2:]
        elif body[:1] in (b"R", b"r"):
            is_remote = True
            rest = body[1:]
            if rest and not (rest.isdigit() and int(rest) <= 8):
                self._bad(lineno, f"bad remote frame length {rest.decode('ascii', 'replace')!r}")
                return None
            return (t, arb, b"", ext, True, False, False)
        if b"#" in body:
            self._bad(lineno, "CAN XL frames are not supported")
            return None
        if not is_fd:
            us = body.find(b"_")
            if us >= 0:  # raw DLC 9-F of an 8-byte classical frame (candump -8)
                body = body[:us]
        body = body.replace(b".", b"")
        try:
            data = unhexlify(body)
        except ValueError:
            self._bad(lineno, f"bad data {body[:40].decode('ascii', 'replace')!r} (need an "
                      "even number of hex digits)")
            return None
        if len(data) > (64 if is_fd else 8):
            self._bad(lineno, f"{len(data)} data bytes in a {'CAN FD' if is_fd else 'CAN'} "
                      "frame")
            return None
        return (t, arb, data, ext, is_remote, is_error, is_fd)

    # ------------------------------------------------------------------ screen format
    def _screen(self, stream: IO[bytes], delta: bool) -> Iterator[Frame]:
        chans: set[bytes] = set()

        def numbered() -> Iterator[tuple[int, bytes]]:
            for chunk in self._chunks(stream):
                yield from enumerate(chunk, self.lines + 1)
                self._note_channels(chans)

        lines = numbered()
        pending: list[tuple[int, bytes]] = []
        mode: str | None = "delta" if delta else None
        if mode is None:
            # absolute or delta time stamps: decided on the first lines
            for item in lines:
                pending.append(item)
                mode = self._screen_mode(pending, final=len(pending) >= 1000)
                if mode is not None:
                    break
            else:
                mode = self._screen_mode(pending, final=True)
        date_cache: dict[bytes, float] = {}
        t_acc = 0.0
        last_error = False
        n = 0
        for lineno, line in itertools.chain(pending, lines):
            if last_error and line[:1] == b"\t":
                continue  # candump -e explanation of the error frame above
            fr = self._screen_line(line, lineno, mode, date_cache, chans)
            if fr is None:
                continue
            if mode == "delta":
                t_acc += fr[0]
                fr = (t_acc, *fr[1:])
            last_error = fr[5]
            n += 1
            self.frames = n
            yield fr
        self._note_channels(chans)

    def _screen_mode(self, pending: list[tuple[int, bytes]], final: bool) -> str | None:
        """``none``, ``date``, ``absolute`` or ``delta`` from the first time stamps."""
        stamps: list[float] = []
        for _, line in pending:
            s = line.strip()
            if not s:
                continue
            if not s.startswith(b"("):
                if _screen_frame_index(s.split()) is not None:
                    self.has_timestamps = False
                    return "none"
                continue
            close = s.find(b")")
            inner = s[1:close]
            if b"-" in inner and b":" in inner:
                return "date"
            try:
                stamps.append(float(inner))
            except ValueError:
                continue
        if len(stamps) < 50 and not final:
            return None
        if any(b < a for a, b in itertools.pairwise(stamps)):
            return "delta"
        rising = sum(b > a for a, b in itertools.pairwise(stamps))
        if len(stamps) >= 10 and rising < (len(stamps) - 1) / 2:
            return "delta"  # mostly repeated values: the deltas of a periodic message
        return "absolute"

    def _screen_line(self, line: bytes, lineno: int, mode: str, date_cache: dict[bytes, float],
                     chans: set[bytes]) -> Frame | None:
        s = line.strip()
        if not s:
            return None
        if s[:1] == b"\x1b":  # candump -c colours
            s = _strip_ansi(s)
        t = 0.0
        if s[:1] == b"(":
            close = s.find(b")")
            if close < 0:
                self._bad(lineno, "time stamp without closing parenthesis")
                return None
            inner = s[1:close]
            try:
                t = _date_time_s(inner, date_cache) if mode == "date" else float(inner)
            except ValueError:
                self._bad(lineno, f"bad time stamp {inner.decode('ascii', 'replace')!r}")
                return None
            p = s[close + 1:].split()
        elif mode != "none":
            self._bad(lineno, "no time stamp")
            return None
        else:
            p = s.split()
        if len(p) < 3:
            self._bad(lineno, "expected 'IFACE ID [LEN] DATA'")
            return None
        i = 1
        if p[1] in (b"RX", b"TX"):  # candump -x: direction, then the FD BRS/ESI flags
            i = 4
        if len(p) < i + 2:
            self._bad(lineno, "expected 'IFACE ID [LEN] DATA'")
            return None
        ident, lentok = p[i], p[i + 1]
        try:
            arb = int(ident, 16)
            if ident[:1] in (b"-", b"+"):
                raise ValueError
        except ValueError:
            self._bad(lineno, f"bad identifier {ident.decode('ascii', 'replace')!r}")
            return None
        is_fd = False
        if lentok[:1] == b"[" and lentok[-1:] == b"]":
            inner = lentok[1:-1]
            if len(inner) == 4:
                self._bad(lineno, "CAN XL frames are not supported")
                return None
            is_fd = len(inner) == 2
        elif lentok[:1] == b"{" and lentok[-1:] == b"}":
            inner = b"8"  # raw DLC 9-F of an 8-byte classical frame
        else:
            self._bad(lineno, f"expected [LEN] after the identifier, got "
                      f"{lentok.decode('ascii', 'replace')!r}")
            return None
        try:
            length = int(inner)
        except ValueError:
            self._bad(lineno, f"bad length {lentok.decode('ascii', 'replace')}")
            return None
        is_error = len(ident) == 8 and bool(arb & CAN_ERR_FLAG)
        if is_error:
            arb &= CAN_EFF_MASK
            ext = True
        elif len(ident) == 8:
            ext = True
            if arb > CAN_EFF_MASK:
                self._bad(lineno, f"identifier {ident.decode()} has more than 29 bits")
                return None
        elif len(ident) == 3:
            ext = False
            if arb > CAN_SFF_MASK:
                self._bad(lineno, f"11-bit identifier {ident.decode()} out of range")
                return None
        else:
            self._bad(lineno, f"identifier {ident.decode('ascii', 'replace')!r} must have 3 "
                      "or 8 hex digits")
            return None
        rest = p[i + 2:]
        if rest[:2] == [b"remote", b"request"]:
            chans.add(p[0])
            return (t, arb, b"", ext, True, False, False)
        if length > (64 if is_fd else 8) or len(rest) < length:
            self._bad(lineno, f"length {length} but {len(rest)} data bytes")
            return None
        try:
            data = bytes.fromhex(b" ".join(rest[:length]).decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            self._bad(lineno, "bad data bytes")
            return None
        if len(data) != length:
            self._bad(lineno, "bad data bytes")
            return None
        chans.add(p[0])
        return (t, arb, data, ext, False, is_error, is_fd)

    # ------------------------------------------------------------------ python-can formats
    def _python_can(self, stream: IO[bytes]) -> Iterator[Frame]:
        import can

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
        try:
            reader = cls(fobj)
            for msg in reader:
                ch = msg.channel
                if ch is not None and ch not in chans:
                    chans[ch] = None
                    self.channels.append(str(ch))
                n += 1
                yield (msg.timestamp, msg.arbitration_id, bytes(msg.data or b""),
                       msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd)
                if progress is not None and not n & 0x3FFF:
                    self.frames = n
                    if counter is not None:
                        self.lines = counter.line
                    progress(self)
        except LogFormatError:
            raise
        except Exception as exc:  # noqa: BLE001 - python-can raises whatever its parser hits
            self.frames = n
            self.stopped_early = True
            line = counter.line if counter is not None else None
            self.lines = line or 0
            self._bad(line, f"python-can {cls.__name__} cannot read this line "
                      f"({type(exc).__name__}: {exc}); the rest of the file is skipped")
            return
        self.frames = n
        if counter is not None:
            self.lines = counter.line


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


def open_log(path: str | os.PathLike, fmt: str | None = None, *, strict: bool = False,
             max_messages: int = 5,
             progress: Callable[[LogReader], None] | None = None) -> LogReader:
    """Detect the format of a log file and return a :class:`LogReader` for it.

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
    return LogReader(path, fmt, compressed, strict=strict, max_messages=max_messages,
                     progress=progress)


def read_frames(path: str | os.PathLike, fmt: str | None = None, *,
                strict: bool = False) -> Iterator[Frame]:
    """The frames of one log file (see :func:`open_log`)."""
    return iter(open_log(path, fmt, strict=strict))
