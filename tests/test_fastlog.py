"""The fast candump reader: ``LogReader.batches()`` gives what iterating the reader gives.

Every comparison is against ``list(LogReader(...))`` on the same file: the frames (time stamps
with ``==`` and bit for bit), their order and types, and the reader's counters, messages,
channels and progress calls. The generated logs mix ordinary frames with CAN FD, remote and
error frames, direction flags, malformed lines of many kinds, blank lines, CRLF line ends,
odd whitespace, time stamps the kernel leaves to Python and many interfaces; small chunk sizes
put line ends on every side of a chunk boundary.
"""

from __future__ import annotations

import gzip
import math
import random
from pathlib import Path

import numpy as np
import pytest

from tirevs.errors import LogFormatError
from tirevs.logs import FrameBatch, LogReader, detect_format, open_log

FIX = Path(__file__).resolve().parent / "fixtures"
pytestmark = pytest.mark.timeout(120)

# ---------------------------------------------------------------------------------------------
# Generated logs
# ---------------------------------------------------------------------------------------------

#: interface names: mostly can0, some others, a non-ASCII one, and more than the kernel's
#: table of names per chunk holds
CHANNELS = [b"can0"] * 12 + [b"can1", b"vcan3", b"can\xff", b"x" * 40] + \
    [b"if%d" % k for k in range(50)]

#: lines that are not ordinary frames, or not frames at all; {t} is a time stamp
SPECIAL = [
    # CAN FD, remote, error frames, direction flags, raw DLC, '.' separators
    b"({t}) can0 18FEF100##1" + b"11" * 12,
    b"({t}) can0 7FF##0" + b"AB" * 64,
    b"({t}) can0 123##a",
    b"({t}) can0 123##",
    b"({t}) can0 123##G00",
    b"({t}) can0 123##1" + b"00" * 65,
    b"({t}) can0 123##1#00",
    b"({t}) can0 12:3#00",
    b"({t}) can1 123#R",
    b"({t}) can1 00012345#R",
    b"({t}) can1 123#R5",
    b"({t}) can1 123#R8",
    b"({t}) can1 123#R9",
    b"({t}) can1 123#r",
    b"({t}) can1 123#Rx",
    b"({t}) can0 20000080#0000000000000000",
    b"({t}) can0 2000000F#00",
    b"({t}) can0 3FFFFFFF#00",
    b"({t}) can0 20000004#0004000000000000 T",
    b"({t}) can0 18FEF100#FF0032FFFFFFFFFF R",
    b"({t}) can0 18FEF100#FF0032FFFFFFFFFF r",
    b"({t}) can0 18FEF100#FF0032FFFFFFFFFF t",
    b"({t}) can0 18FEF100#FF0032FFFFFFFFFF X",
    b"({t}) can0 18FEF100#FF0032FFFFFFFFFF_E",
    b"({t}) can0 18FEF100#0011_9",
    b"({t}) can0 18FEF100#FF.00.32.FF.FF.FF.FF.FF",
    b"({t}) can0 18FEF100#.",
    # identifiers
    b"({t}) can0 1234#00", b"({t}) can0 12#00", b"({t}) can0 123456789#00",
    b"({t}) can0 800#00", b"({t}) can0 FFF#00", b"({t}) can0 G12#00", b"({t}) can0 1_2#00",
    b"({t}) can0 -12#00", b"({t}) can0 +1F#00", b"({t}) can0 0x1#00", b"({t}) can0 #00",
    b"({t}) can0 -1234567#00", b"({t}) can0 +1234567#00", b"({t}) can0 0x123456#00",
    b"({t}) can0 1_234567#00", b"({t}) can0 4FFFFFFF#00",
    b"({t}) can0 12g#00", b"({t}) can0 18fef10g#00", b"({t}) can0 12:#00", b"({t}) can0 12@#00",
    # data
    b"({t}) can0 123#001", b"({t}) can0 123#0G", b"({t}) can0 123#" + b"00" * 9,
    b"({t}) can0 123#00#00", b"({t}) can0 12300", b"({t}) can0 123#", b"({t}) can0 123#\xff0",
    b"({t}) can0 123#0g", b"({t}) can0 123#g0", b"({t}) can0 123#0:", b"({t}) can0 123#@0",
    b"({t}) can0 123#/0", b"({t}) can0 123#`0", b"({t}) can0 123#0\x00",
    # fields
    b"({t}) can0", b"({t})", b"({t}) can0 123#00 T extra", b"junk ({t}) can0 123#00",
    b"{t} can0 123#00", b"({t} can0 123#00", b"{t}) can0 123#00",
    b"\xff\xfe not a line", b"({t})\x00 can0 123#00", b"({t}) can0\x00 123#00",
    b"({t})\x1ccan0 123#00", b"({t}) can0\x0e123#00", b"({t})\xa0can0 123#00",
    b"({t})\x85can0 123#00", b"({t})\x08can0 123#00", b"({t})\x1fcan0 123#00",
    # time stamps the kernel leaves to Python, valid or not
    b"(1700000000.123456789012) can0 123#00", b"(1700000000.1234567890) can0 123#00",
    b"(1700000000.123456789) can0 123#00", b"(12345678901234567890.5) can0 123#00",
    b"(9007199254740992) can0 123#00", b"(9007199254740991) can0 123#00",
    b"(-1.5) can0 123#00", b"(+1.5) can0 123#00", b"(-0.0) can0 123#00",
    b"(1e3) can0 123#00", b"(1.5E-3) can0 123#00", b"(inf) can0 123#00",
    b"(-inf) can0 123#00", b"(nan) can0 123#00", b"(1_0.5) can0 123#00",
    b"() can0 123#00", b"(.) can0 123#00", b"(5.) can0 123#00", b"(.5) can0 123#00",
    b"(0x10) can0 123#00", b"((1.5)) can0 123#00", b"(1.5.6) can0 123#00",
    b"(\xd9\xa1.\xd9\xa5) can0 123#00", b"(0000000000000000000001.5) can0 123#00",
    b"(0.000000001) can0 123#00", b"(0.0000000001) can0 123#00",
]

