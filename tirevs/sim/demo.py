"""``tirevs demo``: the simulator and the daemon in one process on the virtual bus.

The bus simulator drives the paper's scenario (with its 20 % pressure drop) and sends its
traffic on a python-can ``virtual`` channel; the daemon (:class:`tirevs.daemon.service.Service`)
reads that channel, estimates every monitored tire and publishes its frames there. A third
bus on the same channel receives the published frames and decodes them with cantools from
the output DBC alone, which is what a truck's other ECUs would see. The live table puts
each wheel's published estimate beside the simulator's ground truth, with the warning state.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

import can

from tirevs.config import ServiceConfig
from tirevs.daemon.service import Service
from tirevs.engine.warning import EXTREME_UNDER, NO_WARNING, NOT_AVAILABLE, UNDER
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


class _Published:
    """Decodes what the daemon publishes (TIREVS_EST, TIRE1), from the DBC alone."""

    def __init__(self, dbc_paths: list[Path]) -> None:
        import cantools

        self.db = cantools.database.Database(frame_id_mask=0x03FFFF00)
        for p in dbc_paths:
            self.db.add_dbc_file(str(p))
        self.est: dict[int, dict] = {}
        self.valid: dict[int, tuple[float, dict]] = {}
        self.threshold: dict[int, int] = {}
        self.frames = 0

    def on_message(self, msg: can.Message) -> None:
        try:
            m = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            return
        self.frames += 1
        if m.name not in ("TIREVS_EST", "TIRE1"):
            return  # TIRE2, the address claim
        values = m.decode(bytes(msg.data), decode_choices=False)
        loc = int(values["TireLocation"])
        if m.name == "TIREVS_EST":
            self.est[loc] = values
            if int(values["EstimatorStatus"]) == 0:
                self.valid[loc] = (msg.timestamp, values)
        elif m.name == "TIRE1":
            self.threshold[loc] = int(values["TirePressureThresholdDetection"])


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "  n/a"


def run_demo(config: ServiceConfig, scenario: Scenario, *, speed: float = 10.0,
             out: TextIO | None = None, refresh_s: float = 0.5,
             stop_event: threading.Event | None = None,
             clock: Callable[[], float] = time.monotonic) -> DemoResult:
    """Run the demo; prints the live table to ``out`` (None: quiet).

    Parameters
    ----------
    speed : float
        Simulated seconds per wall-clock second (1 = real time). The daemon works on the
        frames' own time stamps, so any speed gives the same estimates.
    """
    stop = stop_event or threading.Event()
    channel = f"tirevs-demo-{os.getpid()}-{id(stop):x}"
    cfg = dataclasses.replace(config, bus=dataclasses.replace(config.bus, interface="virtual",
                                                              channel=channel))
    sim = BusSimulator(cfg, scenario)
    wheels = {w.location: w.name for w in cfg.wheels}
    truth: dict[int, TruthRow] = {}
    published = _Published([cfg.resolve(p) for p in cfg.dbc.outputs])
    service = Service(cfg)
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    watcher = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(watcher, [published.on_message])
    transitions: dict[str, list[tuple[float, int]]] = {n: [] for n in wheels.values()}
    tty = out is not None and hasattr(out, "isatty") and out.isatty()
    t_wall0 = clock()
    sim_t = 0.0
    lines_drawn = 0

    def on_truth(row: TruthRow) -> None:
        truth[row.location] = row

    def table() -> list[str]:
        head = (f"t = {sim_t:6.1f} s  {'wheel':<11} {'P est/true kPa':>17} "
                f"{'T est/true degC':>16} {'R est/true m':>17} {'C_rr est/true':>17}  warning")
        rows = [head]
        for loc, name in wheels.items():
            e = published.est.get(loc, {})
            tr = truth.get(loc)
            lvl = published.threshold.get(loc, NOT_AVAILABLE)
            status = int(e.get("EstimatorStatus", 3)) if e else 3
            ok = status == 0
            p = e.get("TirePressure", math.nan) if ok else math.nan
            t = e.get("TireTemperature", math.nan) if ok else math.nan
            r = e.get("EffectiveRadius", math.nan) if ok else math.nan
            c = e.get("RollingResistanceCoeff", math.nan) if ok else math.nan
            rows.append(
                f"{'':13}{name:<11} {_fmt(p, '8.1f')}/{_fmt(tr.pressure_kpa if tr else math.nan, '<8.1f')} "
                f"{_fmt(t, '7.2f')}/{_fmt(tr.temperature_degc if tr else math.nan, '<8.2f')} "
                f"{_fmt(r, '8.4f')}/{_fmt(tr.radius_m if tr else math.nan, '<8.4f')} "
                f"{_fmt(c, '8.5f')}/{_fmt(tr.crr if tr else math.nan, '<8.5f')}  "
                f"{LEVEL_NAMES.get(lvl, str(lvl))}")
        return rows

    def draw() -> None:
        nonlocal lines_drawn
        if out is None:
            return
        rows = table()
        if tty and lines_drawn:
            out.write(f"\x1b[{lines_drawn}F")
        out.write("\n".join(r + ("\x1b[K" if tty else "") for r in rows) + "\n")
        out.flush()
        lines_drawn = len(rows)

    last_level = {loc: NOT_AVAILABLE for loc in wheels}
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
            for loc, lvl in published.threshold.items():
                if lvl != last_level.get(loc) and loc in wheels:
                    if last_level.get(loc) != NOT_AVAILABLE or lvl != NO_WARNING:
                        transitions[wheels[loc]].append((t, lvl))
                    last_level[loc] = lvl
            if clock() - t_wall0 >= next_draw:
                next_draw += refresh_s
                draw()
        # let the daemon publish what the last frames caused (briefly: once the inputs
        # stop, its estimates rightly turn stale)
        stop.wait(0.05)
        draw()
    finally:
        service.stop()
        notifier.stop()
        sender.shutdown()
        watcher.shutdown()
    final = {}
    for loc, name in wheels.items():
        e, tr = published.valid.get(loc, (None, None))[1], truth.get(loc)
        if e and tr:
            final[name] = {
                "pressure_pct": 100 * (e["TirePressure"] - tr.pressure_kpa) / tr.pressure_kpa,
                "radius_pct": 100 * (e["EffectiveRadius"] - tr.radius_m) / tr.radius_m,
                "temperature_degc": e["TireTemperature"] - tr.temperature_degc}
    return DemoResult(sim_t, clock() - t_wall0, transitions, final, published.frames)
