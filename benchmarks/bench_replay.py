"""Replay throughput against python-can's own log reader, measured in the same run.

Run from anywhere: ``python benchmarks/bench_replay.py [--minutes 60] [--keep DIR]``.
``--against TREE [--log LOG ...]`` prints instead the replay times of this tree beside those
of another checkout (e.g. ``git worktree add --detach /tmp/old cd96b77``, the tree before the
package's restructure), the two run in turn on the same logs.

It writes (into a temporary folder, removed at the end unless ``--keep``) a ``candump -L``
log of an hour of J1939 traffic at about 357 frames/s, 1.29 million frames: the tirevs
inputs at their rates (HRW and EEC1 20 ms, CCVS1, ETC2 and EBC2 100 ms, VDS 1 s) with the
values of a steady drive at 14 m/s plus noise, and background parameter groups from other
source addresses (TSC1 10 ms, EEC2 50 ms, LFE 100 ms, ET1 and AMB 1 s, EEC3 250 ms, ERC1
100 ms, proprietary A 50 ms and proprietary B at 20 and 100 ms), each with a little jitter.
The log is generated with numpy, not through the physics.

Then it prints, in frames per second of the same file:

* python-can: ``can.LogReader`` (``CanutilsLogReader``) merely iterating the file, the
  baseline;
* tirevs reader: :func:`tirevs.logs.open_log` iterating the file as tuples, and its
  ``batches()`` (the compiled reader replay uses: arrays per chunk);
* tirevs replay: :func:`tirevs.replay.replay` end to end (reader, engine, estimates CSV and
  ``candump -L`` output);

and the ratio replay / python-can, whose target is at least 1.0; also the engine called
frame by frame as the daemon calls it (``on_frame`` and ``poll`` over the input frames read
beforehand), which replay's batches through the same compiled path outrun. The measurements take turns for ``--repeat`` rounds (default 2) and the best of
each counts, so that a load change on the machine hits all of them alike.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import tirevs  # noqa: F401
except ImportError:  # not installed: run from the source tree
    sys.path.insert(0, str(ROOT))

from tirevs.config import load_service_config
from tirevs.logs import open_log
from tirevs.replay import replay

CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
T0 = 1700000000.0

#: (name, priority, PGN, source address, period [s], phase [s])
INPUTS = [
    ("HRW", 2, 0xFE6E, 0x0B, 0.020, 0.0011),
    ("EEC1", 3, 0xF004, 0x00, 0.020, 0.0033),
    ("CCVS1", 6, 0xFEF1, 0x00, 0.100, 0.0045),
    ("ETC2", 6, 0xF005, 0x03, 0.100, 0.0057),
    ("EBC2", 6, 0xFEBF, 0x0B, 0.100, 0.0069),
    ("VDS", 6, 0xFEE8, 0x1C, 1.000, 0.0081),
]
BACKGROUND = [
    ("TSC1", 3, 0x0000, 0x03, 0.010, 0.0002),
    ("EEC2", 3, 0xF003, 0x00, 0.050, 0.0013),
    ("LFE", 6, 0xFEF2, 0x00, 0.100, 0.0024),
    ("ET1", 6, 0xFEEE, 0x00, 1.000, 0.0035),
    ("AMB", 6, 0xFEF5, 0x00, 1.000, 0.0046),
    ("EEC3", 6, 0xFEDF, 0x00, 0.250, 0.0057),
    ("ERC1", 6, 0xF000, 0x10, 0.100, 0.0068),
    ("PropA", 6, 0xEF00, 0x27, 0.050, 0.0079),
    ("PropB1", 6, 0xFF01, 0x27, 0.020, 0.0085),
    ("PropB2", 6, 0xFF23, 0x4A, 0.100, 0.0091),
]


def _u16(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 0xFAFF).astype(np.uint16)


def _payload(name: str, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` payloads (n x 8 uint8) of message ``name``: steady drive at 14 m/s."""
    d = np.full((n, 8), 0xFF, dtype=np.uint8)
    v_kmh = 50.4 * (1.0 + 0.005 * rng.standard_normal(n))
    w_kmh = 28.6 * 0.48 * 3.6 * (1.0 + 0.005 * rng.standard_normal(n))

    def put16(col: int, raw: np.ndarray) -> None:
        d[:, col] = raw & 0xFF
        d[:, col + 1] = raw >> 8

    if name == "HRW":
        put16(0, _u16(v_kmh * 256))
        put16(2, _u16(v_kmh * 256))
        put16(4, _u16(w_kmh * 256))
        put16(6, _u16(w_kmh * 256))
    elif name == "EEC1":
        d[:, 2] = np.clip(np.rint(75 + rng.standard_normal(n)), 0, 250).astype(np.uint8) + 125
        put16(3, _u16(np.full(n, 1200.0 * 8)))
    elif name == "CCVS1":
        put16(1, _u16(v_kmh * 256))
    elif name == "ETC2":
        put16(1, _u16(np.full(n, 1000.0)))
        d[:, 3] = 125 + 12
    elif name == "EBC2":
        put16(0, _u16(v_kmh * 256))
        d[:, 2:8] = 125
        rel = np.clip(np.rint((w_kmh - v_kmh) / 0.0625 + 125), 0, 250).astype(np.uint8)
        d[:, 4] = rel
        d[:, 5] = rel
    elif name == "VDS":
        put16(2, _u16(v_kmh * 256))
        put16(4, _u16(np.full(n, 200.0 * 128)))
    else:
        d[:, :] = rng.integers(0, 256, size=(n, 8), dtype=np.uint8)
    return d