BLANK = [b"", b" ", b"\t", b"\r", b" \r", b"\x0b\x0c"]
SEPARATORS = [b" "] * 20 + [b"  ", b"\t", b" \t ", b"\x0b", b"\x0c"]


def _hex(rng: random.Random, data: bytes) -> bytes:
    text = data.hex().upper() if rng.random() < 0.8 else data.hex()
    if rng.random() < 0.05:
        text = "".join(c.lower() if rng.random() < 0.5 else c for c in text.upper())
    return text.encode()


def _stamp(rng: random.Random) -> bytes:
    r = rng.random()
    if r < 0.6:
        return f"{1700000000 + rng.random() * 1e5:.6f}".encode()
    if r < 0.8:
        k = rng.randint(0, 12)
        whole = rng.choice([0, 5, 1700000000, rng.randrange(10 ** rng.randint(1, 16))])
        frac = "".join(rng.choice("0123456789") for _ in range(k))
        return f"{whole}.{frac}".encode() if k or rng.random() < 0.5 else f"{whole}".encode()
    if r < 0.9:
        return f"{rng.randrange(10 ** 6):0{rng.randint(1, 12)}d}.{rng.randrange(10 ** 6):06d}" \
            .encode()
    return rng.choice([b"1700000000.123456789012", b"5.", b".5", b"0.0", b"00.000",
                       b"9007199254.740991", b"9007199254.740992", b"123.456789"])


def _ordinary(rng: random.Random) -> bytes:
    if rng.random() < 0.8:
        ident = f"{rng.randrange(1 << 29):08X}"
    else:
        ident = f"{rng.randrange(1 << 11):03X}"
    if rng.random() < 0.1:
        ident = ident.lower()
    data = rng.randbytes(rng.choice([8] * 8 + list(range(9))))
    sep = rng.choice(SEPARATORS)
    lead = rng.choice([b""] * 20 + [b" ", b"\t"])
    trail = rng.choice([b""] * 20 + [b" ", b"\t", b" \x0c"])
    return (lead + b"(" + _stamp(rng) + b")" + sep + rng.choice(CHANNELS) + sep
            + ident.encode() + b"#" + _hex(rng, data) + trail)


