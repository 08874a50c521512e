"""tirevs fleet on a LocalCluster of 2 workers: 20 logs of 6 trucks with two configurations
(a truck's own entry, a folder's), one corrupt and one truncated; the Parquet rows of each log
equal the CSV rows of ``tirevs replay``; the bad logs fail alone; a rerun does no work."""

from __future__ import annotations

import csv
import gzip
import math
import os
import random
from pathlib import Path

import pytest

pytest.importorskip("distributed", reason="tirevs fleet needs dask[distributed] "
                    "(pip install -e '.[fleet]')")
pytest.importorskip("pyarrow", reason="tirevs fleet needs pyarrow (pip install -e '.[fleet]')")

import pyarrow.compute as pc

from tirevs.cli import main
from tirevs.config import load_service_config
from tirevs.engine.report import NAMES
from tirevs.errors import ConfigError, TirevsError
from tirevs.fleet import LogTask, load_fleet, run_fleet, run_task
from tirevs.fleet.cluster import connect
from tirevs.fleet.report import fleet_report
from tirevs.fleet.tables import read_table
from tirevs.replay import replay
from tirevs.replay.outputs import CSV_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper-truck-virtual.yaml"
TRACTOR = ROOT / "configs" / "tractor-4x2-socketcan.yaml"
STEADY = ROOT / "tests" / "fixtures" / "steady.log.gz"
DAYS = ("2023-11-14", "2023-11-15", "2023-11-16")
TRUCKS = ("T01", "T02", "T03", "T04", "T05", "T06")


def _drop_log(truck: str, day: str) -> bool:
    """Whether the fixture made this log from the simulated drive with the pressure drop."""
    return (TRUCKS.index(truck) * len(DAYS) + DAYS.index(day)) % 2 == 1
pytestmark = pytest.mark.timeout(180)


