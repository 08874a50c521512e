"""End to end on python-can's virtual bus: simulator -> daemon -> frames decoded from the DBC.

The simulator sends the paper's drive (two driven rear wheels, HRW at 20 ms, CCVS1 at
100 ms, EEC1 at 20 ms, background traffic) on a virtual channel; the daemon runs as in
production (Notifier, queue, observer and publisher threads); a separate listener decodes
what the daemon published with cantools from dbc/tirevs-outputs.dbc alone.

Time: the sender keeps the simulation's time stamps (``preserve_timestamps``) and the daemon
works on the frames' own time, so the drive can be sent faster than real time.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from tirevs.config import load_service_config
from tirevs.daemon.service import Service
from tirevs.sim import BusSimulator, load_scenario

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
SCENARIOS = ROOT / "configs" / "scenarios"
#: simulated seconds per wall second: fast, yet well below what the daemon sustains
SPEED = 25.0


def drive(scenario_path, duration_s=None):
    cfg = load_service_config(CONFIG)
    channel = f"e2e-{uuid.uuid4().hex}"
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, channel=channel))
    sc = load_scenario(scenario_path)
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=duration_s)
    sim = BusSimulator(cfg, sc)
    truth = []
    db = cantools.database.Database(frame_id_mask=0x03FFFF00)
    db.add_dbc_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"))
    received = []
    daemon_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    listener = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            msg = listener.recv(timeout=0.1)
            if msg is None:
                continue
            try:
                m = db.get_message_by_frame_id(msg.arbitration_id)
            except KeyError:
                continue
            received.append((msg.timestamp, m.name, m.decode(bytes(msg.data),
                                                             decode_choices=False)))

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    service = Service(cfg, bus=daemon_bus)
    service.start()
    t0 = time.monotonic()
    try:
        for t, arb, data in sim.frames(on_truth=truth.append):
            wait = t / SPEED - (time.monotonic() - t0)
            if wait > 0:
                stop.wait(wait)
            sender.send(can.Message(timestamp=t, arbitration_id=arb, data=data,
                                    is_extended_id=True))
        stop.wait(0.2)
    finally:
        service.stop()
        stop.set()
        th.join(5)
        for b in (sender, listener, daemon_bus):
            b.shutdown()
    health = service.health()
    return truth, received, health


def series(truth, received, loc):
    est = [(t, d) for t, name, d in received if name == "TIREVS_EST"
           and d["TireLocation"] == loc and d["EstimatorStatus"] == 0]
    t = np.array([e[0] for e in est])
    tr = [r for r in truth if r.location == loc]
    tt = np.array([r.t_s for r in tr])
    return (t, np.array([e[1]["TirePressure"] for e in est]),
            np.array([e[1]["EffectiveRadius"] for e in est]),
            np.interp(t, tt, [r.pressure_kpa for r in tr]),
            np.interp(t, tt, [r.radius_m for r in tr]))


@pytest.mark.timeout(120)
def test_paper_drive_end_to_end():
    truth, received, health = drive(SCENARIOS / "paper-bus.yaml")
    assert health["queue_drops"] == 0 and health["send_errors"] == 0
    assert health["rejected"] == 0 and health["ignored"] > 0  # background traffic
    for loc in (0x10, 0x11):
        t, p, r, tp, tr = series(truth, received, loc)
        assert len(t) > 0.9 * 10 * 190  # ~10 Hz once started
        steady = (t > 10.0) & ((t < 89.5) | (t > 101.5))
        # pressure within 1 % of truth (every published sample) and radius within 0.1 %
        # (mean; single samples reach 0.15 %, see test_engine) in the steady state
        assert np.max(np.abs(p[steady] - tp[steady]) / tp[steady]) < 0.01
        assert np.mean(np.abs(r[steady] - tr[steady]) / tr[steady]) < 0.001
        levels = [(ts, d["TirePressureThresholdDetection"]) for ts, name, d in received
                  if name == "TIRE1" and d["TireLocation"] == loc]
        raised = [ts for ts, lvl in levels if lvl == 3]
        assert raised and 90.0 <= raised[0] <= 92.0, levels
        cleared = [ts for ts, lvl in levels if lvl == 2 and ts > raised[0]]
        assert cleared and 100.0 <= cleared[0] <= 102.5, levels


@pytest.mark.timeout(120)
def test_ten_minutes_at_nominal_pressure_never_warns():
    truth, received, health = drive(SCENARIOS / "nominal-10min.yaml")
    assert health["queue_drops"] == 0
    levels = [d["TirePressureThresholdDetection"] for _, name, d in received
              if name == "TIRE1"]
    assert len(levels) >= 2 * 59
    # no warning: 7 (not available) only before the first estimate, after the inputs end,
    # and where this process, sending at SPEED times real time, stalled for longer than
    # the stale time on a loaded machine (the daemon's clock runs on in real time)
    assert set(levels) <= {2, 7}
    # every 10 s per wheel over 600 s, each "no warning" but for those moments
    assert levels.count(2) >= 2 * 55, levels
