"""Run the real daemon on python-can's virtual bus, inject faults, and measure the outcome.

One :class:`FaultRun` is one daemon (:class:`tirevs.daemon.service.Service`, opening its own bus
from the configuration, with its kernel-style receive filters) on a fresh virtual channel,
fed by a simulated truck (:class:`tirevs.sim.BusSimulator`: the paper's truck at 14 m/s,
both driven rear wheels monitored through HRW, background traffic of other ECUs) and watched
by a separate listener bus that decodes everything the daemon publishes
(:class:`~faults.outputs.OutputChecker`).

Time
----
The sender keeps the simulation's time stamps (``preserve_timestamps``), and so does the
daemon's bus (``bus.kwargs``), so that the daemon works on simulated bus time and its
outputs carry it: the drive runs ``speed`` times faster than real time. Where the daemon's
own clock matters (all inputs silent, the bus gone: its bus clock then advances with the
monotonic clock), the drive is paced in real time over a :class:`Window` with
``realtime=True``, so that simulated and real seconds agree there.

Fault hooks
-----------
``transform(run, t, arbitration_id, data)`` may replace each simulated frame by any frames
(:class:`Tx`), each saying which wheel inputs it validly carries; ``actions`` run at given
simulated times (arm a bus fault, rewrite the configuration and send SIGHUP). Windows name
the injected faults; the outcome excludes each from the "lost" count, plus ``settle_s``
after it (:data:`SETTLE_S` by default: a restarted estimator is valid again well within).

Outcome
-------
* **crash**: the service stopped itself (``failure``), or did not stop within 15 s.
* **bad published**: garbage values and self-contradicting frames (see ``outputs.py``):
  the "NaN published" count.
* **estimates lost while inputs were valid**: estimate periods (0.1 s) of a wheel in which
  every input of that wheel was valid and fresh (its last valid frame younger than half the
  daemon's stale bound) and the daemon published no valid estimate, whether it published
  "not available" or nothing. Not counted: the first :data:`STARTUP_S` of a run (address
  claim, estimator start), every fault window with its settling time, and the moments the
  sender or the daemon stalled outside them (:data:`STALL_S`; counted in ``stalls``).
* **recovery time**: for each window, the bus time from its end until every wheel that was
  not valid (or not published) during it publishes valid estimates again, at their rate
  for :data:`RECOVERED_S` without a gap (0 when none was affected).
* **non-finite state**: published reports of a running estimator with a non-finite state.
* **false warnings**: TIRE1 frames with an under-pressure warning outside the fault windows
  (the simulated tires never lose air).
"""

from __future__ import annotations

import bisect
import dataclasses
import functools
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
from can.interfaces.virtual import VirtualBus

from tirevs.config import ServiceConfig, load_service_config
from tirevs.daemon.service import Service
from tirevs.engine.engine import Engine
from tirevs.sim import BusSimulator, load_scenario

from .outputs import OutputChecker

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
SCENARIO = ROOT / "configs" / "scenarios" / "nominal-10min.yaml"
IN_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"),
                                    frame_id_mask=0x03FFFF00)
#: simulated seconds per wall second outside real-time windows
SPEED = 25.0
#: the start of a run that is not judged: address claim (0.25 s), estimator start
STARTUP_S = 3.0
#: default settling time [s of bus time] after a fault window, excluded from "lost"
SETTLE_S = 2.0
#: estimate period [s] of the configuration
EST_PERIOD_S = 0.1
#: recovered: valid estimates at their rate for this long [s of bus time]
RECOVERED_S = 2.0
#: the sender (this process) stalled if it sent nothing for this long [s of wall time], and
#: the daemon if its reports or frames came this much later than the pacing explains (see
#: FaultRun._rig_stalls). On a shared machine that is the test rig starved of CPU, not a
#: fault: such moments, and STALL_SETTLE_S after them, are not judged (and are counted)
STALL_S = 0.1
STALL_SETTLE_S = 1.0
#: an output belongs to the clock offset that puts its bus time this close [s] to the
#: simulated time at which it was received (0.4 s of wall time at SPEED: the recorder
#: thread may be that late; the clock steps of the suite are 30 s and more)
MAP_TOLERANCE_S = 10.0
#: the daemon's source address; the harness sends nothing from it
OUR_SA = 0x33
PGN_EST = 0xFF42  #: TIREVS_EST
OUTPUT_PGNS = frozenset({0xFEF4, 0xFC42, PGN_EST, 0xEE00})
STATUS_OK = 0

