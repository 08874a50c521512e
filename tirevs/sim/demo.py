"""``tirevs demo``: the simulator and the daemon in one process on the virtual bus.

The bus simulator drives the paper's scenario (with its 20 % pressure drop) and sends its
traffic on a python-can ``virtual`` channel; the daemon (:class:`tirevs.daemon.service.Service`)
reads that channel, estimates every monitored tire and publishes its frames there. A third
bus on the same channel receives the published frames and decodes them with the codec
(:meth:`tirevs.j1939.codec.Codec.decode_output`), as a truck's other ECUs would read them. The
live table puts each wheel's published estimate beside the simulator's ground truth, with
the warning state.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TextIO

import can

from tirevs.config import ServiceConfig
from tirevs.daemon.service import Service
from tirevs.engine.warning import EXTREME_UNDER, NO_WARNING, NOT_AVAILABLE, UNDER
from tirevs.j1939.codec import Codec, OutputFrame
from tirevs.j1939.ids import (
    GLOBAL_ADDRESS,
    PGN_ADDRESS_CLAIMED,
    PGN_TIRE1,
    PGN_TIRE2,
    PGN_TIREVS_EST,
    pgn_of,
)
from tirevs.sim.scenario import Scenario
from tirevs.sim.traffic import BusSimulator
from tirevs.sim.truth import TruthRow

LEVEL_NAMES = {NO_WARNING: "ok", UNDER: "UNDER-INFLATED", EXTREME_UNDER: "EXTREME",
               NOT_AVAILABLE: "n/a"}


@dataclass
class DemoResult:
    """What the demo saw: the warning transitions per wheel, the last errors."""

    simulated_s: float
    wall_s: float
    warnings: dict[str, list[tuple[float, int]]]
    final_errors: dict[str, dict[str, float]]
    frames_received: int

    def summary_lines(self) -> list[str]:
        """The summary printed after the table: the run, each wheel's warning transitions
        and final errors ("not published" for a quantity withheld at the end)."""
        lines = [f"simulated {self.simulated_s:.1f} s in {self.wall_s:.1f} s; "
                 f"{self.frames_received} frames published by the daemon"]
        for name, changes in self.warnings.items():
            text = ", ".join(f"{LEVEL_NAMES.get(lvl, lvl)} at {t:.1f} s" for t, lvl in changes)
            lines.append(f"  {name}: warning {text or 'never changed'}")
        for name, err in self.final_errors.items():
            parts = [(err["pressure_pct"], "pressure", "+.2f", "%"),
                     (err["radius_pct"], "radius", "+.3f", "%"),
                     (err["temperature_degc"], "temperature", "+.2f", "degC")]
            text = ", ".join(f"{q} {x:{spec}} {unit}" if math.isfinite(x)
                             else f"{q} not published" for x, q, spec, unit in parts)
            lines.append(f"  {name}: final error {text}")
        return lines


#: what the daemon publishes, as :func:`pgn_of` reads it: the messages of the output DBC
#: (the address claim is a PDU1 group, sent to the global address)
_PUBLISHED_PGNS = frozenset({PGN_TIRE1, PGN_TIRE2, PGN_TIREVS_EST,
                             PGN_ADDRESS_CLAIMED | GLOBAL_ADDRESS})


class _Published:
    """Decodes what the daemon publishes (TIREVS_EST, TIRE1) with the codec.

    The estimates are kept by location as the values of
    :meth:`~tirevs.j1939.codec.Codec.decode_output` (SI units).
    """

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.est: dict[int, Mapping[str, float]] = {}
        self.valid: dict[int, tuple[float, Mapping[str, float]]] = {}
        self.threshold: dict[int, int] = {}
        self.frames = 0

    def on_message(self, msg: can.Message) -> None:
        if pgn_of(msg.arbitration_id) not in _PUBLISHED_PGNS:
            return
        self.frames += 1
        out = self.codec.decode_output(msg.arbitration_id, bytes(msg.data), msg.timestamp)
        if not isinstance(out, OutputFrame) or out.pgn == PGN_TIRE2:
            return  # TIRE2, the address claim
        values = out.values
        loc = int(values["location"])
        if out.pgn == PGN_TIREVS_EST:
            self.est[loc] = values
            if int(values["status"]) == 0:
                self.valid[loc] = (msg.timestamp, values)
        else:
            self.threshold[loc] = int(values["threshold"])


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "  n/a"


class EventLines:
    """The last few log lines, shown in a fixed region below the live table.

    The command line hands the demo's log records here instead of to the terminal (where
    they would land in the middle of the table being redrawn). ``append`` may be called from
    any thread (a deque's append is atomic).
    """

    def __init__(self, maxlen: int = 5) -> None:
        self.maxlen = maxlen
        self._lines: collections.deque[str] = collections.deque(maxlen=maxlen)
        self.count = 0

    def append(self, text: str) -> None:
        for line in text.splitlines() or [""]:
            self._lines.append(line)
        self.count += 1

    def lines(self) -> list[str]:
        """The last ``maxlen`` lines, oldest first."""
        return list(self._lines)


class _LiveTable:
    """The live table: each wheel's published estimate beside the truth, redrawn in place
    on a terminal, with the last log lines (``events``) in a region of fixed height below
    it. On a terminal every line is cut to its width, so that none wraps and the redraw
    (cursor up by the lines drawn) lands where the table starts."""

    def __init__(self, out: TextIO | None, wheels: dict[int, str], published: _Published,
                 truth: dict[int, TruthRow], events: EventLines | None = None) -> None:
        self._out = out
        self._wheels = wheels
        self._published = published
        self._truth = truth
        self._events = events
        self._tty = out is not None and hasattr(out, "isatty") and out.isatty()
        self._lines_drawn = 0

    def rows(self, sim_t: float) -> list[str]:
        head = (f"t = {sim_t:6.1f} s  {'wheel':<11} {'P est/true kPa':>17} "
                f"{'T est/true degC':>16} {'R est/true m':>17} {'C_rr est/true':>17}  warning")
        rows = [head]
        for loc, name in self._wheels.items():
            e = self._published.est.get(loc, {})
            tr = self._truth.get(loc)
            lvl = self._published.threshold.get(loc, NOT_AVAILABLE)
            status = int(e.get("status", 3)) if e else 3
            ok = status == 0
            p = e.get("pressure_pa", math.nan) / 1000.0 if ok else math.nan  # [kPa]
            t = e.get("temperature_degc", math.nan) if ok else math.nan
            r = e.get("radius_m", math.nan) if ok else math.nan
            c = e.get("crr", math.nan) if ok else math.nan
            rows.append(
                f"{'':13}{name:<11} {_fmt(p, '8.1f')}/{_fmt(tr.pressure_kpa if tr else math.nan, '<8.1f')} "
                f"{_fmt(t, '7.2f')}/{_fmt(tr.temperature_degc if tr else math.nan, '<8.2f')} "
                f"{_fmt(r, '8.4f')}/{_fmt(tr.radius_m if tr else math.nan, '<8.4f')} "
                f"{_fmt(c, '8.5f')}/{_fmt(tr.crr if tr else math.nan, '<8.5f')}  "
                f"{LEVEL_NAMES.get(lvl, str(lvl))}")
        return rows

    def draw(self, sim_t: float) -> None:
        out = self._out
        if out is None:
            return
        rows = self.rows(sim_t)
        if self._events is not None:
            recent = self._events.lines()
            rows.append(f"log ({self._events.count} lines):" if recent else "log: nothing yet")
            rows += [f"  {line}" for line in recent]
            rows += [""] * (self._events.maxlen - len(recent))
        if self._tty:
            width = _terminal_width(out)
            rows = [r[:width - 1] + "\x1b[K" for r in rows]
            if self._lines_drawn:
                out.write(f"\x1b[{self._lines_drawn}F")
        out.write("\n".join(rows) + "\n")
        out.flush()
        self._lines_drawn = len(rows)


def _terminal_width(out: TextIO) -> int:
    try:
        return os.get_terminal_size(out.fileno()).columns or 80
    except (AttributeError, OSError, ValueError):
        return 80


def _final_errors(wheels: dict[int, str], published: _Published,
                  truth: dict[int, TruthRow]) -> dict[str, dict[str, float]]:
    """Each wheel's last valid published estimate against the truth at the end."""
    final = {}
    for loc, name in wheels.items():
        e, tr = published.valid.get(loc, (None, None))[1], truth.get(loc)
        if e and tr:
            final[name] = {
                "pressure_pct": 100 * (e["pressure_pa"] / 1000.0 - tr.pressure_kpa)
                / tr.pressure_kpa,
                "radius_pct": 100 * (e["radius_m"] - tr.radius_m) / tr.radius_m,
                "temperature_degc": e["temperature_degc"] - tr.temperature_degc}
    return final


def run_demo(config: ServiceConfig, scenario: Scenario, *, speed: float = 10.0,
             out: TextIO | None = None, refresh_s: float = 0.5,
             stop_event: threading.Event | None = None,
             clock: Callable[[], float] = time.monotonic,
             events: EventLines | None = None) -> DemoResult:
    """Run the demo; prints the live table to ``out`` (None: quiet).

    Parameters
    ----------
    speed : float
        Simulated seconds per wall-clock second (1 = real time). The daemon works on the
        frames' own time stamps, so any speed gives the same estimates.
    events : EventLines, optional
        Log lines to show below the table (the command line routes the log there while the
        table is redrawn on a terminal).
    """
    stop = stop_event or threading.Event()
    channel = f"tirevs-demo-{os.getpid()}-{id(stop):x}"
    cfg = dataclasses.replace(config, bus=dataclasses.replace(config.bus, interface="virtual",
                                                              channel=channel))
    sim = BusSimulator(cfg, scenario)
    wheels = {w.location: w.name for w in cfg.wheels}
    truth: dict[int, TruthRow] = {}
    published = _Published(sim.codec)
    table = _LiveTable(out, wheels, published, truth, events)
    service = Service(cfg)
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    watcher = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(watcher, [published.on_message])
    transitions: dict[str, list[tuple[float, int]]] = {n: [] for n in wheels.values()}
    t_wall0 = clock()
    sim_t = 0.0

    def on_truth(row: TruthRow) -> None:
        truth[row.location] = row

    last_level = {loc: NOT_AVAILABLE for loc in wheels}

    def on_reports(reports: tuple) -> None:
        # on the daemon's observer thread, at its bus time: what it published, when it
        # decided, however far this loop or the daemon falls behind the wall clock
        for r in reports:
            lvl = r.warning
            if lvl != last_level.get(r.location) and r.location in wheels:
                if last_level.get(r.location) != NOT_AVAILABLE or lvl != NO_WARNING:
                    transitions[wheels[r.location]].append((r.t_s, lvl))
                last_level[r.location] = lvl
    service.subscribe_reports(on_reports)
    service.start()
    try:
        next_draw = 0.0
        for t, arb, data in sim.frames(on_truth=on_truth):
            if stop.is_set():
                break
            sim_t = t
            wait = t / speed - (clock() - t_wall0)
            if wait > 0 and stop.wait(wait):
                break
            try:
                sender.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True,
                                        timestamp=t))
            except can.CanError:
                pass
            if clock() - t_wall0 >= next_draw:
                next_draw += refresh_s
                table.draw(sim_t)
        # let the daemon publish what the last frames caused (briefly: once the inputs
        # stop, its estimates rightly turn stale)
        stop.wait(0.05)
        table.draw(sim_t)
    finally:
        service.stop()
        notifier.stop()
        sender.shutdown()
        watcher.shutdown()
    return DemoResult(sim_t, clock() - t_wall0, transitions,
                      _final_errors(wheels, published, truth), published.frames)
