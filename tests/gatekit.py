"""Frames for the gating tests: a simulated paper drive (tests/framegen.py) with the context
messages of tirevs-context.dbc written by cantools, and a replay that records the reports."""

from __future__ import annotations

import dataclasses

import cantools
import numpy as np
from framegen import CCVS1, EEC1, ROOT, frames_from_sim

from tirevs.config import load_service_config
from tirevs.engine.engine import Engine

CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
_CTX = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-context.dbc"))
_IN = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"))
EBC1 = _CTX.get_message_by_name("EBC1")
ETC1 = _CTX.get_message_by_name("ETC1")
ERC1 = _CTX.get_message_by_name("ERC1")
EEC3 = _CTX.get_message_by_name("EEC3")
VDS = _IN.get_message_by_name("VDS")
ETC2 = _IN.get_message_by_name("ETC2")
CCVS1_CTX = _CTX.get_message_by_name("CCVS1_CONTEXT")
VDS_CTX = _CTX.get_message_by_name("VDS_CONTEXT")


def fid(msg) -> int:
    return msg.frame_id & 0x1FFFFFFF


def config(**changes):
    """configs/paper-truck-virtual.yaml with sections replaced (``gating={...}``...)."""
    cfg = load_service_config(CONFIG)
    out = {}
    for name, value in changes.items():
        cur = getattr(cfg, name)
        out[name] = dataclasses.replace(cur, **value) if isinstance(value, dict) else value
    return dataclasses.replace(cfg, **out)


def periodic(msg, period_s, t_end, signals, t0=0.0, phase=0.0137):
    """(t, id, data) of ``msg`` every ``period_s`` from ``t0`` with ``signals(t)``."""
    out = []
    n = int((t_end - t0) / period_s)
    for k in range(n):
        t = t0 + phase + k * period_s
        out.append((t, fid(msg), msg.encode(signals(t))))
    return out


def ebc1(on=lambda t: False, field="ABSActive", pedal=lambda t: 0.0):
    def signals(t):
        s = {"ASREngineControlActive": 0, "ASRBrakeControlActive": 0, "ABSActive": 0,
             "EBSBrakeSwitch": 0, "BrakePedalPosition": pedal(t)}
        if on(t):
            s[field] = 1
        return s
    return signals


def with_ccvs1_switches(frames, brake=lambda t: False, clutch=lambda t: False):
    """CCVS1 frames with SPN 597/598 set (bits 28-31 of the same frame as the speed)."""
    out = []
    for t, arb, data in frames:
        if arb == fid(CCVS1):
            b = bytearray(data)
            b[3] = (b[3] & 0x0F) | (1 if brake(t) else 0) << 4 | (1 if clutch(t) else 0) << 6
            data = bytes(b)
        out.append((t, arb, data))
    return out


def eec1_offset(frames, window, pct):
    """EEC1 frames reporting ``pct`` percent more torque than the wheels get in
    ``window`` (a brake, a retarder the engine does not know of)."""
    out = []
    for t, arb, data in frames:
        if arb == fid(EEC1) and window[0] <= t < window[1]:
            d = EEC1.decode(data)
            d["ActualEnginePercentTorque"] = min(125, d["ActualEnginePercentTorque"] + pct)
            data = EEC1.encode(d)
        out.append((t, arb, data))
    return out


def merged(*streams):
    out = [f for s in streams for f in s]
    out.sort(key=lambda f: f[0])
    return out


def replay(cfg, frames, every_s=0.1, location=0x10):
    """Feed the frames; per ``every_s`` the report of wheel ``location``: arrays t, reason
    (str), valid, the estimator's own (unchecked) temperature and pressure [kPa]; and the
    engine."""
    eng = Engine(cfg)
    rows = []
    nxt = every_s
    for t, arb, data in frames:
        while t >= nxt:
            for r in eng.report(nxt):
                if r.location == location:
                    rows.append((nxt, str(r.reason), r.valid, r.raw.temperature_degc,
                                 r.raw.pressure_pa / 1000.0))
            nxt += every_s
        eng.on_frame(arb, data, t)
        eng.poll(t)
    t, reason, valid, temp, p = zip(*rows)
    return (np.array(t), np.array(reason), np.array(valid), np.array(temp), np.array(p)), eng


def sim_frames(result):
    return frames_from_sim(result)



