"""Fleet throughput: ``tirevs fleet`` on a Dask LocalCluster of 1 and 2 workers against
``tirevs replay -j 1`` and ``-j 2`` on the same logs, in the same run; and Dask's scheduling
overhead per log.

Run from anywhere: ``python benchmarks/bench_fleet.py [--logs 12] [--minutes 5]``
(needs the ``fleet`` extra).

It writes ``--logs`` ``candump -L`` logs of ``--minutes`` each (the traffic of
bench_replay.py: the tirevs inputs at their rates and background parameter groups, about
357 frames/s of bus time), named ``T<k>_<day>.log``, into a temporary folder (removed at the
end unless ``--keep``). Then, one after the other:

* ``replay -j 1``: :func:`tirevs.replay.replay` in this process (the compiled code loaded
  beforehand);
* ``replay -j 2``: the same with its process pool of 2 (started inside the timing, as the
  command line does);
* ``fleet, 1`` and ``fleet, 2``: :func:`tirevs.fleet.run_fleet` with ``force`` (every log
  replayed) on a LocalCluster of 1 and 2 workers started beforehand (its start-up is
  printed apart), twice: on fresh workers, whose first tasks load the compiled code from
  numba's cache (the replay pool's workers are forked from this process and inherit it),
  then on the same workers warm, as they are for all but their first log in a long run. The
  fleet also writes the Parquet dataset, which replay does not.

The measurements take turns for ``--repeat`` rounds (default 2) and the best of each counts.
Each prints frames/s and logs/min. The overhead per log is the time a worker slot was not
running a task, ``(wall time x workers - sum of task times) / logs``; a rerun (every log
skipped by the index, no task submitted) and a no-op task's round trip are printed too.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
try:
    import tirevs  # noqa: F401
except ImportError:  # not installed: run from the source tree
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

try:
    import distributed  # noqa: F401
    import pyarrow  # noqa: F401
except ImportError:
    print("bench_fleet.py: skipped, it needs the fleet extra: pip install -e '.[fleet]'")
    sys.exit(0)

from bench_replay import CONFIG, make_log

from tirevs.config import load_service_config
from tirevs.fleet import load_fleet, run_fleet
from tirevs.fleet.cluster import connect
from tirevs.replay import replay


def _line(name: str, frames: int, logs: int, seconds: float) -> None:
    print(f"{name:26s} {frames / seconds / 1e3:8.1f} k frames/s {logs / seconds * 60:7.1f} "
          f"logs/min ({seconds:6.2f} s)")


def _fleet(fleet, logs_dir: Path, out: Path, workers: int) -> dict[str, tuple[float, str]]:
    """Two fleet runs with ``force`` on a new LocalCluster: the first on fresh workers (each
    loads the compiled code from numba's cache with its first task), the second on the same
    workers, warm; their wall times and overheads."""
    t = time.perf_counter()
    result = {}
    with connect(workers=workers, dashboard_address=None) as client:
        started = time.perf_counter() - t
        for state in ("fresh workers", "warm workers"):
            run = run_fleet(client, fleet, [logs_dir], out_dir=out, force=True)
            assert not run.failures, run.failures
            n = len(run.results)
            busy = sum(r.task_s for r in run.results)
            replay_s = sum(r.replay_s for r in run.results)
            idle = (run.elapsed_s * workers - busy) / n
            result[state] = (run.elapsed_s, (
                f"    per log: task {busy / n:.3f} s, of which replay {replay_s / n:.3f} s and "
                f"hash + Parquet {(busy - replay_s) / n:.3f} s; worker slot idle "
                f"{idle * 1e3:.0f} ms"))
        rerun = run_fleet(client, fleet, [logs_dir], out_dir=out)
        t = time.perf_counter()
        n_noop = 50
        client.gather([client.submit(len, [k], pure=False) for k in range(n_noop)])
        noop = (time.perf_counter() - t) / n_noop
    seconds, note = result["warm workers"]
    result["warm workers"] = (seconds, note + (
        f"\n    cluster start {started:.2f} s; rerun {rerun.elapsed_s / n * 1e3:.1f} ms per log "
        f"({len(rerun.skipped)} skipped); a no-op task's round trip {noop * 1e3:.1f} ms"))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", type=int, default=12, help="number of logs")
    parser.add_argument("--minutes", type=float, default=5.0, help="length of each log")
    parser.add_argument("--repeat", type=int, default=2, help="rounds of measurements")
    parser.add_argument("--keep", type=Path, help="keep the logs and outputs in this folder")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="tirevs-bench-fleet-"))
    work = args.keep or tmp
    work.mkdir(parents=True, exist_ok=True)
    try:
        logs_dir = work / "logs"
        logs_dir.mkdir(exist_ok=True)
        logs, frames = [], 0
        for k in range(args.logs):
            log = logs_dir / f"T{k % 4 + 1:02d}_2023-11-{14 + k // 4:02d}.log"
            frames += make_log(log, args.minutes, seed=k + 1)
            logs.append(log)
        size = sum(p.stat().st_size for p in logs)
        print(f"{len(logs)} logs of {args.minutes:g} min: {frames} frames, "
              f"{size / 1e6:.1f} MB; {os.cpu_count()} cores, load average "
              f"{os.getloadavg()[0]:.2f} before")
        config = load_service_config(CONFIG)
        replay(config, logs[:1], out_dir=work / "warm", jobs=1)  # compiled code loaded
        fleet = load_fleet(CONFIG)
        best: dict[str, float] = {}
        notes: dict[str, str] = {}
        # rounds in turn, best of each: a load change on the machine hits all alike
        for _ in range(args.repeat):
            for jobs in (1, 2):
                t = time.perf_counter()
                replay(config, logs, out_dir=work / f"replay-j{jobs}", jobs=jobs)
                name = f"replay -j {jobs}"
                best[name] = min(best.get(name, float("inf")), time.perf_counter() - t)
            for workers in (1, 2):
                runs = _fleet(fleet, logs_dir, work / f"fleet-{workers}", workers)
                for state, (seconds, note) in runs.items():
                    name = f"fleet, {workers} {state}"
                    if seconds < best.get(name, float("inf")):
                        best[name], notes[name] = seconds, note
        print(f"load average {os.getloadavg()[0]:.2f} after (other processes share the cores)")
        for name, seconds in best.items():
            _line(name, frames, len(logs), seconds)
            if name in notes:
                print(notes[name])
        return 0
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
