"""A fleet run: :func:`run_fleet` submits every log as one :func:`~tirevs.fleet.task.run_task`
to a Dask client, collects results and failures as they complete (a failed task is one
failure, the others go on), and keeps the index that lets a rerun skip logs done before."""

from __future__ import annotations

import dataclasses
import json
import os
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tirevs.fleet.fleetfile import Fleet, FleetLog
from tirevs.fleet.task import LogTask, TaskResult, done_marker, run_task

__all__ = ["FleetProgress", "FleetRun", "TaskFailure", "run_fleet"]


@dataclasses.dataclass(frozen=True)
class FleetProgress:
    """The whole fleet's progress after each finished task."""

    total: int
    replayed: int
    skipped: int
    failed: int
    frames: int
    elapsed_s: float

    @property
    def finished(self) -> int:
        return self.replayed + self.skipped + self.failed


@dataclasses.dataclass(frozen=True)
class TaskFailure:
    """A log whose task raised: its error as ``Type: message``."""

    log: str
    truck: str
    day: str
    error: str


@dataclasses.dataclass(frozen=True)
class FleetRun:
    """What a run did: results (replayed and skipped) and failures in the logs' order."""

    results: tuple[TaskResult, ...]
    failures: tuple[TaskFailure, ...]
    elapsed_s: float
    workers: int

    @property
    def replayed(self) -> list[TaskResult]:
        return [r for r in self.results if r.status == "replayed"]

    @property
    def skipped(self) -> list[TaskResult]:
        return [r for r in self.results if r.status == "skipped"]

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.replayed)


def _index_path(out_dir: Path) -> Path:
    return out_dir / "done" / "index.json"


def _read_index(out_dir: Path) -> dict[str, dict[str, Any]]:
    try:
        data = json.loads(_index_path(out_dir).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _write_index(out_dir: Path, index: dict[str, dict[str, Any]]) -> None:
    path = _index_path(out_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(index, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


def _known(entry: dict[str, Any] | None, stat: tuple[int, int] | None, log: FleetLog,
           out_dir: Path) -> TaskResult | None:
    """The result of a log done before, if its size, time and configuration are those the
    index recorded with its content key and the key's marker is there (no need to read the
    log again to hash it)."""
    if not entry or stat is None or [entry.get("size"), entry.get("mtime_ns")] != list(stat) \
            or entry.get("config") != log.config_digest:
        return None
    marker = done_marker(out_dir, str(entry.get("key")))
    try:
        done = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return dataclasses.replace(TaskResult(**done), status="skipped", replay_s=0.0,
                               task_s=0.0, worker_pid=0)


def _drop_key(out_dir: Path, key: str) -> None:
    """Remove a previous replay of a log (its content or configuration changed since)."""
    for f in out_dir.glob(f"*/truck=*/day=*/{key}.parquet"):
        f.unlink(missing_ok=True)
    done_marker(out_dir, key).unlink(missing_ok=True)


def _submit(client: Any, logs: list[FleetLog], out: Path, index: dict[str, dict[str, Any]],
            like: LogTask) -> tuple[list[TaskResult | TaskFailure | None], dict[Any, int]]:
    """Submit a task per log the index does not know as done (``like`` gives the options);
    returns the results known so far by position, and the futures' positions."""
    slots: list[TaskResult | TaskFailure | None] = [None] * len(logs)
    futures = {}
    for i, log in enumerate(logs):
        path = str(log.path.resolve())
        known = None if like.force else _known(index.get(path), _stat(log.path), log, out)
        if known is not None:
            slots[i] = known
            continue
        task = dataclasses.replace(like, log_path=log.path.resolve(), truck=log.truck,
                                   day=log.day, config=log.config,
                                   config_digest=log.config_digest)
        fut = client.submit(run_task, task, pure=False,
                            key=f"replay-{log.path.name}-{uuid.uuid4().hex[:8]}")
        futures[fut] = i
    return slots, futures


def run_fleet(client: Any, fleet: Fleet, inputs: Sequence[str | os.PathLike], *,
              out_dir: str | os.PathLike, fmt: str | None = None, strict: bool = False,
              force: bool = False,
              progress: Callable[[FleetProgress], None] | None = None) -> FleetRun:
    """Replay the fleet's logs found in ``inputs`` on ``client``'s cluster into ``out_dir``.

    Parameters
    ----------
    client : distributed.Client
        The cluster (:func:`tirevs.fleet.cluster.connect`); its workers must see the logs,
        the configurations and ``out_dir`` under the same paths.
    fleet : Fleet
        Configurations and name pattern (:func:`tirevs.fleet.fleetfile.load_fleet`).
    inputs : sequence of path
        Logs and folders of logs.
    out_dir : path
        The dataset's folder (created).
    fmt, strict
        As for :func:`tirevs.replay.replay`.
    force : bool
        Replay logs done before too.
    progress : callable, optional
        Called with a :class:`FleetProgress` after each finished task.

    Raises
    ------
    TirevsError
        No log found, a name that does not fit the fleet file, a log without configuration
        (all checked before any task).
    """
    from distributed import as_completed

    started = time.perf_counter()
    logs = fleet.match(inputs)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    index = _read_index(out)
    n = len(logs)
    like = LogTask(Path(), "", "", logs[0].config, "", out, fmt, strict, force)
    slots, futures = _submit(client, logs, out, index, like)
    counts = {"replayed": 0, "skipped": sum(s is not None for s in slots), "failed": 0}
    frames = 0

    def report() -> None:
        if progress is not None:
            progress(FleetProgress(n, counts["replayed"], counts["skipped"], counts["failed"],
                                   frames, time.perf_counter() - started))

    report()
    for fut in as_completed(list(futures)):
        i = futures.pop(fut)
        log = logs[i]
        if fut.status == "error":
            exc = fut.exception()
            slots[i] = TaskFailure(str(log.path), log.truck, log.day or "?",
                                   f"{type(exc).__name__}: {exc}")
            counts["failed"] += 1
        else:
            r: TaskResult = fut.result()
            slots[i] = r
            counts[r.status] += 1
            frames += r.frames if r.status == "replayed" else 0
            path = str(log.path.resolve())
            old = index.get(path, {}).get("key")
            if old and old != r.key:
                _drop_key(out, str(old))
            stat = _stat(log.path)
            if stat is not None:
                index[path] = {"size": stat[0], "mtime_ns": stat[1],
                               "config": log.config_digest, "key": r.key}
        fut.release()
        report()
    _write_index(out, index)
    try:
        (out / ".work").rmdir()  # the tasks' scratch folders, each removed by its task
    except OSError:
        pass
    return FleetRun(tuple(s for s in slots if isinstance(s, TaskResult)),
                    tuple(s for s in slots if isinstance(s, TaskFailure)),
                    time.perf_counter() - started,
                    len(client.nthreads()))