def _shifted(lines: list[str], dt_s: float, keep: float) -> str:
    """A candump -L log moved by ``dt_s`` and cut to its first ``keep`` fraction of lines
    (another drive of the same kind: other bytes, other times)."""
    out = []
    for line in lines[: int(len(lines) * keep)]:
        stamp, rest = line.split(") ", 1)
        out.append(f"({float(stamp[1:]) + dt_s:.6f}) {rest}")
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    """20 logs: trucks T01-T04 (paper truck; T04 in depot-b, whose folder entry gives the
    tractor config), T05 (tractor by its own entry), T06; a corrupt and a truncated log."""
    from tirevs.sim import load_scenario, run_simulation

    root = tmp_path_factory.mktemp("fleet")
    sim_log = root / "sim.log"
    # the paper's drive with its 20 % drop made 30 % and early: warnings raised and cleared
    scen = load_scenario(ROOT / "configs" / "scenarios" / "paper.yaml", {
        "duration_s": 20.0,
        "pressure_events": [{"kind": "drop", "start_s": 2.0, "end_s": 4.0, "fraction": 0.3}]})
    run_simulation(load_service_config(PAPER), scen, log_path=sim_log, seed=3)
    bases = [gzip.decompress(STEADY.read_bytes()).decode().splitlines(),
             sim_log.read_text().splitlines()]
    sim_log.unlink()
    logs = root / "logs"
    (logs / "depot-b").mkdir(parents=True)
    k = 0
    for truck in TRUCKS:
        folder = logs / "depot-b" if truck == "T04" else logs
        for d, day in enumerate(DAYS):
            base = bases[k % 2]
            (folder / f"{truck}_{day}.log").write_text(
                _shifted(base, 86400.0 * d + 3600.0 * k, 0.6 + 0.4 * (k % 3) / 2))
            k += 1
    rng = random.Random(5)
    (logs / "T07_2023-11-14.log").write_bytes(bytes(rng.randrange(256) for _ in range(4000)))
    whole = gzip.compress(_shifted(bases[1], 0.0, 1.0).encode())
    (logs / "T08_2023-11-14.log.gz").write_bytes(whole[: len(whole) // 2])
    (root / "fleet.yaml").write_text(
        f"fleet:\n  config: {PAPER}\n  pattern: '{{truck}}_{{day}}.log*'\n"
        f"  trucks:\n    T05: {TRACTOR}\n  folders:\n    logs/depot-b: {TRACTOR}\n")
    return root


@pytest.fixture(scope="module")
def client():
    with connect(workers=2, dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def first_run(fleet_dir, client):
    fleet = load_fleet(fleet_dir / "fleet.yaml")
    out = fleet_dir / "out"
    return fleet, out, run_fleet(client, fleet, [fleet_dir / "logs"], out_dir=out)


def _csv_rows(path: Path) -> list[tuple]:
    def num(x: str) -> float | None:
        return float(x) if x != "" else None

    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.append((float(r["timestamp"]), r["wheel"], int(r["tire_location"]),
                         r["valid"] == "1", r["reason"], num(r["pressure_kpa"]),
                         num(r["temperature_degc"]), num(r["radius_m"]), num(r["crr"]),
                         r["warning"], int(r["warning_code"]), num(r["loss_fraction"]),
                         int(r["quality"]),
                         num(r["v_mps"]), num(r["omega_radps"]),
                         *(int(r[f"{q}_available"]) for q in NAMES),
                         *(r[f"{q}_reason"] for q in NAMES)))
    return rows


def test_fleet_rows_equal_replay_csv(first_run, fleet_dir, tmp_path):
    fleet, out, run = first_run
    assert len(run.replayed) == 18 and not run.skipped and run.workers == 2
    # both workers took part: the tasks ran in two processes
    assert len({r.worker_pid for r in run.replayed}) == 2
    est = read_table(out, "estimates")
    summaries = read_table(out, "summaries").to_pylist()
    assert len(summaries) == 18
    by_log = {Path(s["log"]).name: s for s in summaries}
    for log in fleet.match([fleet_dir / "logs"]):
        if log.truck in ("T07", "T08"):
            continue
        s = by_log[log.path.name]
        assert (s["truck"], s["day"]) == (log.truck, log.day)
        [want] = replay(log.config, [log.path], out_dir=tmp_path / log.truck, jobs=1)
        assert want.frames == s["frames"] and want.estimates_written == s["estimates_written"]
        got = est.filter(pc.equal(est["log_key"], s["log_key"]))
        assert set(got["truck"].to_pylist()) == {log.truck}
        assert set(got["day"].to_pylist()) == {log.day}
        rows = list(zip(*(got[c].to_pylist() for c in CSV_COLUMNS)))
        expected = _csv_rows(Path(want.csv_path))
        assert len(expected) > 100
        assert rows == expected, log.path.name


def test_fleet_dataset_read_by_pandas_and_dask(first_run):
    pd = pytest.importorskip("pandas")
    dd = pytest.importorskip("dask.dataframe")
    _, out, _ = first_run
    n = read_table(out, "estimates").num_rows
    frame = pd.read_parquet(out / "estimates", filters=[("truck", "=", "T05")])
    assert set(frame["truck"].astype(str)) == {"T05"} and 0 < len(frame) < n
    assert len(dd.read_parquet(out / "estimates")) == n


def test_fleet_configs_per_truck_and_folder(first_run):
    _, out, _ = first_run
    tires = read_table(out, "tires").to_pylist()
    locations = {}
    for r in tires:
        locations.setdefault(r["truck"], set()).add(r["tire_location"])
    # the tractor config monitors 0x10 and 0x13, the paper truck 0x10 and 0x11
    assert locations == {"T01": {0x10, 0x11}, "T02": {0x10, 0x11}, "T03": {0x10, 0x11},
                         "T04": {0x10, 0x13}, "T05": {0x10, 0x13}, "T06": {0x10, 0x11}}
    for r in tires:
        assert r["valid_rows"] > 0
        if r["truck"] in ("T04", "T05"):
            continue
        # the paper's 8.2 bar tire (the logs' plant), estimated with its own truck
        assert r["valid_rows"] == r["rows"]
        assert 800.0 < r["pressure_max_kpa"] < 850.0
        if _drop_log(r["truck"], r["day"]):
            # 30 % down for 2 s: the estimate follows, the warning is raised and cleared
            assert r["pressure_min_kpa"] < 0.8 * 820.0 and r["warnings_raised"] == 1
        else:
            assert 800.0 < r["pressure_min_kpa"] and r["warnings_raised"] == 0


def test_fleet_report_lists_warnings_with_times(first_run):
    _, out, run = first_run
    warnings = read_table(out, "warnings").to_pylist()
    summaries = read_table(out, "summaries").to_pylist()
    assert len(warnings) == sum(s["warnings_raised"] + s["warnings_cleared"] for s in summaries)
    report = fleet_report(out, run).splitlines()
    start = report.index("truck T01: 3 logs")
    # T01's log of 2023-11-15 (k = 1) is the drop drive (warning at +3.06 s, cleared at
    # +5.06 s) moved by a day and an hour from 2023-11-14 22:13:20 UTC
    tire = next(i for i in range(start, len(report))
                if report[i].startswith("  tire rear-left"))
    assert report[tire + 1] == "    2023-11-15 23:13:23 under pressure"
    assert report[tire + 2] == "    2023-11-15 23:13:25 no warning"


def test_fleet_failures_isolated_and_reported(first_run):
    _, out, run = first_run
    failed = {Path(f.log).name: f.error for f in run.failures}
    assert set(failed) == {"T07_2023-11-14.log", "T08_2023-11-14.log.gz"}
    assert failed["T07_2023-11-14.log"].startswith("LogFormatError: ")
    assert "unknown log format" in failed["T07_2023-11-14.log"]
    assert failed["T08_2023-11-14.log.gz"].startswith("LogTruncatedError: ")
    report = fleet_report(out, run)
    assert "failed: 2 logs" in report and "T08_2023-11-14.log.gz (truck T08)" in report
    assert "truck T05: 3 logs" in report
    assert "tire rear-right (location 0x13)" in report
    assert "input HRW: available" in report
    # nothing of a failed log in the dataset, no marker: a rerun tries it again
    trucks = set(read_table(out, "summaries")["truck"].to_pylist())
    assert trucks == {"T01", "T02", "T03", "T04", "T05", "T06"}


def test_fleet_rerun_does_no_work(first_run, fleet_dir, client):
    fleet, out, _ = first_run
    files = sorted(p for p in out.rglob("*.parquet"))
    stamps = [p.stat().st_mtime_ns for p in files]
    again = run_fleet(client, fleet, [fleet_dir / "logs"], out_dir=out)
    assert not again.replayed and len(again.skipped) == 18
    # known by size, time and configuration: no task was even submitted
    assert {r.worker_pid for r in again.skipped} == {0}
    assert len(again.failures) == 2
    assert sorted(out.rglob("*.parquet")) == files
    assert [p.stat().st_mtime_ns for p in files] == stamps
    # a log touched but not changed: its task hashes it and finds it done
    one = fleet_dir / "logs" / "T02_2023-11-15.log"
    os.utime(one, ns=(one.stat().st_atime_ns, one.stat().st_mtime_ns + 10**9))
    third = run_fleet(client, fleet, [one], out_dir=out)
    [r] = third.results
    assert r.status == "skipped" and r.worker_pid != 0 and not math.isnan(r.task_s)
    assert [p.stat().st_mtime_ns for p in files] == stamps


def test_fleet_config_change_replays_and_replaces(fleet_dir, client, tmp_path):
    logs = [fleet_dir / "logs" / "T01_2023-11-14.log", fleet_dir / "logs" / "T02_2023-11-14.log"]
    out = tmp_path / "out"
    first = run_fleet(client, load_fleet(PAPER), logs, out_dir=out)
    assert len(first.replayed) == 2
    changed = tmp_path / "fleet.yaml"
    changed.write_text(f"fleet:\n  config: {PAPER}\n  trucks:\n    T01: {TRACTOR}\n")
    second = run_fleet(client, load_fleet(changed), logs, out_dir=out)
    assert [r.truck for r in second.replayed] == ["T01"] and len(second.skipped) == 1
    # the old replay of T01's log is gone from the dataset, not kept beside the new one
    summaries = read_table(out, "summaries").to_pylist()
    assert sorted(s["truck"] for s in summaries) == ["T01", "T02"]
    tires = read_table(out, "tires").to_pylist()
    assert {r["tire_location"] for r in tires if r["truck"] == "T01"} == {0x10, 0x13}
    assert len(list((out / "done").glob("*.json"))) == 3  # two markers and the index


def test_fleet_command_line(fleet_dir, tmp_path, capsys):
    logs = [fleet_dir / "logs" / "T01_2023-11-14.log", fleet_dir / "logs" / "T07_2023-11-14.log"]
    rc = main(["fleet", str(PAPER), *map(str, logs), "-o", str(tmp_path / "o"), "-w", "1",
               "--dashboard", ""])
    cap = capsys.readouterr()
    assert rc == 1
    assert "logs: 1 replayed, 0 skipped (done before), 1 failed" in cap.out
    assert "T07_2023-11-14.log: failed: LogFormatError" in cap.err
    report = (tmp_path / "o" / "fleet-report.txt").read_text()
    assert "truck T01: 1 log\n" in report and "failed: 1 log\n" in report


def test_fleet_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"fleet:\n  config: {PAPER}\n  truks: {{}}\n")
    with pytest.raises(ConfigError, match="fleet.truks: unknown key"):
        load_fleet(bad)
    good = tmp_path / "good.yaml"
    good.write_text(f"fleet:\n  config: {PAPER}\n  pattern: '{{truck}}_{{day}}.log'\n")
    fleet = load_fleet(good)
    (tmp_path / "odd-name.log").write_text("")
    with pytest.raises(TirevsError, match="does not fit the fleet's pattern"):
        fleet.match([tmp_path / "odd-name.log"])
    (tmp_path / "T1_2023-13-01.log").write_text("")
    with pytest.raises(TirevsError, match="is not a date"):
        fleet.match([tmp_path / "T1_2023-13-01.log"])
    (tmp_path / "T_1_20231101.log").write_text("")
    [log] = fleet.match([tmp_path / "T_1_20231101.log"])
    assert (log.truck, log.day) == ("T_1", "2023-11-01")
    # a plain configuration: a name without a day names the truck, the day comes later
    plain = load_fleet(PAPER)
    [log] = plain.match([tmp_path / "odd-name.log"])
    assert (log.truck, log.day) == ("odd-name", "")


def test_run_task_in_process_day_from_first_frame(tmp_path):
    """A task is a plain function: without a day in the name, the UTC date of the first
    frame (1700000000 s is 2023-11-14 22:13:20 UTC); a second call finds it done."""
    log = tmp_path / "drive.log.gz"
    log.write_bytes(STEADY.read_bytes())
    [fl] = load_fleet(PAPER).match([log])
    assert (fl.truck, fl.day) == ("drive", "")
    task = LogTask(log, fl.truck, fl.day, fl.config, fl.config_digest, tmp_path / "out")
    first = run_task(task)
    assert (first.status, first.day) == ("replayed", "2023-11-14")
    assert (tmp_path / "out" / "estimates" / "truck=drive" / "day=2023-11-14"
            / f"{first.key}.parquet").is_file()
    again = run_task(task)
    assert again.status == "skipped" and again.key == first.key and again.replay_s == 0.0