def random_log(seed: int, lines: int, *, special: float = 0.15, blank: float = 0.03,
               crlf: float = 0.1) -> bytes:
    """A ``candump -L`` log of ``lines`` lines, a share of them special or blank."""
    rng = random.Random(seed)
    out = []
    for _ in range(lines):
        r = rng.random()
        if r < blank:
            line = rng.choice(BLANK)
        elif r < blank + special:
            line = rng.choice(SPECIAL).replace(b"{t}", _stamp(rng))
        else:
            line = _ordinary(rng)
        out.append(line + (b"\r\n" if rng.random() < crlf else b"\n"))
    text = b"".join(out)
    return text[:-1] if rng.random() < 0.5 else text  # with or without a last line end


def clean_log(lines: int, seed: int = 3) -> bytes:
    """Only ordinary 29-bit frames of 8 bytes on can0, as a J1939 logger writes them."""
    rng = np.random.default_rng(seed)
    t = 1700000000.0 + np.cumsum(rng.uniform(0, 2e-3, lines))
    ids = rng.choice([0x18FEF100, 0x0CF00400, 0x08FE6E0B, 0x18FEBF0B], lines)
    data = rng.integers(0, 256, (lines, 8), dtype=np.uint8).tobytes().hex().upper()
    return "".join(f"({ts:.6f}) can0 {ident:08X}#{data[16 * k:16 * k + 16]}\n"
                   for k, (ts, ident) in enumerate(zip(t.tolist(), ids.tolist()))).encode()


# ---------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------

def _state(r: LogReader) -> tuple:
    return (r.lines, r.frames, r.malformed, list(r.messages), list(r.channels),
            r.stopped_early, r.bytes_read)


def read_both(path: Path, fmt: str | None = "candump", **kw) -> tuple[dict, dict]:
    """Read ``path`` as tuples and as batches: frames, error, final state, progress calls."""
    runs = {}
    for how in ("tuples", "batches"):
        seen: list[tuple] = []
        reader = open_log(path, fmt, max_messages=10 ** 6,
                          progress=lambda r, seen=seen: seen.append(_state(r)), **kw)
        frames: list = []
        error = None
        try:
            if how == "tuples":
                frames.extend(reader)  # keeps the frames before an error
            else:
                for batch in reader.batches():
                    check_batch(batch)
                    frames.extend(batch.frames())
        except LogFormatError as exc:
            error = (str(exc), _state(reader))
        runs[how] = {"frames": frames, "error": error, "state": _state(reader),
                     "progress": seen}
    return runs["tuples"], runs["batches"]


def check_batch(batch: FrameBatch) -> None:
    n = len(batch.t)
    for name, dtype in [("t", np.float64), ("arb", np.uint32), ("length", np.uint8),
                        ("payload", np.uint64), ("ext", np.bool_)]:
        arr = getattr(batch, name)
        assert arr.dtype == dtype and arr.shape == (n,), name
    assert np.all(batch.length <= 8)
    assert np.all(batch.arb <= np.where(batch.ext, 0x1FFFFFFF, 0x7FF))
    index = [i for i, _ in batch.extras]
    assert index == sorted(index) and all(0 <= i <= n for i in index)
    assert len(batch) == n + len(batch.extras)


def assert_same_frames(got: list, want: list) -> None:
    assert len(got) == len(want)
    assert [f[0].hex() for f in got] == [f[0].hex() for f in want]
    assert all(a[0] == b[0] or (math.isnan(a[0]) and math.isnan(b[0]))
               for a, b in zip(got, want))
    assert [f[1:] for f in got] == [f[1:] for f in want]
    assert [tuple(map(type, f)) for f in got] == [tuple(map(type, f)) for f in want]


def assert_same(tuples: dict, batches: dict) -> None:
    assert_same_frames(batches["frames"], tuples["frames"])
    assert batches["error"] == tuples["error"]
    assert batches["state"] == tuples["state"]
    assert batches["progress"] == tuples["progress"]


@pytest.fixture
def chunk_bytes(monkeypatch):
    def set_size(size: int) -> None:
        monkeypatch.setattr(LogReader, "chunk_bytes", size)
    return set_size


# ---------------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------------

FIXTURE_FILES = sorted(p.name for p in FIX.iterdir() if p.is_file() and p.suffix != ".py")