def make_log(path: Path, minutes: float = 60.0, seed: int = 1) -> int:
    """Write the benchmark log; return its number of frames."""
    rng = np.random.default_rng(seed)
    duration = minutes * 60.0
    times, ids, payloads = [], [], []
    for name, prio, pgn, sa, period, phase in INPUTS + BACKGROUND:
        n = int(duration / period)
        t = T0 + phase + period * np.arange(n) + rng.uniform(0, 2e-4, n)
        times.append(t)
        ids.append(np.full(n, prio << 26 | pgn << 8 | sa, dtype=np.int64))
        payloads.append(_payload(name, n, rng))
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    t = t[order]
    arb = np.concatenate(ids)[order]
    hexdata = np.concatenate(payloads)[order].tobytes().hex().upper()
    with open(path, "w", encoding="ascii", newline="\n") as f:
        lines = []
        for k, (ts, ident) in enumerate(zip(t.tolist(), arb.tolist())):
            lines.append(f"({ts:.6f}) can0 {ident:08X}#{hexdata[16 * k:16 * k + 16]}\n")
            if len(lines) >= 65536:
                f.writelines(lines)
                lines.clear()
        f.writelines(lines)
    return len(t)


def engine_only(config, log: Path) -> tuple[list, callable]:
    """The input frames of the log, pre-read, and a run of the bare engine over them
    (``on_frame`` then ``poll`` per frame, nothing written): the floor of any replay."""
    from tirevs.engine.engine import Engine
    from tirevs.j1939.codec import PGN_ID_MASK

    keys = {pgn << 8 for pgn in Engine(config).codec.input_pgns}
    frames = [f for f in open_log(log) if f[1] & PGN_ID_MASK in keys]

    def run() -> None:
        engine = Engine(config)
        on_frame, poll = engine.on_frame, engine.poll
        for t, arb, data, ext, rtr, err, fd in frames:
            on_frame(arb, data, t, is_extended=ext, is_remote=rtr, is_error=err, is_fd=fd)
            poll(t)

    return frames, run


#: the replay of ``--against``, in a tree of its own: ``tirevs.replay.replay`` of the log
#: argv[2] with the tree's config argv[1], once to load the compiled code and read the files,
#: then argv[3] times: (wall, CPU) seconds of each
_REPLAY_CHILD = r"""
import json, shutil, sys, tempfile, time
from pathlib import Path
from tirevs.config import load_service_config
from tirevs.replay import replay
config = load_service_config(Path(sys.argv[1]))
log, n = Path(sys.argv[2]), int(sys.argv[3])
out = Path(tempfile.mkdtemp())
replay(config, [log], out_dir=out)
runs = []
for _ in range(n):
    wall, cpu = time.perf_counter(), time.process_time()
    replay(config, [log], out_dir=out)
    runs.append((time.perf_counter() - wall, time.process_time() - cpu))
shutil.rmtree(out)
print(json.dumps(runs))
"""