PGN_HRW, PGN_CCVS1, PGN_EEC1, PGN_ETC2 = 0xFE6E, 0xFEF1, 0xF004, 0xF005
#: the inputs a wheel's estimate needs: key -> (PGN, stale bound of the daemon [s])
_MULT = 10.0  # service.stale_multiple of the configuration


def _period(name: str) -> float:
    return IN_DB.get_message_by_name(name).cycle_time / 1000.0


INPUTS = {"HRW.rear_left": (PGN_HRW, _MULT * _period("HRW")),
          "HRW.rear_right": (PGN_HRW, _MULT * _period("HRW")),
          "CCVS1": (PGN_CCVS1, _MULT * _period("CCVS1")),
          "EEC1": (PGN_EEC1, _MULT * _period("EEC1")),
          "ETC2": (PGN_ETC2, _MULT * _period("ETC2"))}
#: which inputs each monitored wheel (location) needs
WHEEL_INPUTS = {0x10: ("HRW.rear_left", "CCVS1", "EEC1", "ETC2"),
                0x11: ("HRW.rear_right", "CCVS1", "EEC1", "ETC2")}
_PGN_KEYS = {PGN_HRW: ("HRW.rear_left", "HRW.rear_right"), PGN_CCVS1: ("CCVS1",),
             PGN_EEC1: ("EEC1",), PGN_ETC2: ("ETC2",)}
#: HRW bytes of each monitored wheel (SPN 1594 rear left at bit 32, 1595 rear right at 48)
HRW_BYTES = {"HRW.rear_left": slice(4, 6), "HRW.rear_right": slice(6, 8)}


def pgn_of(arbitration_id: int) -> int:
    """The PGN of a 29-bit identifier (PDU2 and PDU1 with the destination cleared)."""
    pgn = arbitration_id >> 8 & 0x3FFFF
    return pgn if (pgn >> 8 & 0xFF) >= 0xF0 else pgn & 0x3FF00


def valid_keys(arbitration_id: int, data: bytes) -> tuple[str, ...]:
    """The wheel inputs a clean frame carries (an HRW field of 0xFFFF carries nothing)."""
    keys = _PGN_KEYS.get(pgn_of(arbitration_id), ())
    if pgn_of(arbitration_id) == PGN_HRW:
        keys = tuple(k for k in keys if data[HRW_BYTES[k]][1] < 0xFB)
    return keys


@dataclass(frozen=True)
class Tx:
    """A frame the harness sends, and which wheel inputs it validly carries."""

    msg: can.Message
    valid: tuple[str, ...] = ()


@dataclass(frozen=True)
class Window:
    """An injected fault over ``[start_s, end_s)`` of simulated time.

    ``wheels``: the wheels it may affect (None: all), excluded from "lost" over the window
    and ``settle_s`` after it; ``inputs``: the wheel inputs it takes away, for the time to
    stale; ``realtime``: pace the drive in real time over the window and
    ``realtime_after_s`` after it (where the daemon's own clock matters: silence, a bus that
    is gone and the back-off of its reopening).
    """

    label: str
    start_s: float
    end_s: float
    settle_s: float = SETTLE_S
    realtime: bool = False
    realtime_after_s: float = 0.0
    wheels: tuple[int, ...] | None = None
    inputs: tuple[str, ...] = ()

    def covers(self, loc: int) -> bool:
        return self.wheels is None or loc in self.wheels


@dataclass
class WindowResult:
    label: str
    affected: tuple[str, ...]  #: wheels not valid at some time in the window
    recovery_s: float | None  #: None: an affected wheel never recovered
    stale_after_s: float | None = None  #: from the last valid input to the first not valid
    reasons: tuple[str, ...] = ()  #: why the daemon said "not valid" during the window


