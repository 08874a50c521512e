"""One log as one task on a worker: :func:`run_task` replays it through
:func:`tirevs.replay.session.replay_log`, the path ``tirevs replay`` runs, and writes its rows
into the fleet's Parquet dataset; a log already done (same content, same configuration) is
skipped.

A log's key is a digest of its bytes and of its configuration's digest
(:func:`~tirevs.fleet.fleetfile.config_digest`). Its Parquet files are named by the key and
written before the marker ``<out>/done/<key>.json``; a task that dies half-way leaves no
marker and is done again by the next run, overwriting the same files.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from datetime import datetime, timezone
from pathlib import Path

from tirevs.config import ServiceConfig
from tirevs.errors import LogFormatError
from tirevs.replay.outputs import output_paths
from tirevs.replay.session import ReplayJob, ReplayOptions, replay_log

__all__ = ["LogTask", "LogTruncatedError", "TaskResult", "done_marker", "log_key", "run_task"]

#: the day of a log whose name has none and whose time stamps are not calendar time
UNKNOWN_DAY = "unknown"
#: time stamps below this [s since 1970] are not calendar time (candump -t d/z, no -t)
_EPOCH_MIN_S = 946684800.0  # 2000-01-01


class LogTruncatedError(LogFormatError):
    """Reading a log stopped before its end (a cut compressed file, perhaps one still being
    copied): the task fails and the log is not marked done, so a rerun tries it again."""


@dataclasses.dataclass(frozen=True)
class LogTask:
    """What a worker needs for one log (paths absolute: the workers may run elsewhere)."""

    log_path: Path
    truck: str
    day: str
    config: ServiceConfig
    config_digest: str
    out_dir: Path
    fmt: str | None = None
    strict: bool = False
    force: bool = False


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """A finished task: ``status`` is ``"replayed"`` or ``"skipped"`` (done before)."""

    log: str
    truck: str
    day: str
    key: str
    status: str
    frames: int
    estimates: int
    size_bytes: int
    span_s: float
    replay_s: float
    task_s: float
    worker_pid: int

    def as_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=1)


def log_key(log_sha256: str, config_digest: str) -> str:
    """The key of a log replayed with a configuration."""
    return hashlib.sha256(f"{log_sha256}:{config_digest}".encode()).hexdigest()[:24]


def done_marker(out_dir: str | os.PathLike, key: str) -> Path:
    """The file that says the log of ``key`` is in the dataset."""
    return Path(out_dir) / "done" / f"{key}.json"


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _day_of(first_s: float) -> str:
    if not first_s >= _EPOCH_MIN_S:
        return UNKNOWN_DAY
    return datetime.fromtimestamp(first_s, timezone.utc).strftime("%Y-%m-%d")


def run_task(task: LogTask) -> TaskResult:
    """Replay one log into the dataset, or skip it if its marker exists (unless ``force``).

    Raises
    ------
    LogFormatError
        The log cannot be read (:class:`LogTruncatedError` if reading stopped early); any
        other error of the replay, too. Nothing of the log is marked done then.
    """
    from tirevs.fleet.tables import (
        estimates_from_csv,
        partition_file,
        summary_tables,
        write_partition,
    )

    started = time.perf_counter()
    sha = _sha256(task.log_path)
    key = log_key(sha, task.config_digest)
    marker = done_marker(task.out_dir, key)
    if marker.is_file() and not task.force:
        done = json.loads(marker.read_text(encoding="utf-8"))
        return dataclasses.replace(TaskResult(**done), status="skipped", replay_s=0.0,
                                   task_s=time.perf_counter() - started,
                                   worker_pid=os.getpid())
    work = task.out_dir / ".work" / f"{key}-{os.getpid()}"
    try:
        [(csv_path, out_log)] = output_paths([task.log_path], work)
        t0 = time.perf_counter()
        s = replay_log(task.config, ReplayJob(task.log_path, csv_path, out_log),
                       ReplayOptions(fmt=task.fmt, strict=task.strict))
        replay_s = time.perf_counter() - t0
        if not s.read_to_end:
            raise LogTruncatedError(f"{task.log_path}: reading stopped before the end of the "
                                    f"file after {s.frames} frames (truncated or corrupt)")
        day = task.day or _day_of(s.first_s)
        est = estimates_from_csv(csv_path, key)
        tables = {"estimates": est, **summary_tables(s, est, key, sha, str(task.config.source))}
        for name, table in tables.items():
            write_partition(table, partition_file(task.out_dir, name, task.truck, day, key))
        frames_dir = task.out_dir / "frames" / f"truck={task.truck}" / f"day={day}"
        frames_dir.mkdir(parents=True, exist_ok=True)
        os.replace(out_log, frames_dir / f"{out_log.name[:-len('.tirevs.log')]}-{key[:8]}"
                   ".tirevs.log")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = TaskResult(str(task.log_path), task.truck, day, key, "replayed", s.frames,
                        s.estimates_written, s.size_bytes, s.span_s, replay_s,
                        time.perf_counter() - started, os.getpid())
    marker.parent.mkdir(parents=True, exist_ok=True)
    tmp = marker.with_name(f".{marker.name}.{os.getpid()}.tmp")
    tmp.write_text(result.as_json(), encoding="utf-8")
    os.replace(tmp, marker)
    return result
