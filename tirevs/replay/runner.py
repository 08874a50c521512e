"""Replaying logs: :func:`replay` checks every log, then replays each from a fresh engine, in
worker processes when there are several (results in the input order)."""

from __future__ import annotations

import gzip
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tirevs.config import ServiceConfig
from tirevs.errors import LogFormatError, TirevsError
from tirevs.logs import FORMATS, detect_format, open_log
from tirevs.replay.outputs import output_paths
from tirevs.replay.plot import require_matplotlib
from tirevs.replay.progress import ReplayProgress
from tirevs.replay.session import ReplayJob, ReplayOptions, replay_log
from tirevs.replay.summary import ReplaySummary

__all__ = ["exit_code", "replay"]


def replay(config: ServiceConfig, log_paths: Sequence[str | os.PathLike], *,
           out_dir: str | os.PathLike, fmt: str | None = None, strict: bool = False,
           merge_inputs: bool = False,
           progress: Callable[[ReplayProgress], None] | None = None,
           plot: str | os.PathLike | None = None, truth: str | os.PathLike | None = None,
           jobs: int | None = None) -> list[ReplaySummary]:
    """Replay logs through the engine; write the estimates CSV and the output log of each.

    Parameters
    ----------
    config : ServiceConfig
        Wheels, torque chain, estimator, outputs (as for ``tirevs run``).
    log_paths : sequence of path
        The logs, each replayed on its own from a fresh engine.
    out_dir : path
        Folder of the outputs (created).
    fmt : str, optional
        Force the log format (one of :data:`tirevs.logs.FORMATS`), else detected per file.
    strict : bool
        Stop at the first malformed line (:class:`~tirevs.errors.LogFormatError`).
    merge_inputs : bool
        Write the log's own frames into ``<stem>.tirevs.log`` too.
    progress : callable, optional
        Called with a :class:`ReplayProgress` about once per megabyte and at the end of each
        log (with several logs in parallel: only at the end of each).
    plot : path, optional
        PNG of the estimates against time (needs matplotlib); with several logs,
        ``<plot stem>-<log stem>.png`` beside it.
    truth : path, optional
        Ground-truth CSV (``timestamp`` on the log's clock, ``tire_location``,
        ``pressure_kpa``, ``temperature_degc``, ``radius_m``, ``crr``: the simulator's)
        overlaid on the plot.
    jobs : int, optional
        Worker processes for several logs (default: one per core, at most one per log);
        1 replays in this process.

    Returns
    -------
    list of ReplaySummary
        In the order of ``log_paths``.

    Raises
    ------
    LogFormatError
        A log cannot be opened or its format is unknown (checked for every log before any
        is replayed), or, with ``strict``, a malformed line.
    """
    paths = [Path(p) for p in log_paths]
    if not paths:
        raise TirevsError("no log to replay")
    if fmt is not None and fmt not in FORMATS:
        raise TirevsError(f"unknown log format {fmt!r} (known: {', '.join(FORMATS)})")
    for p in paths:
        open_log(p, fmt)  # fail early, naming the file, before any work
        if _is_empty(p, fmt):
            raise TirevsError(f"{p}: empty log, nothing to replay (no output written)")
    if plot is not None:
        require_matplotlib()
    outs = output_paths(paths, out_dir)
    plots: list[Path | None] = [None] * len(paths)
    if plot is not None:
        plot = Path(plot)
        if len(paths) == 1:
            plots = [plot]
        else:
            plots = [plot.with_name(f"{plot.stem}-{c.name[:-len('.estimates.csv')]}"
                                    f"{plot.suffix or '.png'}") for c, _ in outs]
    truth_path = Path(truth) if truth is not None else None
    options = ReplayOptions(fmt=fmt, strict=strict, merge_inputs=merge_inputs, truth=truth_path)
    n = len(paths)
    todo = [ReplayJob(p, c, o, pl, i, n)
            for i, (p, (c, o), pl) in enumerate(zip(paths, outs, plots))]
    workers = min(jobs or os.cpu_count() or 1, n)
    if workers <= 1:
        return [replay_log(config, job, options, progress) for job in todo]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(replay_log, config, job, options) for job in todo]
        results = []
        for i, fut in enumerate(futures):
            s = fut.result()
            if progress is not None:
                progress(ReplayProgress(s.log, i, n, s.frames, s.size_bytes, s.size_bytes,
                                        s.elapsed_s, done=True))
            results.append(s)
    return results


def _is_empty(path: Path, fmt: str | None) -> bool:
    """Whether the log holds no byte at all (once decompressed)."""
    _, compressed = detect_format(path, fmt)
    try:
        with (gzip.open(path, "rb") if compressed else open(path, "rb")) as f:
            return f.read(1) == b""
    except (OSError, EOFError) as exc:
        raise LogFormatError(f"{path}: cannot read: {exc}") from None


def exit_code(summaries: Sequence[ReplaySummary]) -> int:
    """0 if every log held configured inputs, else 1 (for the command line)."""
    return 0 if all(s.has_inputs for s in summaries) else 1