@dataclass
class Outcome:
    """What one run measured (see the module docstring)."""

    fault: str
    injected: str
    crashed: bool
    failure: str | None
    bad_published: int
    lost: int
    checked: int
    windows: list[WindowResult]
    health: dict
    nonfinite_state: int
    published: dict
    examples: list[str]
    duration_s: float
    wall_s: float
    wild_time: int = 0  #: outputs whose bus time no known clock offset explains
    #: TIRE1 frames with an under-pressure warning outside the fault windows (the simulated
    #: tires never lose air, so every one is a false alarm a fault left behind)
    false_warnings: int = 0
    notes: list[str] = field(default_factory=list)
    counts: dict = field(default_factory=dict)  #: what the scenario injected, by kind
    #: (wheel, simulated time, what the daemon said) where each gap of lost estimates
    #: began, for the message
    lost_at: list[tuple[str, float, str]] = field(default_factory=list)
    #: simulated time ranges in which the sender stalled (not judged, see STALL_S)
    stalls: list[tuple[float, float]] = field(default_factory=list)

    @property
    def recovery_s(self) -> float | None:
        vals = [w.recovery_s for w in self.windows]
        if any(v is None for v in vals):
            return None
        return max(vals, default=0.0)

    def summary(self) -> str:
        h = {k: v for k, v in self.health.items() if k != "wheels" and v}
        return (f"{self.fault}: crash {self.crashed} ({self.failure}), bad "
                f"{self.bad_published} {self.examples[:3]}, lost {self.lost}/{self.checked}, "
                f"wild {self.wild_time}, nonfinite {self.nonfinite_state}, false warnings "
                f"{self.false_warnings}, lost at {self.lost_at[:5]}, sender stalls "
                f"{self.stalls[:5]}, windows "
                f"{self.windows}, notes {self.notes}, health {h}")


@functools.cache
def warm_up() -> None:
    """Compile the estimators' kernels once per process, before a daemon needs them.

    The engine's multi-wheel kernel is compiled by numba at its first call (0.3-0.6 s); in a
    daemon that is the first frame, and the backlog it leaves looks like stale inputs to a
    drive that runs 25 times faster than real time.
    """
    cfg = load_service_config(CONFIG)
    sc = dataclasses.replace(load_scenario(SCENARIO), duration_s=0.5)
    engine = Engine(cfg)
    for t, arb, data in BusSimulator(cfg, sc, background=False).frames():
        engine.on_frame(arb, data, t)
        engine.poll(t)


def make_config(channel: str, *, source: Path = CONFIG, tire_period_s: float = 2.0,
                **service: Any) -> ServiceConfig:
    """The paper truck on a fresh virtual channel, keeping the frames' time stamps."""
    cfg = load_service_config(source)
    bus = dataclasses.replace(cfg.bus, interface="virtual", channel=channel,
                              kwargs={**cfg.bus.kwargs, "preserve_timestamps": True})
    return dataclasses.replace(
        cfg, bus=bus, output=dataclasses.replace(cfg.output, tire_period_s=tire_period_s),
        service=dataclasses.replace(cfg.service, **service))


def new_channel() -> str:
    return f"faults-{uuid.uuid4().hex[:12]}"


class Recorder:
    """A listener bus that keeps every frame the daemon publishes (by source address)."""

    def __init__(self, channel: str) -> None:
        # only the daemon's frames come through (python-can filters in recv, so the sender's
        # traffic still costs a little here)
        self.bus = VirtualBus(channel=channel, can_filters=[
            {"can_id": OUR_SA, "can_mask": 0xFF, "extended": True}])
        self.frames: list[tuple[float, int, bytes, float]] = []  # t, id, data, mono at rx
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"fault-recorder {channel}")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None or not msg.is_extended_id:
                continue
            if msg.arbitration_id & 0xFF == OUR_SA and pgn_of(msg.arbitration_id) in OUTPUT_PGNS:
                self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data),
                                    time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.shutdown()


