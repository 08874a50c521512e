"""Replay: estimates CSV and output log of a simulated steady drive, determinism, parallel
replay, background independence, missing inputs, playback onto a virtual bus."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import gzip
import io
import itertools
import math
import random
import threading
from pathlib import Path

import can
import cantools
import pytest

from tirevs.config import load_service_config
from tirevs.engine.report import NAMES
from tirevs.errors import LogFormatError, TirevsError
from tirevs.logs import read_frames
from tirevs.replay import (
    CSV_COLUMNS,
    exit_code,
    main_replay,
    output_paths,
    parse_loop,
    play,
    replay,
)

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "tests" / "fixtures"
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
STEADY = FIX / "steady.log.gz"
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def config():
    return load_service_config(CONFIG)


@pytest.fixture(scope="module")
def steady(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("steady")
    [summary] = replay(config, [STEADY], out_dir=out, jobs=1)
    return summary


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def truth_at(t):
    rows = read_csv(FIX / "steady-truth.csv")
    rows = [r for r in rows if r["tire_location"] == "16"]
    ts = [float(r["timestamp"]) for r in rows]
    k = min(range(len(ts)), key=lambda i: abs(ts[i] - t))
    return rows[k]


def test_steady_drive_estimates(steady):
    rows = read_csv(steady.csv_path)
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    assert {r["tire_location"] for r in rows} == {"16", "17"}
    valid = [r for r in rows if r["valid"] == "1"]
    assert len(valid) > 0.95 * len(rows)
    t0 = float(rows[0]["timestamp"])
    # pressure and radius, which the wheel speed carries, are available in every valid row
    assert all(r["pressure_available"] == r["radius_available"] == "1" for r in valid)
    ranges = {"pressure_kpa": (800.0, 850.0), "temperature_degc": (15.0, 40.0),
              "radius_m": (0.48, 0.50), "crr": (0.004, 0.008)}
    for r in valid:
        # the paper's 8.2 bar tire, warming slowly: 8.2-8.4 bar, with the estimator's
        # start-up transient of a few kPa; a quantity not available has an empty column
        for (key, (lo, hi)), q in zip(ranges.items(), NAMES, strict=True):
            if r[f"{q}_available"] == "1":
                assert lo < float(r[key]) < hi
            else:
                assert r[key] == "" and r[f"{q}_reason"] != "ok"
        assert (r["warning"], r["warning_code"], r["reason"]) == ("no warning", "2", "ok")
    late = [r for r in valid if float(r["timestamp"]) - t0 > 5.0]
    err = [float(r["pressure_kpa"]) - float(truth_at(float(r["timestamp"]))["pressure_kpa"])
           for r in late]
    # 1 % of 820 kPa: the radius sensitivity a_R = 0.3 turns it into 0.3 % of radius, ten
    # times the 0.5 % wheel-speed noise averaged over the seconds the filter looks back
    assert abs(sum(err) / len(err)) < 8.2
    # not valid rows have empty estimates (NaN for pandas) and warning 7
    for r in rows:
        if r["valid"] == "0":
            assert r["pressure_kpa"] == "" and r["warning_code"] == "7"
            assert r["warning"] == "not available"
    # one row per wheel per estimate period (10 Hz)
    stamps = sorted({float(r["timestamp"]) for r in rows})
    assert len(stamps) == steady.estimates_written // 2
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert max(gaps) < 0.125 and min(gaps) >= 0.0999


def test_steady_drive_summary(steady):
    s = steady
    assert s.has_inputs and not s.warnings
    assert s.frames == s.decoded == 1971 and s.ignored == 0 and s.malformed == 0
    assert s.span_s == pytest.approx(15.0, abs=0.01)
    by_name = {p.name: p for p in s.inputs}
    assert by_name["HRW"].used and by_name["HRW"].frames == 751
    assert by_name["HRW"].longest_gap_s == pytest.approx(0.02, abs=1e-3)
    assert by_name["VDS"].frames == 16 and not by_name["VDS"].used
    assert all(p.stale_s == 0.0 for p in s.inputs)
    assert s.frames_sent["estimate"] == s.estimates_written
    # TIRE1/TIRE2 per wheel at least every 10 s over the 15 s (and on validity changes)
    assert s.frames_sent["tire1"] == s.frames_sent["tire2"] >= 4
    text = s.format_summary()
    assert "1971 frames" in text and "input HRW: 751 frames" in text
    assert "steady.estimates.csv" in text


def test_output_log_decodes_with_the_outputs_dbc(steady):
    db = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"),
                                     frame_id_mask=0x03FFFF00)
    rows = read_csv(steady.csv_path)
    lines = Path(steady.log_path).read_text().splitlines()
    assert all(ln.startswith("(") and " can0 " in ln and "#" in ln for ln in lines)
    frames = list(read_frames(steady.log_path))
    assert len(frames) == sum(steady.frames_sent.values())
    est = []
    names = set()
    for t, arb, data, ext, *_ in frames:
        msg = db.get_message_by_frame_id(arb)
        names.add(msg.name)
        if msg.name == "TIREVS_EST":
            est.append((t, msg.decode(data, decode_choices=False)))
    # and the address claim when the engine claims its address (J1939-81)
    assert {"TIREVS_EST", "TIRE1", "TIRE2"} <= names <= {"TIREVS_EST", "TIRE1", "TIRE2",
                                                         "ADDRESS_CLAIMED"}
    assert len(est) == len(rows)
    for (t, d), r in zip(est, rows):
        assert t == pytest.approx(float(r["timestamp"]), abs=1e-6)
        assert d["TireLocation"] == int(r["tire_location"])
        if r["valid"] == "1":
            assert d["EstimatorStatus"] == 0
            assert d["TirePressure"] == pytest.approx(float(r["pressure_kpa"]), abs=0.026)
            assert d["EffectiveRadius"] == pytest.approx(float(r["radius_m"]), abs=6e-5)


def test_replay_twice_gives_identical_outputs(config, steady, tmp_path):
    [again] = replay(config, [STEADY], out_dir=tmp_path, jobs=1)
    assert Path(again.csv_path).read_bytes() == Path(steady.csv_path).read_bytes()
    assert Path(again.log_path).read_bytes() == Path(steady.log_path).read_bytes()


def _strip(s):
    return dataclasses.replace(s, elapsed_s=0.0, csv_path=Path(s.csv_path).name,
                               log_path=Path(s.log_path).name)


def test_parallel_equals_sequential(config, tmp_path):
    logs = [STEADY, FIX / "basic.asc"]
    seq = replay(config, logs, out_dir=tmp_path / "seq", jobs=1)
    par = replay(config, logs, out_dir=tmp_path / "par", jobs=2)
    assert [_strip(s) for s in par] == [_strip(s) for s in seq]
    for a, b in zip(seq, par):
        assert Path(a.csv_path).read_bytes() == Path(b.csv_path).read_bytes()
        assert Path(a.log_path).read_bytes() == Path(b.log_path).read_bytes()
    assert [Path(s.log).name for s in par] == ["steady.log.gz", "basic.asc"]


def _mixed_log(tmp_path):
    """The steady drive with two seconds of background traffic repeated over it."""
    drive = gzip.decompress(STEADY.read_bytes()).decode().splitlines(keepends=True)
    back = (FIX / "noinputs.log").read_text().splitlines(keepends=True)
    lines = []
    for k in range(8):
        for ln in back:
            t, rest = ln.split(" ", 1)
            lines.append(f"({float(t[1:-1]) + 2.0 * k:.6f}) {rest}")
    merged = sorted(drive + lines, key=lambda ln: float(ln.split(" ", 1)[0][1:-1]))
    path = tmp_path / "mixed.log"
    path.write_text("".join(merged))
    return path, len(lines)


def test_background_traffic_changes_nothing(config, steady, tmp_path):
    path, n_back = _mixed_log(tmp_path)
    [s] = replay(config, [path], out_dir=tmp_path, jobs=1)
    assert s.ignored == n_back and s.frames == steady.frames + n_back
    assert Path(s.csv_path).read_bytes() == Path(steady.csv_path).read_bytes()
    assert Path(s.log_path).read_bytes() == Path(steady.log_path).read_bytes()


def test_merge_inputs_interleaves_in_time_order(config, steady, tmp_path):
    [s] = replay(config, [STEADY], out_dir=tmp_path, merge_inputs=True, jobs=1)
    frames = list(read_frames(s.log_path))
    assert len(frames) == s.frames + sum(s.frames_sent.values())
    times = [f[0] for f in frames]
    assert times == sorted(times)
    inputs = [f for f in frames if (f[1] >> 8) & 0xFF != 0x42 and f[1] & 0xFF != 0x33]
    assert inputs == list(read_frames(STEADY))


def test_missing_inputs_show_as_stale(config, tmp_path):
    """All inputs silent from 5 s to 8 s: the daemon keeps polling and sends estimates
    marked not available; the summary names the gap."""
    drive = gzip.decompress(STEADY.read_bytes()).decode().splitlines(keepends=True)
    t0 = float(drive[0].split(" ")[0][1:-1])
    kept = [ln for ln in drive if not 5.0 <= float(ln.split(" ")[0][1:-1]) - t0 < 8.0]
    path = tmp_path / "gap.log"
    path.write_text("".join(kept))
    [s] = replay(config, [path], out_dir=tmp_path, jobs=1)
    hrw = next(p for p in s.inputs if p.name == "HRW")
    assert hrw.longest_gap_s == pytest.approx(3.02, abs=0.01)
    assert hrw.longest_gap_at_s == pytest.approx(4.98, abs=0.01)
    assert hrw.stale_s == pytest.approx(3.02 - hrw.stale_limit_s, abs=0.01)
    rows = read_csv(s.csv_path)
    during = [r for r in rows if 5.5 < float(r["timestamp"]) - t0 < 7.9]
    assert len(during) >= 2 * 20  # still 10 Hz per wheel
    assert all(r["valid"] == "0" and r["reason"] == "wheel speed stale" for r in during)
    after = [r for r in rows if float(r["timestamp"]) - t0 > 8.5]
    assert after and all(r["valid"] == "1" for r in after)
    # merged with background traffic through the gap: still in time order, same estimates
    back = [f"({t0 + 5.0 + 0.013 * k:.6f}) can0 0C000003#FCFFFFFFFFFFFFFF\n" for k in range(200)]
    mixed = tmp_path / "gap-mixed.log"
    mixed.write_text("".join(sorted(kept + back, key=lambda ln: float(ln.split(" ")[0][1:-1]))))
    [m] = replay(config, [mixed], out_dir=tmp_path / "m", merge_inputs=True, jobs=1)
    assert Path(m.csv_path).read_bytes() == Path(s.csv_path).read_bytes()
    times = [f[0] for f in read_frames(m.log_path)]
    assert times == sorted(times) and len(times) == m.frames + sum(m.frames_sent.values())


def test_log_without_inputs_says_so(config, tmp_path):
    [s] = replay(config, [FIX / "noinputs.log"], out_dir=tmp_path, jobs=1)
    assert not s.has_inputs and s.estimates_written == 0 and s.ignored == s.frames == 242
    assert any("none of the configured inputs (" in w for w in s.warnings)
    assert "warning: " in s.format_summary()
    assert exit_code([s]) == 1
    out, err = io.StringIO(), io.StringIO()
    args = _args(logs=[str(FIX / "noinputs.log")], out=str(tmp_path / "cli"))
    assert main_replay(args, stdout=out, stderr=err) == 1
    # the warning once, on stderr; the summary (stdout) says what was written: no estimate
    assert err.getvalue().count("none of the configured inputs") == 1
    assert "none of the configured inputs" not in out.getvalue()
    assert "noinputs.log" in out.getvalue() and "0 estimate rows" in out.getvalue()
    assert read_csv(tmp_path / "cli" / "noinputs.estimates.csv") == []


@pytest.mark.parametrize("name", ["empty.log", "empty.log.gz"])
def test_an_empty_log_is_an_error_and_nothing_is_written(tmp_path, capsys, name):
    from tirevs.cli import main

    log = tmp_path / name
    log.write_bytes(gzip.compress(b"") if name.endswith(".gz") else b"")
    good = tmp_path / "steady.log.gz"
    good.write_bytes(STEADY.read_bytes())
    out = tmp_path / "out"
    # checked before any log is replayed: not even the good one's outputs appear
    assert main(["replay", str(good), str(log), "-o", str(out)]) == 1
    cap = capsys.readouterr()
    assert cap.err == f"tirevs: error: {log}: empty log, nothing to replay (no output " \
        "written)\n"
    assert cap.out == "" and not out.exists()


def test_realtime_without_a_bus_is_refused(capsys):
    from tirevs.cli import main

    assert main(["replay", "--realtime", str(FIX / "special.log"), "-g", "1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tirevs: error: replay --realtime needs the bus to play onto: -i ")
    assert err.count("\n") == 1


def _args(**kw):
    base = {"config": str(CONFIG), "logs": [str(STEADY)], "out": "out", "format": None,
            "strict": False, "merge_inputs": False, "jobs": 1, "plot": None, "truth": None,
            "realtime": False, "interface": None, "channel": None, "gap": None, "loop": "1",
            "skip": None}
    base.update(kw)
    return argparse.Namespace(**base)


def test_main_replay_and_malformed_log(tmp_path):
    out, err = io.StringIO(), io.StringIO()
    args = _args(logs=[str(STEADY), str(FIX / "malformed.log")], out=str(tmp_path))
    assert main_replay(args, stdout=out, stderr=err) == 0
    text = out.getvalue()
    assert "6 malformed lines" in text and "malformed.log:6: " in text
    assert (tmp_path / "steady.estimates.csv").is_file()
    with pytest.raises(LogFormatError, match=r"malformed\.log:6: "):
        main_replay(_args(logs=[str(FIX / "malformed.log")], out=str(tmp_path), strict=True),
                    stdout=out, stderr=err)
    with pytest.raises(LogFormatError, match="unknown log format"):
        main_replay(_args(logs=[str(FIX / "unknown.log")], out=str(tmp_path)), stdout=out,
                    stderr=err)


def test_output_names():
    outs = output_paths(["a/drive.log.gz", "b/drive.asc", "c.trc"], "o")
    assert [c.name for c, _ in outs] == ["drive.estimates.csv", "drive-2.estimates.csv",
                                          "c.estimates.csv"]
    assert outs[0][1].name == "drive.tirevs.log"


def test_plot_with_truth(config, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "steady.png"
    [s] = replay(config, [STEADY], out_dir=tmp_path, plot=png,
                 truth=FIX / "steady-truth.csv", jobs=1)
    assert s.plot_path == str(png) and png.stat().st_size > 10000
    with pytest.raises(TirevsError, match="lacks column"):
        replay(config, [STEADY], out_dir=tmp_path, plot=png, truth=FIX / "basic.csv", jobs=1)


def test_play_onto_a_virtual_bus():
    channel = "tirevs-test-play"
    expected = [f for f in read_frames(FIX / "basic.log")]
    with can.Bus(interface="virtual", channel=channel) as tx, \
            can.Bus(interface="virtual", channel=channel) as rx:
        stats = play([FIX / "basic.log"], tx, loop=2, skip_s=0.05)
        got = []
        while (m := rx.recv(timeout=0.5)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    assert stats.frames_sent == 2 * len(expected) and stats.passes == 2
    assert got == [(f[1], f[2]) for f in expected] * 2


class _FakeEvent(threading.Event):
    """An event whose waits only advance a fake clock; it sets itself after ``stop_after``
    waits."""

    def __init__(self, stop_after=math.inf):
        super().__init__()
        self.now = 0.0
        self.waits = []
        self.stop_after = stop_after

    def wait(self, timeout=None):
        self.waits.append(timeout)
        self.now += timeout
        if len(self.waits) >= self.stop_after:
            self.set()
        return self.is_set()


class _ListBus:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)


def test_play_keeps_the_timing_skips_gaps_and_stops_on_the_event():
    frames = list(read_frames(FIX / "basic.log"))
    ev = _FakeEvent(stop_after=10)
    bus = _ListBus()
    stats = play([FIX / "basic.log"], bus, stop_event=ev, clock=lambda: ev.now)
    assert stats.stopped and len(bus.sent) < len(frames)
    # each wait brings the clock to the next frame's log time
    for k, w in enumerate(ev.waits[:5]):
        assert w == pytest.approx(frames[k + 1][0] - frames[k][0], abs=1e-9)
    # -s: the pauses of about 90 ms between the 100 ms groups are skipped
    ev = _FakeEvent()
    stats = play([FIX / "basic.log"], _ListBus(), stop_event=ev, skip_s=0.05,
                 clock=lambda: ev.now)
    assert not stats.stopped and stats.frames_sent == len(frames)
    assert max(ev.waits) < 0.05 and ev.now < 0.1
    # -g: one frame every gap, time stamps ignored
    ev = _FakeEvent()
    stats = play([FIX / "basic.log"], _ListBus(), stop_event=ev, gap_ms=5.0)
    assert ev.waits == [0.005] * (len(frames) - 1)
    stop = threading.Event()
    stop.set()
    assert play([FIX / "basic.log"], _ListBus(), stop_event=stop).frames_sent == 0
    assert parse_loop("i") == math.inf and parse_loop("3") == 3
    with pytest.raises(TirevsError):
        parse_loop("0")


def test_main_replay_realtime_on_a_virtual_bus():
    channel = "tirevs-test-realtime"
    out, err = io.StringIO(), io.StringIO()
    with can.Bus(interface="virtual", channel=channel) as rx:
        args = _args(logs=[str(FIX / "special.log")], realtime=True, interface="virtual",
                     channel=channel, gap=1.0, loop="1")
        assert main_replay(args, stdout=out, stderr=err) == 0
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(m)
    # two error frames cannot be sent; the FD, remote and classical frames are
    assert len(got) == 7 and sum(m.is_fd for m in got) == 2
    assert sum(m.is_remote_frame for m in got) == 2
    assert "sent 7 frames in 1 pass(es)" in out.getvalue()
    assert "2 error frames skipped" in out.getvalue()


def test_lost_address_claim_is_reported(config, tmp_path):
    if not getattr(config.output, "address_claim", False):
        pytest.skip("this engine does not claim its address")
    drive = gzip.decompress(STEADY.read_bytes()).decode().splitlines(keepends=True)
    t0 = float(drive[0].split(" ")[0][1:-1])
    # another node claims 0x33 with the NAME 0, which wins over any other
    claim = f"({t0 + 2.0:.6f}) can0 18EEFF{config.output.source_address:02X}#0000000000000000\n"
    path = tmp_path / "contested.log"
    path.write_text("".join(sorted([*drive, claim], key=lambda ln: float(ln.split(" ")[0][1:-1]))))
    [s] = replay(config, [path], out_dir=tmp_path, jobs=1)
    assert any("took source address 0x33" in w for w in s.warnings)
    rows = read_csv(s.csv_path)
    assert rows and max(float(r["timestamp"]) for r in rows) < t0 + 2.0 + 0.2


def _hostile_log(tmp_path):
    """The steady drive with everything the per-frame path treats specially: a second sender
    of HRW, error, remote and CAN FD frames, short frames, an address request, a stray time
    stamp far ahead and one far back, a clock step back, a 10 s silence, frames slightly
    out of order, out-of-range wheel speeds (a divergence), duplicates."""
    drive = gzip.decompress(STEADY.read_bytes()).decode().splitlines()
    rng = random.Random(7)
    out = []
    for k, ln in enumerate(drive):
        ts, ch, frame = ln.split()
        t = float(ts[1:-1])
        ident, body = frame.split("#")
        pgn = int(ident, 16) >> 8 & 0x3FFFF
        out.append((t, f"{ident}#{body}"))
        if pgn == 0xFE6E and k % 7 == 0:
            out.append((t + 0.002, f"{ident[:6]}4C#{rng.randbytes(8).hex().upper()}"))
        if k % 97 == 0:
            out.append((t + 0.001, "20000080#0000000000000000"))  # an error frame
        if k % 131 == 0:
            out.append((t + 0.001, f"{ident}#R"))
        if k % 151 == 0:
            out.append((t + 0.001, f"{ident}##1{body}{body}"))
        if k % 173 == 0:
            out.append((t + 0.001, f"{ident}#{body[:6]}"))
        if k % 211 == 0 and pgn == 0xFE6E:
            out.append((t, f"{ident}#{body}"))  # a duplicate
        if k == len(drive) // 5:
            out.append((t + 0.001, "18EAFF00#00EE00"))  # a request for address claims
            out.append((t + 1e6, f"{ident}#{body}"))
            out.append((t + 0.003, f"{ident}#{body}"))
            out.append((t - 1e3, f"{ident}#{body}"))
        if len(drive) // 3 < k < len(drive) // 3 + 40 and pgn == 0xFE6E:
            out.append((t + 0.004, f"{ident}#FF00FF00FF00FF00"))  # wheels at 2,550 km/h
    t0, t_end = out[0][0], max(t for t, _ in out)
    third = (t_end - t0) / 3.0
    # the clock steps 30 s back in the second third; in the last the inputs resume 10 s
    # after they stopped (the daemon polls meanwhile)
    cut = [(t - 30.0 if t0 + third < t <= t0 + 2 * third else
            t + 10.0 if t > t0 + 2 * third else t, f) for t, f in out]
    path = tmp_path / "hostile.log"
    path.write_text("".join(f"({t:.6f}) can0 {f}\n" for t, f in cut))
    return path


def test_batches_equal_frame_by_frame_on_a_hostile_log(config, tmp_path, monkeypatch):
    from tirevs.replay import LogReplay
    path = _hostile_log(tmp_path)
    [fast] = replay(config, [path], out_dir=tmp_path / "batches", jobs=1)
    monkeypatch.setattr(LogReplay, "frame_by_frame", True)
    [slow] = replay(config, [path], out_dir=tmp_path / "frames", jobs=1)
    assert _strip(fast) == _strip(slow)
    assert Path(fast.csv_path).read_bytes() == Path(slow.csv_path).read_bytes()
    assert Path(fast.log_path).read_bytes() == Path(slow.log_path).read_bytes()
    # the log exercised what it was made for
    why = fast.rejected_by_reason
    for reason in ("FOREIGN_SOURCE", "TIME_OUTLIER", "DUPLICATE", "SHORT_DLC",
                   "REMOTE_FRAME", "FD_FRAME", "ERROR_FRAME"):
        assert why.get(reason, 0) > 0, (reason, why)
    assert fast.resets > 0 and fast.out_of_order >= 0
    assert fast.frames_sent.get("claim", 0) >= 2  # the first claim, and the answer


def test_the_estimates_join_the_simulators_truth_as_they_are(config, tmp_path):
    """simulate --log --truth, then replay: the two CSVs share the names and the clock, so
    an as-of join on (tire_location, timestamp) pairs them with no arithmetic (here with
    the csv module; pandas.merge_asof(est, truth, on="timestamp", by="tire_location") is
    the same)."""
    import bisect

    from tirevs.sim import TRUTH_COLUMNS, load_scenario, run_simulation

    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-bus.yaml")
    sc = dataclasses.replace(sc, duration_s=12.0)
    log, truth_csv = tmp_path / "drive.log", tmp_path / "truth.csv"
    run_simulation(config, sc, log_path=log, truth_path=truth_csv, background=False)
    [s] = replay(config, [log], out_dir=tmp_path / "out", jobs=1)
    shared = set(CSV_COLUMNS) & set(TRUTH_COLUMNS)
    assert {"timestamp", "tire_location", "pressure_kpa", "temperature_degc", "radius_m",
            "crr", "v_mps", "omega_radps"} <= shared
    truth: dict[str, tuple[list[float], list[dict]]] = {}
    for r in read_csv(truth_csv):
        ts, rows = truth.setdefault(r["tire_location"], ([], []))
        ts.append(float(r["timestamp"]))
        rows.append(r)
    est = [r for r in read_csv(s.csv_path) if r["valid"] == "1"]
    assert {r["tire_location"] for r in est} == set(truth) == {"16", "17"}
    t_first = float(est[0]["timestamp"])
    joined = 0
    for r in est:
        ts, rows = truth[r["tire_location"]]
        t = float(r["timestamp"])
        k = bisect.bisect_right(ts, t) - 1  # the last truth row at or before the estimate
        assert k >= 0
        assert 0.0 <= t - ts[k] < 0.1 + 1e-6  # the truth comes every 100 ms
        tr = rows[k]
        # the measured speed is the truth's within the DBC's resolution and the noise
        assert float(r["v_mps"]) == pytest.approx(float(tr["v_mps"]), rel=0.02)
        if t - t_first > 6.0:  # past the start-up transient: the paper's 1 % pressure
            assert float(r["pressure_kpa"]) == pytest.approx(float(tr["pressure_kpa"]),
                                                             rel=0.01)
            joined += 1
    assert joined > 2 * 50
