"""Log readers: every format gives the same frames; malformed lines; strict mode; detection.

The fixtures are written by tests/fixtures/make_fixtures.py (candump formats by the script,
the others by python-can's writers); ``basic.json`` and ``special.json`` list their frames.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import can
import pytest

from tirevs.errors import LogFormatError, TirevsError
from tirevs.logs import FORMATS, detect_format, open_log, read_frames
from tirevs.logs.candump import format_candump_line

FIX = Path(__file__).resolve().parent / "fixtures"
pytestmark = pytest.mark.timeout(60)


def expected(name: str) -> list[dict]:
    return json.loads((FIX / name).read_text())


BASIC = expected("basic.json")

#: file, detected format, time-stamp precision [s], time stamps relative to the first frame
BASIC_FILES = [
    ("basic.log", "candump", 1e-6, False),
    ("basic.log.gz", "candump", 1e-6, False),
    ("basic-ta.txt", "candump-screen", 1e-6, False),
    ("basic-tz.txt", "candump-screen", 1e-6, True),
    ("basic-td.txt", "candump-screen", 1e-6, True),
    ("basic-tA.txt", "candump-screen", 1e-6, False),
    ("basic.asc", "asc", 1e-6, True),
    ("basic.asc.gz", "asc", 1e-6, True),
    ("basic.blf", "blf", 1e-6, False),
    ("basic.trc", "trc", 1e-6, False),
    ("basic.csv", "csv", 1e-6, False),
]


def check_frames(frames, exp, tol, relative, *, error_ids=True):
    assert len(frames) == len(exp)
    t0 = frames[0][0] - exp[0]["t"] if relative else 0.0
    for k, (got, want) in enumerate(zip(frames, exp)):
        t, arb, data, ext, rtr, err, fd = got
        assert isinstance(data, bytes)
        assert (ext, rtr, err, fd) == (want["ext"], want["remote"], want["error"],
                                       want["fd"]), k
        if not want["error"] or error_ids:
            assert arb == want["id"], k
            assert data.hex().upper() == want["data"], k
        assert abs(t - t0 - want["t"]) <= tol, (k, t, want["t"])


@pytest.mark.parametrize("name, fmt, tol, relative", BASIC_FILES)
def test_every_format_reads_the_same_frames(name, fmt, tol, relative):
    reader = open_log(FIX / name)
    assert reader.format == fmt
    assert reader.compressed == name.endswith(".gz")
    frames = list(reader)
    check_frames(frames, BASIC, tol, relative)
    assert reader.malformed == 0 and reader.messages == []
    assert reader.frames == len(BASIC)
    assert reader.bytes_read == reader.size_bytes == (FIX / name).stat().st_size
    assert reader.has_timestamps
    if fmt.startswith("candump"):
        assert reader.channels == ["can0"]


def test_not_available_bytes_are_kept():
    hrw = [f for f in read_frames(FIX / "basic.log") if f[1] == 0x08FE6E0B]
    assert any(f[2][4:6] == b"\xff\xff" for f in hrw)


def test_screen_without_time_stamps():
    reader = open_log(FIX / "basic-notime.txt")
    frames = list(reader)
    assert not reader.has_timestamps
    assert [f[1] for f in frames] == [f["id"] for f in BASIC]
    assert [f[2].hex().upper() for f in frames] == [f["data"] for f in BASIC]
    assert {f[0] for f in frames} == {0.0}


def test_same_as_python_can_reader():
    ours = list(read_frames(FIX / "basic.log"))
    theirs = [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_extended_id,
               m.is_remote_frame, m.is_error_frame, m.is_fd)
              for m in can.LogReader(str(FIX / "basic.log"))]
    assert ours == theirs


@pytest.mark.parametrize("name, relative, error_ids", [
    ("special.log", False, True),
    ("special-ta.txt", False, True),
    ("special.asc", True, False),   # ASC keeps neither the error class nor the error data
    ("special.blf", False, True),
])
def test_fd_error_and_remote_frames(name, relative, error_ids):
    exp = expected("special.json")
    frames = list(read_frames(FIX / name))
    if name == "special.log":
        # two more lines: the raw DLC suffix "_E" and '.' separators of newer can-utils
        extra = frames[len(exp):]
        frames = frames[:len(exp)]
        assert [(f[1], f[2]) for f in extra] == [(0x18FEF100, bytes.fromhex(exp[-1]["data"]))] * 2
    check_frames(frames, exp, 1e-6, relative, error_ids=error_ids)
    fd = frames[0]
    assert fd[6] and len(fd[2]) == 12 and frames[1][6] and len(frames[1][2]) == 64


def test_candump_writer_round_trip(tmp_path):
    exp = expected("special.json") + BASIC
    path = tmp_path / "round.log"
    path.write_text("".join(format_candump_line(
        f["t"], f["id"], bytes.fromhex(f["data"]), f["ext"], f["remote"], f["error"], f["fd"],
        "vcan3", f["fd_flags"]) for f in exp))
    reader = open_log(path)
    check_frames(list(reader), exp, 1e-6, False)
    assert reader.channels == ["vcan3"]
    # python-can reads what we write (its reader treats only bus errors as error frames)
    assert len(list(can.LogReader(str(path)))) == len(exp)


def test_malformed_lines_are_counted_and_the_rest_read():
    info = json.loads((FIX / "malformed.json").read_text())
    reader = open_log(FIX / "malformed.log", max_messages=10)
    frames = list(reader)
    check_frames(frames, BASIC[:info["good"]], 1e-6, False)
    assert reader.malformed == len(info["bad_lines"])
    lines = [int(m.split(":")[1]) for m in reader.messages]
    assert lines == info["bad_lines"]
    assert all(m.startswith(f"{FIX / 'malformed.log'}:") for m in reader.messages)
    # by default only the first five are kept as messages
    reader = open_log(FIX / "malformed.log")
    list(reader)
    assert reader.malformed == len(info["bad_lines"]) and len(reader.messages) == 5


def test_strict_raises_one_line_naming_file_and_line():
    info = json.loads((FIX / "malformed.json").read_text())
    with pytest.raises(LogFormatError) as exc:
        list(open_log(FIX / "malformed.log", strict=True))
    text = str(exc.value)
    assert "\n" not in text
    assert text.startswith(f"{FIX / 'malformed.log'}:{info['bad_lines'][0]}: ")
    assert isinstance(exc.value, TirevsError)


def test_unknown_format_is_a_clear_error(tmp_path):
    with pytest.raises(LogFormatError, match=r"unknown\.log: unknown log format"):
        open_log(FIX / "unknown.log")
    with pytest.raises(LogFormatError, match="unknown log format 'pcap'"):
        open_log(FIX / "basic.log", "pcap")
    with pytest.raises(LogFormatError, match="cannot read"):
        open_log(tmp_path / "missing.log")


def test_forced_format_and_detection():
    assert detect_format(FIX / "basic-td.txt") == ("candump-screen", False)
    assert detect_format(FIX / "basic.asc.gz") == ("asc", True)
    frames = list(read_frames(FIX / "basic-td.txt", "candump-screen-delta"))
    check_frames(frames, BASIC, 1e-6, True)
    # forcing the wrong format: every line is malformed, none is a frame
    reader = open_log(FIX / "basic-ta.txt", "candump")
    assert list(reader) == [] and reader.malformed == len(BASIC)
    assert set(FORMATS) >= {"candump", "candump-screen", "asc", "blf", "trc", "csv", "mf4"}


def test_delta_time_stamps_of_one_periodic_message(tmp_path):
    # constant deltas never decrease, yet they are deltas: mostly repeated values
    path = tmp_path / "periodic.txt"
    path.write_text("".join(f" (000.{0 if k == 0 else 20000:06d})  can0  18FEF100   [3]  01 02 03\n"
                            for k in range(60)))
    frames = list(read_frames(path))
    assert frames[-1][0] == pytest.approx(59 * 0.02)


def test_truncated_gzip_keeps_what_was_read(tmp_path):
    data = gzip.compress((FIX / "basic.log").read_bytes() * 50)
    path = tmp_path / "cut.log.gz"
    path.write_bytes(data[: len(data) // 2])
    reader = open_log(path)
    frames = list(reader)
    assert 0 < len(frames) < 50 * len(BASIC)
    assert reader.stopped_early and reader.malformed == 1
    assert "read error" in reader.messages[0]


def test_progress_callback_and_empty_file(tmp_path):
    seen = []
    reader = open_log(FIX / "basic.log.gz", progress=lambda r: seen.append(r.bytes_read))
    list(reader)
    assert seen and seen[-1] == reader.size_bytes
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert list(read_frames(empty)) == []


def test_mf4_without_asammdf_says_so(tmp_path):
    from can.io import mf4

    if mf4.asammdf is not None:
        pytest.skip("asammdf is installed")
    path = tmp_path / "x.mf4"
    path.write_bytes(b"MDF     4.10    ")
    with pytest.raises(LogFormatError, match="asammdf"):
        open_log(path)