class FaultRun:
    """One daemon, one simulated drive, some faults; :meth:`run` returns the outcome.

    Parameters
    ----------
    fault, injected : str
        The table's first two columns.
    duration_s : float
        Simulated drive [s].
    windows : sequence of Window
        The injected faults (excluded from "lost", recovery measured after each).
    transform : callable, optional
        ``transform(run, t, arbitration_id, data) -> iterable of Tx`` or None (send the
        frame as it is).
    actions : sequence of (float, callable)
        ``action(run)`` called once the drive reaches simulated time ``t``.
    service : dict
        Overrides of ``service.*`` in the configuration.
    config : ServiceConfig, optional
        Instead of :func:`make_config` (its bus channel is used).
    scenario_start_s : float
        Skip the drive's first seconds (a restarted daemon joins a drive in progress).
    time_offsets : sequence of float
        Offsets [s] the transform adds to time stamps (a clock that steps); outputs are
        mapped back to simulated time with the one that fits.
    periods : sequence of (float, float)
        ``(from simulated time, estimate period [s])``, for a run that changes the rate.
    """

    def __init__(self, fault: str, injected: str, *, duration_s: float = 30.0,
                 windows: Sequence[Window] = (),
                 transform: Callable[["FaultRun", float, int, bytes], Iterable[Tx] | None]
                 | None = None,
                 actions: Sequence[tuple[float, Callable[["FaultRun"], None]]] = (),
                 speed: float = SPEED, service: dict | None = None,
                 config: ServiceConfig | None = None, scenario_start_s: float = 0.0,
                 startup_s: float = STARTUP_S, background: bool = True,
                 time_offsets: Sequence[float] = (0.0,),
                 periods: Sequence[tuple[float, float]] = ((0.0, EST_PERIOD_S),),
                 on_service: Callable[[Service], None] | None = None) -> None:
        self.fault, self.injected = fault, injected
        self.duration_s = duration_s
        self.windows = list(windows)
        self.transform = transform
        self.actions = sorted(actions, key=lambda a: a[0])
        self.speed = speed
        self.channel = config.bus.channel if config is not None else new_channel()
        self.config = config or make_config(self.channel, **(service or {}))
        self.scenario_start_s = scenario_start_s
        self.startup_s = startup_s
        self.background = background
        self.time_offsets = tuple(time_offsets)
        self.periods = sorted(periods)
        self.on_service = on_service
        self.sender = VirtualBus(channel=self.channel, preserve_timestamps=True)
        self.t_now = 0.0  #: simulated time of the frame being sent
        self.sent = 0
        self.service: Service | None = None
        #: (bus time, location, valid, reason, estimate values) of every published report
        self.reports: list[tuple[float, int, bool, str, tuple[float, ...]]] = []
        self._valid_times: dict[str, list[float]] = {k: [] for k in INPUTS}
        self._pace: list[tuple[float, float]] = []  # (mono, simulated time) as sent
        self._stalls: list[tuple[float, float]] = []  # simulated time ranges, see STALL_S
        self._report_mono: list[tuple[float, float]] = []  # (bus time, mono) per report call
        #: (bus time, id, data, mono at receipt) of every frame the daemon published
        self.output_frames: list[tuple[float, int, bytes, float]] = []
        self.notes: list[str] = []

    # ------------------------------------------------------------------ sending
    def send(self, msg: can.Message, valid: Iterable[str] = ()) -> None:
        """Send one frame now; ``valid`` lists the wheel inputs it validly carries (at the
        current simulated time)."""
        self.sender.send(msg)
        self.sent += 1
        for key in valid:
            self._valid_times[key].append(self.t_now)

    def clean(self, t: float, arb: int, data: bytes) -> Tx:
        """The simulated frame as it is."""
        return Tx(can.Message(timestamp=t, arbitration_id=arb, data=data, is_extended_id=True),
                  valid_keys(arb, data))

    def _wall_offset(self, t: float) -> float:
        """Wall time [s] at which simulated time ``t`` is due, from the start."""
        wall = t / self.speed
        for w in self.windows:
            if w.realtime:
                a, b = w.start_s, w.end_s + w.realtime_after_s
                overlap = max(0.0, min(t, b) - a)
                wall += overlap * (1.0 - 1.0 / self.speed)
        return wall

    def _record_reports(self, reports) -> None:
        if reports:
            self._report_mono.append((reports[0].t_s, time.monotonic()))
        for r in reports:
            e = r.raw  # the estimator's own, every quantity (published: r.estimate)
            self.reports.append((r.t_s, r.location, r.valid, r.reason,
                                 (e.v_mps, e.omega_radps, e.temperature_degc, e.pressure_pa,
                                  e.radius_m, e.crr)))

    def run(self) -> Outcome:
        warm_up()
        sc = load_scenario(SCENARIO)
        sc = dataclasses.replace(sc, duration_s=self.scenario_start_s + self.duration_s)
        sim = BusSimulator(self.config, sc, background=self.background)
        recorder = Recorder(self.channel)
        svc = Service(self.config)
        self.service = svc
        if self.on_service is not None:
            self.on_service(svc)
        svc.subscribe_reports(self._record_reports)
        wait = threading.Event()
        actions = list(self.actions)
        stopped = False
        wall0 = time.monotonic()
        try:
            svc.start()
            first = True
            for t, arb, data in sim.frames():
                if t < self.scenario_start_s:
                    continue
                if first:  # the drive (joined at scenario_start_s) begins now
                    first, wall0 = False, time.monotonic()
                self.t_now = t
                while actions and actions[0][0] <= t:
                    actions.pop(0)[1](self)
                delay = wall0 + self._wall_offset(t - self.scenario_start_s) - time.monotonic()
                if delay > 0.002:
                    wait.wait(delay)
                now = time.monotonic()
                if self._pace and now - self._pace[-1][0] > STALL_S:
                    self._stalls.append((self._pace[-1][1], t))
                self._pace.append((now, t))
                out = self.transform(self, t, arb, data) if self.transform is not None \
                    else None
                for tx in (out if out is not None else (self.clean(t, arb, data),)):
                    self.send(tx.msg, tx.valid)
            for _, action in actions:
                action(self)
            # let the last estimates out: one estimate period and a tick, in wall time
            wait.wait(0.3)
        finally:
            stopped = svc.stop(15.0)
            recorder.close()
            self.sender.shutdown()
        self.output_frames = recorder.frames
        return self._outcome(svc, stopped, recorder.frames, time.monotonic() - wall0)

    # ------------------------------------------------------------------ outcome
    def _sim_time(self, t_bus: float, mono: float, pace_mono, pace_sim) -> float | None:
        """The simulated time of an output: its bus time less the clock offset that puts it
        within :data:`MAP_TOLERANCE_S` of the simulated time when it was received."""
        approx = float(np.interp(mono, pace_mono, pace_sim))
        for off in self.time_offsets:
            if abs(t_bus - off - approx) < MAP_TOLERANCE_S:
                return t_bus - off
        return None

    def _rig_stalls(self, frames) -> None:
        """Add to the stalls the moments the daemon ran more than :data:`STALL_S` of wall
        time behind the sender: a report of its observer, or a frame its publisher sent, at
        bus time ``t`` came that long after the sender had sent simulated time ``t``. At
        SPEED times real time that is the rig overloading the process (or the machine
        starving it), not a fault: a late observer extrapolates its bus clock in real time
        from the last frame it processed, so its inputs look stale; a late publisher finds
        its send queue (sized for seconds of real-time output) full and drops frames."""
        if not self._pace:
            return
        pace_mono = np.array([m for m, _ in self._pace])
        pace_sim = np.array([t for _, t in self._pace])
        stamps = sorted([(t_bus, mono) for t_bus, mono in self._report_mono]
                        + [(t_bus, mono) for t_bus, arb, _, mono in frames
                           if pgn_of(arb) == PGN_EST], key=lambda x: x[1])
        behind: list[float] = []
        for t_bus, mono in stamps:
            t = self._sim_time(t_bus, mono, pace_mono, pace_sim)
            if t is None or t > pace_sim[-1] or self._in_window(t):
                # a wild clock; after the drive (the daemon goes on alone); or a fault,
                # whose late frames (a send retried) are the fault's, not the rig's
                continue
            late = mono - float(np.interp(t, pace_sim, pace_mono))
            if late > STALL_S:
                behind.append(t)
            elif behind:
                self._stalls.append((min(behind) - 0.5, max(behind)))
                behind = []
        if behind:
            self._stalls.append((min(behind) - 0.5, max(behind)))

    def _outcome(self, svc: Service, stopped: bool, frames, wall: float) -> Outcome:
        self._rig_stalls(frames)
        checker = OutputChecker()
        est: dict[int, list[tuple[float, bool]]] = {loc: [] for loc in WHEEL_INPUTS}
        pace_mono = np.array([m for m, _ in self._pace] or [0.0])
        pace_sim = np.array([t for _, t in self._pace] or [0.0])
        wild = false_warnings = 0
        for t_bus, arb, data, mono in frames:
            d = checker.check(arb, data)
            if d is None or d.name not in ("TIREVS_EST", "TIRE1"):
                continue
            t = self._sim_time(t_bus, mono, pace_mono, pace_sim)
            if t is None:
                wild += 1
                continue
            if d.name == "TIRE1":
                if d.values["TirePressureThresholdDetection"] in (3, 4) and not any(
                        w.start_s <= t < w.end_s + w.settle_s for w in self.windows):
                    false_warnings += 1
                continue
            loc = int(d.values["TireLocation"])
            if loc in est:
                est[loc].append((t, d.values["EstimatorStatus"] == STATUS_OK))
        t0, t_end = self.scenario_start_s, self.t_now
        lost = checked = 0
        lost_at: list[tuple[str, float, str]] = []
        for loc, series in est.items():
            series.sort()
            ok_times = [t for t, ok in series if ok]
            for a, b in self._judged_intervals(loc, t0 + self.startup_s, t_end - 0.5):
                for (ta, period), (tb, _) in zip(self.periods,
                                                 self.periods[1:] + [(math.inf, 0.0)]):
                    lo, hi = max(a, ta), min(b, tb)
                    if hi - lo > period:
                        n_lost, n_periods, at = _lost_periods(ok_times, lo, hi, period)
                        lost += n_lost
                        checked += n_periods
                        lost_at.extend((f"{loc:#04x}", round(t, 2), self._why(loc, t))
                                       for t in at)
        results = [self._window_result(w, est) for w in self.windows]
        nonfinite = sum(1 for t, loc, valid, reason, x in self.reports
                        if reason not in ("waiting for inputs", "diverged (reset)")
                        and not all(math.isfinite(v) for v in x))
        health = svc.health()
        crashed = svc.failure is not None or not stopped
        return Outcome(self.fault, self.injected, crashed, svc.failure, checker.bad, lost,
                       checked, results, health, nonfinite, dict(checker.frames),
                       checker.examples, t_end - t0, wall, wild, false_warnings, self.notes,
                       lost_at=lost_at, stalls=[s for s in self._stalls
                                                if not self._in_window(s[0])])

    def _judged_intervals(self, loc: int, start: float, end: float) -> list[tuple[float, float]]:
        """Where wheel ``loc``'s inputs were valid and fresh, outside the fault windows."""
        if end <= start:
            return []
        grid = np.arange(start, end, 0.01)
        ok = np.ones(grid.size, dtype=bool)
        for key in WHEEL_INPUTS[loc]:
            times = np.asarray(self._valid_times[key])
            if times.size == 0:
                return []
            times.sort()
            i = np.searchsorted(times, grid, side="right") - 1
            last = np.where(i >= 0, times[np.clip(i, 0, None)], -np.inf)
            ok &= grid - last <= 0.5 * INPUTS[key][1]
        for w in self.windows:
            if w.covers(loc):
                ok &= ~((grid >= w.start_s) & (grid < w.end_s + w.settle_s))
        for a, b in self._stalls:
            ok &= ~((grid >= a) & (grid < b + STALL_SETTLE_S))
        out = []
        edges = np.flatnonzero(np.diff(np.concatenate(([0], ok.view(np.int8), [0]))))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 2:
                out.append((float(grid[a]), float(grid[b - 1])))
        return out

    def _window_result(self, w: Window, est: dict[int, list[tuple[float, bool]]]
                       ) -> WindowResult:
        affected, recovery, stale_after = [], 0.0, None
        for loc, series in est.items():
            if not w.covers(loc):
                continue
            during = [(t, ok) for t, ok in series if w.start_s <= t < w.end_s + w.settle_s]
            # affected: published as not valid, or not published (a gap of valid estimates)
            ok_times = [w.start_s - EST_PERIOD_S] + [t for t, ok in during if ok] + [
                w.end_s + w.settle_s]
            gap = max(b - a for a, b in zip(ok_times, ok_times[1:]))
            if all(ok for _, ok in during) and gap < 2.5 * EST_PERIOD_S:
                continue
            affected.append(f"{loc:#04x}")
            if w.inputs:
                last_valid = max(self._last_valid_before(k, w.end_s) for k in w.inputs
                                 if k in WHEEL_INPUTS[loc]) if any(
                    k in WHEEL_INPUTS[loc] for k in w.inputs) else w.start_s
                first_bad = next((t for t, ok in during if not ok and t >= last_valid), None)
                if first_bad is not None:
                    s = first_bad - last_valid
                    stale_after = s if stale_after is None else max(stale_after, s)
            first_ok = next((t for t, ok in series if t >= w.end_s and ok
                             and _steady(series, t, RECOVERED_S)), None)
            if first_ok is None:
                return WindowResult(w.label, tuple(affected), None, stale_after,
                                    self._reasons(w))
            recovery = max(recovery, first_ok - w.end_s)
        return WindowResult(w.label, tuple(affected), recovery, stale_after, self._reasons(w))

    def _why(self, loc: int, t: float) -> str:
        """The daemon's reports of wheel ``loc`` in the 0.3 s after ``t``."""
        said = {reason if not valid else "valid" for t2, loc2, valid, reason, _ in self.reports
                if loc2 == loc and t <= t2 < t + 0.3}
        return ", ".join(sorted(said)) or "no report"

    def _in_window(self, t: float) -> bool:
        return any(w.start_s <= t < w.end_s + w.settle_s for w in self.windows)

    def _reasons(self, w: Window) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for t, loc, valid, reason, _ in self.reports:
            if w.start_s <= t < w.end_s + w.settle_s and not valid and w.covers(loc):
                seen.setdefault(reason)
        return tuple(seen)

    def _last_valid_before(self, key: str, t: float) -> float:
        times = self._valid_times[key]
        i = bisect.bisect_left(times, t)
        return times[i - 1] if i else -math.inf

    # ------------------------------------------------------------------ helpers for faults
    def valid_until(self, key: str) -> float:
        """The simulated time of the last valid frame of input ``key`` sent so far."""
        times = self._valid_times[key]
        return times[-1] if times else -math.inf