@pytest.mark.parametrize("name", FIXTURE_FILES)
def test_fixtures_read_as_candump(name):
    # every fixture forced to candump (most give only malformed lines), and the candump -L
    # ones as detected
    assert_same(*read_both(FIX / name))
    try:
        fmt = detect_format(FIX / name)[0]
    except LogFormatError:
        fmt = None
    if fmt == "candump":
        tuples, batches = read_both(FIX / name, None)
        assert_same(tuples, batches)
        assert batches["frames"]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("size", [1 << 20, 4093, 257, 61, 7])
def test_generated_logs_across_chunk_boundaries(tmp_path, chunk_bytes, seed, size):
    chunk_bytes(size)
    path = tmp_path / "mix.log"
    path.write_bytes(random_log(seed, 3000 if size >= 61 else 600))
    tuples, batches = read_both(path)
    assert_same(tuples, batches)
    assert tuples["state"][2] > 0 and len(tuples["frames"]) > 1000 * (size >= 61)


def test_large_generated_log_over_many_megabyte_chunks(tmp_path):
    path = tmp_path / "big.log"
    path.write_bytes(random_log(11, 120_000, special=0.05))
    assert path.stat().st_size > 4 * LogReader.chunk_bytes
    tuples, batches = read_both(path)
    assert_same(tuples, batches)
    assert len(tuples["progress"]) > 4