def against(tree: Path, logs: list[Path], config: str, rounds: int) -> None:
    """The replay of each log by this tree and by ``tree`` (another checkout), each in a
    process of its own with its tree first on ``sys.path`` and its own ``config`` (a path
    relative to the tree), in turn for ``rounds`` rounds of 3 replays; the medians of the
    CPU times (``time.process_time``: the least sensitive to other processes on the
    machine) and of the wall times, and the ratios this / other."""
    import json
    import statistics
    import subprocess

    trees = {"this": ROOT, "other": tree.resolve()}
    print(f"replay, this tree ({ROOT}) against {trees['other']}, {config}, "
          f"{rounds} rounds in turn")
    for log in logs:
        got: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        for _ in range(rounds):
            for name, root in trees.items():
                run = subprocess.run(
                    [sys.executable, "-c", _REPLAY_CHILD, config, str(log.resolve()), "3"],
                    cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                    capture_output=True, text=True, check=True)
                got[name].extend(json.loads(run.stdout))
        line = f"  {log.name}:"
        for i, kind in ((1, "CPU"), (0, "wall")):
            this = statistics.median(r[i] for r in got["this"])
            other = statistics.median(r[i] for r in got["other"])
            line += f" {kind} this {this:.3f} s, other {other:.3f} s (x{this / other:.3f});"
        print(line.rstrip(";"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="log length")
    parser.add_argument("--repeat", type=int, default=2, help="rounds of measurements")
    parser.add_argument("--keep", type=Path, help="keep the log and outputs in this folder")
    parser.add_argument("--against", type=Path, metavar="TREE",
                        help="only the replay times of this tree and of TREE (another checkout "
                        "of tirevs) in turn, --repeat rounds (at least 5)")
    parser.add_argument("--log", type=Path, action="append", default=[],
                        help="with --against: replay this log as well (repeatable)")
    parser.add_argument("--config", default="configs/paper-truck-virtual.yaml",
                        help="with --against: the config, relative to each tree")
    args = parser.parse_args(argv)

    import can

    tmp = Path(tempfile.mkdtemp(prefix="tirevs-bench-"))
    work = args.keep or tmp
    work.mkdir(parents=True, exist_ok=True)
    try:
        log = work / "bench.log"
        start = time.perf_counter()
        frames = make_log(log, args.minutes)
        print(f"log: {frames} frames, {log.stat().st_size / 1e6:.1f} MB, "
              f"{frames / (args.minutes * 60):.0f} frames/s of bus time, "
              f"written in {time.perf_counter() - start:.1f} s")
        if args.against is not None:
            against(args.against, [log, *args.log], args.config, max(args.repeat, 5))
            return 0
        config = load_service_config(CONFIG)
        inputs, engine_run = engine_only(config, log)
        replay(config, [log], out_dir=work / "out")  # load the compiled estimator once

        def python_can() -> None:
            for _ in can.LogReader(str(log)):
                pass

        def ours_reader() -> None:
            for _ in open_log(log):
                pass

        def ours_batches() -> None:
            for _ in open_log(log).batches():
                pass

        summaries = []

        def ours_replay() -> None:
            summaries[:] = replay(config, [log], out_dir=work / "out")

        runs = {"python-can LogReader, iterating only": python_can,
                "tirevs reader, iterating only": ours_reader,
                "tirevs reader, batches()": ours_batches,
                "tirevs replay (reader + engine + CSV + log)": ours_replay,
                f"engine per frame on the {len(inputs)} input frames": engine_run}
        # rounds in turn, best of each: a load change on the machine hits all alike
        best = {name: float("inf") for name in runs}
        for _ in range(args.repeat):
            for name, run in runs.items():
                t = time.perf_counter()
                run()
                best[name] = min(best[name], time.perf_counter() - t)
        base = frames / best["python-can LogReader, iterating only"]
        for name, seconds in best.items():
            rate = frames / seconds
            print(f"{name:46s} {rate / 1e3:8.1f} k frames/s of the log "
                  f"({seconds:5.2f} s) {rate / base:5.2f} x python-can")
        ratio = frames / best["tirevs replay (reader + engine + CSV + log)"] / base
        print(f"replay / python-can ratio: {ratio:.2f} (target >= 1.0)")
        s = summaries[0]
        print(f"replay: {s.frames} frames, {s.decoded} decoded, {s.ignored} ignored, "
              f"{s.estimates_written} estimate rows, "
              f"{sum(s.frames_sent.values())} frames sent")
        return 0
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