def _steady(series: Sequence[tuple[float, bool]], t: float, span_s: float) -> bool:
    """Recovered at ``t``: valid estimates at the estimate rate over the next ``span_s``
    (none not valid, no gap of more than two periods)."""
    window = [(t2, ok) for t2, ok in series if t <= t2 <= t + span_s]
    if not all(ok for _, ok in window):
        return False
    points = [t] + [t2 for t2, _ in window] + [t + span_s]
    return max(b - a for a, b in zip(points, points[1:])) < 2.5 * EST_PERIOD_S


def _lost_periods(ok_times: Sequence[float], a: float, b: float, period: float
                  ) -> tuple[int, int, list[float]]:
    """(estimate periods without a valid estimate, estimate periods, where each gap began)
    over ``[a, b]``."""
    i = bisect.bisect_left(ok_times, a)
    j = bisect.bisect_right(ok_times, b)
    points = [a, *ok_times[i:j], b]
    lost, at = 0, []
    for p, q in zip(points, points[1:]):
        n = round((q - p) / period) - 1
        if n > 0:
            lost += n
            at.append(p)
    return lost, max(1, round((b - a) / period)), at


def quiet_logs() -> None:
    """Fault runs log plenty on purpose: keep it off the console (the scenarios' own
    handlers still see every record)."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(logging.NullHandler())
