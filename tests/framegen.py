"""Input frames for tests, built with cantools from our DBC alone (independent of bussim).

Wheel speeds as the brake controller sends them (omega * 0.48 m * 3.6 km/h), vehicle speed,
engine percent torque (SPN 513 plus the 0.125 % SPN 4154) for configs/paper-truck-virtual.yaml's torque chain (2 N m per percent
with gear ratio 1.0), ETC2 gear ratio 1.0.
"""

from __future__ import annotations

import math
from pathlib import Path

import cantools

ROOT = Path(__file__).resolve().parent.parent
_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"))
HRW = _DB.get_message_by_name("HRW")
CCVS1 = _DB.get_message_by_name("CCVS1")
EEC1 = _DB.get_message_by_name("EEC1")
ETC2 = _DB.get_message_by_name("ETC2")
BRAKE_RADIUS_M = 0.48
NM_PER_PCT = 2.0


def frames_from_sim(r, *, hrw_every=1, slow_every=5, rear_left_na=None):
    """(t, id, data) in time order from a SimResult sampled at 20 ms.

    ``rear_left_na``: optional (t0, t1) during which HRW's rear-left speed is 0xFFFF.
    """
    out = []
    for k in range(0, len(r.t)):
        t = float(r.t[k])
        if k % hrw_every == 0:
            kmh = float(r.omega_meas[k]) * BRAKE_RADIUS_M * 3.6
            data = bytearray(HRW.encode({"FrontLeftWheelSpeed": 0, "FrontRightWheelSpeed": 0,
                                         "RearLeftWheelSpeed": kmh,
                                         "RearRightWheelSpeed": kmh}))
            if rear_left_na and rear_left_na[0] <= t < rear_left_na[1]:
                data[4:6] = b"\xff\xff"
            out.append((t, HRW.frame_id & 0x1FFFFFFF, bytes(data)))
        pct = max(-125.0, min(125.0, float(r.torque_meas[k]) / NM_PER_PCT))
        whole = math.floor(pct)
        frac = min(0.875, round((pct - whole) / 0.125) * 0.125)
        out.append((t + 0.001, EEC1.frame_id & 0x1FFFFFFF,
                    EEC1.encode({"ActualEnginePercentTorque": whole,
                                 "ActualEnginePercentTorqueHighRes": frac,
                                 "EngineSpeed": 1200})))
        if k % slow_every == 0:
            out.append((t + 0.002, CCVS1.frame_id & 0x1FFFFFFF,
                        CCVS1.encode({"WheelBasedVehicleSpeed": float(r.v_meas[k]) * 3.6})))
            out.append((t + 0.003, ETC2.frame_id & 0x1FFFFFFF,
                        ETC2.encode({"TransActualGearRatio": 1.0, "TransCurrentGear": 12})))
    out.sort(key=lambda f: f[0])
    return out


def steady_drive(kmh: float = 50.4):
    """(can.Message, period [s]) of a steady drive with all six input PGNs at their J1939
    periods: 50.4 km/h with 76 % torque holds the paper's truck (configs/paper-truck-virtual.yaml)."""
    import can

    def message(name: str, **signals: float) -> can.Message:
        msg = _DB.get_message_by_name(name)
        data = msg.encode({s.name: signals.get(s.name, 0) for s in msg.signals})
        return can.Message(arbitration_id=msg.frame_id & 0x1FFFFFFF, is_extended_id=True,
                           data=data)
    return [(message("HRW", FrontLeftWheelSpeed=kmh, FrontRightWheelSpeed=kmh,
                     RearLeftWheelSpeed=kmh, RearRightWheelSpeed=kmh), 0.02),
            (message("EEC1", ActualEnginePercentTorque=76.0, EngineSpeed=1200), 0.02),
            (message("CCVS1", WheelBasedVehicleSpeed=kmh), 0.1),
            (message("ETC2", TransActualGearRatio=1.0, TransCurrentGear=12), 0.1),
            (message("EBC2", FrontAxleSpeed=kmh), 0.1),
            (message("VDS", NavigationBasedVehicleSpeed=kmh), 1.0)]
