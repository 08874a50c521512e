"""One simulated drive end to end: the truck of a service configuration driving a scenario,
its frames sent on a bus and/or written to a ``candump -L`` log, its ground truth to a CSV
(``tirevs simulate``)."""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
import types
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import can

from tirevs.config import ServiceConfig
from tirevs.errors import ConfigError
from tirevs.j1939.codec import Codec
from tirevs.j1939.ids import pgn_of
from tirevs.logs.candump import DEFAULT_EPOCH_S, CandumpWriter
from tirevs.sim.scenario import PressureEvent, Scenario
from tirevs.sim.sender import Frame, Playout, Sender
from tirevs.sim.traffic import BusSimulator
from tirevs.sim.truth import TruthCsvWriter
from tirevs.sim.vehicle import load_vehicle
from tirevs.sim.vehicle_traffic import VehicleSimulator


@dataclass(frozen=True, slots=True)
class SimulationSummary:
    """What :func:`run_simulation` produced.

    Attributes
    ----------
    simulated_s : float
        Simulated time covered [s] (the last frame's time stamp; less than the scenario's
        duration if stopped).
    wall_s : float
        Wall-clock time it took [s].
    frames : int
        Frames produced (each sent and/or written).
    frames_per_pgn : mapping of int to int
        Frames produced per PGN.
    sent : int
        Frames the bus accepted.
    send_errors : int
        Frames the bus refused (``can.CanError``), counted, not raised.
    written : int
        Lines written to the candump log.
    truth_rows : int
        Rows written to the truth CSV.
    stopped : bool
        True if the stop event ended the run early.
    log_path, truth_path : str or None
        The files written.
    """

    simulated_s: float
    wall_s: float
    frames: int
    frames_per_pgn: Mapping[int, int]
    sent: int
    send_errors: int
    written: int
    truth_rows: int
    stopped: bool
    log_path: str | None
    truth_path: str | None

    @property
    def frames_per_s(self) -> float:
        """Frames produced per second of wall-clock time."""
        return self.frames / self.wall_s if self.wall_s > 0 else math.inf


def run_simulation(
    config: ServiceConfig,
    scenario: Scenario,
    *,
    bus: can.BusABC | None = None,
    log_path: str | os.PathLike[str] | None = None,
    truth_path: str | os.PathLike[str] | None = None,
    realtime: bool = False,
    stop_event: threading.Event | None = None,
    progress: Callable[[float, float], object] | None = None,
    seed: int | None = None,
    background: bool = True,
    wheel_events: Mapping[int | str, Sequence[PressureEvent]] | None = None,
    channel: str = "can0",
    epoch_s: float = DEFAULT_EPOCH_S,
    scenario_dir: str | os.PathLike[str] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> SimulationSummary:
    """Simulate the truck of ``config`` driving ``scenario``: to a bus, a log, a truth CSV.

    One pass of :meth:`BusSimulator.frames`: each frame is sent on ``bus`` (if given) and
    written to the candump log (if given); the ground truth goes to ``truth_path``. A
    scenario with a ``vehicle`` (a truck file) simulates every tire of that truck instead
    (:class:`~tirevs.sim.vehicle_traffic.VehicleSimulator`, truth per tire): ``config``
    then gives only the DBC files.

    Parameters
    ----------
    config, scenario
        As :class:`BusSimulator`.
    bus : can.BusABC, optional
        Where to send; not shut down here.
    log_path : path, optional
        candump ``-L`` log to write (channel ``channel``, time stamps ``epoch_s + t``).
    truth_path : path, optional
        Ground-truth CSV to write (:data:`TRUTH_COLUMNS`, every 100 ms per wheel), time
        stamped like the log (``epoch_s + t``), so that it joins replay's estimates.
    realtime : bool
        Pace the frames at their own time stamps (sleeping on ``stop_event``).
    stop_event : threading.Event, optional
        Set to stop early; files written so far are closed properly.
    progress : callable, optional
        Called as ``progress(t_s, duration_s)`` about every simulated second.
    seed, background, wheel_events, scenario_dir
        As :class:`BusSimulator`.

    Returns
    -------
    SimulationSummary
    """
    stop = stop_event if stop_event is not None else threading.Event()
    sim: BusSimulator | VehicleSimulator
    truth_writer: type = TruthCsvWriter
    if scenario.vehicle:
        if wheel_events:
            raise ConfigError(f"scenario {scenario.name}: a whole truck takes its events "
                              "from the scenario's tire_events, not wheel_events")
        codec = Codec.from_files([config.resolve(p) for p in config.dbc.inputs],
                                 [config.resolve(p) for p in config.dbc.outputs])
        sim = VehicleSimulator(load_vehicle(scenario.vehicle), scenario, codec, seed=seed,
                               background=background, scenario_dir=scenario_dir)
        truth_writer = sim.truth_writer
    else:
        sim = BusSimulator(config, scenario, seed=seed, background=background,
                           wheel_events=wheel_events, scenario_dir=scenario_dir)
    start = clock()
    per_pgn: dict[int, int] = {}
    sender = Sender(bus, stop, clock, 0.1) if bus is not None else None
    playout = Playout(stop, realtime, clock)
    with contextlib.ExitStack() as files:
        log_out = truth_out = None
        if log_path is not None:
            log_out = files.enter_context(CandumpWriter(log_path, channel, epoch_s=epoch_s))
        if truth_path is not None:
            truth_out = files.enter_context(truth_writer(truth_path, epoch_s=epoch_s))
        frames = playout(sim.frames(on_truth=truth_out.write if truth_out is not None else None))
        last_t = 0.0
        for t_s, arbitration_id, data in _with_progress(frames, progress, sim.duration_s):
            if sender is not None:
                sender.send(t_s, arbitration_id, data)
            if log_out is not None:
                log_out.write(t_s, arbitration_id, data)
            pgn = pgn_of(arbitration_id)
            per_pgn[pgn] = per_pgn.get(pgn, 0) + 1
            last_t = t_s
    if progress is not None and not playout.stopped:
        progress(sim.duration_s, sim.duration_s)
    return SimulationSummary(
        simulated_s=last_t,
        wall_s=clock() - start,
        frames=sum(per_pgn.values()),
        frames_per_pgn=types.MappingProxyType(dict(sorted(per_pgn.items()))),
        sent=sender.sent if sender is not None else 0,
        send_errors=sender.errors if sender is not None else 0,
        written=log_out.count if log_out is not None else 0,
        truth_rows=truth_out.count if truth_out is not None else 0,
        stopped=playout.stopped,
        log_path=os.fspath(log_path) if log_path is not None else None,
        truth_path=os.fspath(truth_path) if truth_path is not None else None,
    )


def _with_progress(frames: Iterable[Frame], progress: Callable[[float, float], object] | None,
                   duration_s: float) -> Iterator[Frame]:
    """``frames``, calling ``progress(t_s, duration_s)`` about every simulated second."""
    if progress is None:
        yield from frames
        return
    next_progress = 0.0
    for frame in frames:
        yield frame
        if frame[0] >= next_progress:
            progress(frame[0], duration_s)
            next_progress += 1.0