def test_many_interfaces_and_changes(tmp_path, chunk_bytes):
    # more names than the kernel's table, alternating every line, and names first seen in
    # later chunks: the channel list depends on the chunk in which each name appears
    chunk_bytes(5000)
    rng = random.Random(5)
    names = [b"can%d" % k for k in range(80)]
    lines = [b"(%d.%06d) %s 123#00\n" % (k, k, names[min(k // 40, 79)] if k % 2 else
                                          rng.choice(names[:40])) for k in range(4000)]
    path = tmp_path / "chans.log"
    path.write_bytes(b"".join(lines))
    tuples, batches = read_both(path)
    assert_same(tuples, batches)
    assert len(tuples["state"][4]) == 80


def test_channel_peek_from_a_malformed_first_line(tmp_path, chunk_bytes):
    # the first chunk's first frame-like line names the first channel even when it is bad
    chunk_bytes(300)
    path = tmp_path / "peek.log"
    body = b"".join(b"(%d.5) can%d 18FEF100#0011\n" % (k, k % 3) for k in range(60))
    path.write_bytes(b"(x) vcan9 18FEF100#00\n" + body)
    tuples, batches = read_both(path)
    assert_same(tuples, batches)
    assert tuples["state"][4][0] == "vcan9"


@pytest.mark.parametrize("content", [
    b"", b"\n", b"\n\n \r\n", b"(1.5) can0 123#00", b"(1.5) can0 123#00\n",
    b"(1.5) can0 123#00\r\n(2.5) can1 123#R", b"no newline at all, no frame",
    b"(1.5) can0 123#00\n" * 3 + b"(2.5) can1 12345678#11",
])
def test_small_files_and_last_lines(tmp_path, content):
    path = tmp_path / "small.log"
    path.write_bytes(content)
    assert_same(*read_both(path))


@pytest.mark.parametrize("seed", range(3))
def test_gzip_logs(tmp_path, chunk_bytes, seed):
    chunk_bytes(4096)
    path = tmp_path / "mix.log.gz"
    path.write_bytes(gzip.compress(random_log(seed, 4000)))
    tuples, batches = read_both(path, None)
    assert_same(tuples, batches)
    assert not tuples["state"][5]


@pytest.mark.parametrize("cut", [0.1, 0.5, 0.97])
def test_truncated_gzip_stops_early_alike(tmp_path, cut):
    data = gzip.compress(random_log(8, 60_000, special=0.02))
    path = tmp_path / "cut.log.gz"
    path.write_bytes(data[:int(len(data) * cut)])
    tuples, batches = read_both(path)
    assert_same(tuples, batches)
    assert batches["state"][5] and 0 < len(batches["frames"])
    assert "read error" in batches["state"][3][-1]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("size", [1 << 20, 997])
def test_strict_raises_the_same_error_at_the_same_line(tmp_path, chunk_bytes, seed, size):
    chunk_bytes(size)
    path = tmp_path / "strict.log"
    path.write_bytes(random_log(seed, 3000, special=0.002 * (seed + 1)))
    tuples, batches = read_both(path, strict=True)
    assert_same(tuples, batches)
    assert tuples["error"] is not None


def test_strict_on_the_malformed_fixture():
    tuples, batches = read_both(FIX / "malformed.log", None, strict=True)
    assert_same(tuples, batches)
    assert batches["error"][0].startswith(f"{FIX / 'malformed.log'}:")


def test_ordinary_frames_stay_in_the_arrays(tmp_path):
    path = tmp_path / "clean.log"
    path.write_bytes(clean_log(5000))
    batches = list(open_log(path).batches())
    assert sum(len(b.extras) for b in batches) == 0
    assert sum(len(b.t) for b in batches) == 5000
    frames = [f for b in batches for f in b.frames()]
    assert frames == list(open_log(path))


def test_arrays_hold_the_frame_fields(tmp_path):
    path = tmp_path / "few.log"
    path.write_bytes(b"(1700000000.123456) can0 18FEF100#0102030405060708\n"
                     b"(1.5) can0 7ff#\n"
                     b"(2.25) can0 123#R\n"
                     b"(3) can1 00000001#aBcD\n")
    (batch,) = open_log(path).batches()
    assert batch.t.tolist() == [1700000000.123456, 1.5, 3.0]
    assert batch.arb.tolist() == [0x18FEF100, 0x7FF, 1]
    assert batch.length.tolist() == [8, 0, 2]
    assert batch.payload.tolist() == [0x0807060504030201, 0, 0xCDAB]
    assert batch.ext.tolist() == [True, False, True]
    assert batch.extras == [(2, (2.25, 0x123, b"", False, True, False, False))]


def test_time_stamps_converted_by_the_kernel_equal_float(tmp_path):
    # exactly what the kernel takes: N < 2**53 and at most 9 fraction digits
    rng = random.Random(9)
    stamps = []
    for _ in range(20000):
        k = rng.randint(0, 9)
        mant = rng.randrange(1 << rng.randint(1, 53))
        text = f"{mant:0{k + 1}d}"
        stamps.append(f"{text[:-k]}.{text[-k:]}" if k else text)
    path = tmp_path / "stamps.log"
    path.write_text("".join(f"({s}) can0 123#00\n" for s in stamps))
    (batch,) = open_log(path).batches()
    assert batch.extras == []
    want = [float(s) for s in stamps]
    assert [x.hex() for x in batch.t.tolist()] == [x.hex() for x in want]


def test_batches_for_every_format_and_only_once():
    # every reader yields batches now (replay has one read loop): the same frames as iterating
    assert [f for b in open_log(FIX / "basic.asc").batches() for f in b.frames()] == \
        list(open_log(FIX / "basic.asc"))
    reader = open_log(FIX / "basic.log")
    list(reader.batches())
    with pytest.raises(RuntimeError, match="only once"):
        list(reader.batches())
    with pytest.raises(RuntimeError, match="only once"):
        list(reader)


@pytest.mark.parametrize("seed", range(4))
def test_kernel_takes_only_lines_the_line_parser_reads_alike(seed):
    # the one parser: every line the compiled kernel takes, parse_line reads as the same plain
    # frame (time stamp bit for bit); every other non-blank line the kernel hands over
    from tirevs.logs.candump import parse_line
    from tirevs.logs.candump.kernel import parse_chunk

    data = random_log(seed, 3000)
    data += b"" if data.endswith(b"\n") else b"\n"
    t, arb, length, payload, ext, slow, _, n, n_slow, _, lines = parse_chunk(
        np.frombuffer(data, np.uint8))
    taken = FrameBatch(t[:n], arb[:n], length[:n], payload[:n], ext[:n], []).frames()
    handed_over = {row[0] for row in slow[:n_slow].tolist()}
    text = data.split(b"\n")[:-1]
    assert lines == len(text)
    for i, line in enumerate(text):
        if i in handed_over or not line.split():
            assert (i in handed_over) == bool(line.split())
            continue
        got = parse_line(line.split())
        assert not isinstance(got, str) and got[1], line
        frame = next(taken)
        assert frame[0].hex() == got[0][0].hex() and frame[1:] == got[0][1:], line
    assert next(taken, None) is None
