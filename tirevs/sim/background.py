"""The other ECUs' traffic on a simulated truck (``background=True``): EEC2, ET1, LFE, AMB,
two DM1, TSC1 and three proprietary messages at their usual rates, none of them an input or
output PGN of tirevs."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from tirevs.j1939.ids import (
    PGN_CCVS1,
    PGN_EBC2,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_TIRE1,
    PGN_TIRE2,
    PGN_TIREVS_EST,
    PGN_VDS,
    j1939_id,
    pgn_of,
)


@dataclass(frozen=True, slots=True)
class BackgroundContext:
    """What a background message's data may depend on: its time [s] and own frame counter,
    vehicle speed [m/s], engine torque [%], power [kW] and ambient temperature [degC]."""

    t_s: float
    k: int  # the message's own frame counter
    v_mps: float
    torque_pct: float
    power_kw: float
    ambient_degc: float


@dataclass(frozen=True, slots=True)
class BackgroundMessage:
    """One message of the unrelated traffic: identifier, period [s], first time [s], data."""

    name: str
    arbitration_id: int
    period_s: float
    phase_s: float
    payload: Callable[[BackgroundContext], bytes]

    @property
    def pgn(self) -> int:
        return pgn_of(self.arbitration_id)


def _u16(raw: float) -> list[int]:
    r = max(0, min(0xFAFF, round(raw)))
    return [r & 0xFF, r >> 8]


def _u8(raw: float) -> int:
    return max(0, min(0xFA, round(raw)))


def _pedal_pct(c: BackgroundContext) -> float:
    return min(max(c.torque_pct, 0.0), 100.0)


def _eec2(c: BackgroundContext) -> bytes:
    # SPN 558 low idle switch (bit 1) on when the pedal is released; kickdown, road speed limit
    # passive; SPN 91 pedal 0.4 %/bit; SPN 92 load 1 %/bit; SPN 3357 max torque 0.4 %/bit.
    pedal = _pedal_pct(c)
    status = 0xF0 | (0b01 if pedal < 1.0 else 0b00)
    return bytes([status, _u8(pedal / 0.4), _u8(max(c.torque_pct, 0.0)), 0xFF, 0xFF, 0xFF,
                  250, 0xFF])


def _et1(c: BackgroundContext) -> bytes:
    # coolant, fuel (1 degC/bit, -40), oil (0.03125 degC/bit, -273), intercooler; a warm engine
    oil = (93.0 + 2.0 * math.sin(2 * math.pi * c.t_s / 600.0) + 273.0) * 32.0
    return bytes([85 + 40, 45 + 40, *_u16(oil), 0xFF, 0xFF, 38 + 40, 0xFF])


def _lfe(c: BackgroundContext) -> bytes:
    # SPN 183 fuel rate 0.05 L/h, SPN 184 instantaneous economy 1/512 km/L, SPN 185 average
    # economy, SPN 51 throttle 0.4 %/bit; about 0.24 L per kWh plus idle.
    fuel_lph = 1.5 + 0.24 * max(c.power_kw, 0.0)
    economy = min(c.v_mps * 3.6 / fuel_lph, 125.0)
    return bytes([*_u16(fuel_lph / 0.05), *_u16(economy * 512), *_u16(3.1 * 512),
                  _u8(_pedal_pct(c) / 0.4), 0xFF])


def _amb(c: BackgroundContext) -> bytes:
    # SPN 108 barometric 0.5 kPa/bit; SPN 170 cab, SPN 171 ambient (0.03125 degC/bit, -273);
    # SPN 172 air inlet (1 degC/bit, -40); SPN 79 road surface not available.
    cab = (21.0 + 273.0) * 32
    ambient = (c.ambient_degc + 273.0) * 32
    return bytes([_u8(101.3 / 0.5), *_u16(cab), *_u16(ambient), _u8(c.ambient_degc + 10.0 + 40.0),
                  0xFF, 0xFF])


def _dm1_no_fault(c: BackgroundContext) -> bytes:
    # J1939-73 with no active fault: lamps off, flash not available, SPN 0 FMI 0 OC 0.
    return bytes([0x00, 0xFF, 0x00, 0x00, 0x00, 0x00, 0xFF, 0xFF])


_TSC1_ID: Final = j1939_id(0, 0x03, 3, 0x00)


def _tsc1(c: BackgroundContext) -> bytes:
    # No override (SPN 695 = 00), speed conditions 00, lowest override priority (SPN 897 = 11),
    # requested speed and torque not available; counter 0-7 and checksum in byte 8, the
    # checksum folding the bytes, the counter and the identifier to three bits.
    data = [0xF0, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]
    counter = c.k & 0x07
    total = sum(data) + counter + sum(_TSC1_ID.to_bytes(4, "little"))
    checksum = ((total >> 6) + (total >> 3) + total) & 0x07
    return bytes([*data, checksum << 4 | counter])


def _prop_b_transmission(c: BackgroundContext) -> bytes:
    return bytes([c.k & 0xFF, 0x3C, 0x00, 0x7D, 0x12, 0xFF, 0xFF, 0xFF])


def _prop_b_cluster(c: BackgroundContext) -> bytes:
    return bytes([0x01, 0x00, (c.k >> 2) & 0x0F, 0xFF, 0xC0, 0x03, 0xFF, 0xFF])


def _prop_a_body(c: BackgroundContext) -> bytes:
    return bytes([0xA5, 0x00, 0x10, c.k & 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])


BACKGROUND: Final = (
    BackgroundMessage("EEC2", j1939_id(61443, 0x00, 3), 0.050, 0.0020, _eec2),
    BackgroundMessage("ET1", j1939_id(65262, 0x00, 6), 1.000, 0.2270, _et1),
    BackgroundMessage("LFE", j1939_id(65266, 0x00, 6), 0.100, 0.0310, _lfe),
    BackgroundMessage("AMB", j1939_id(65269, 0x21, 6), 1.000, 0.5130, _amb),
    BackgroundMessage("DM1 engine", j1939_id(65226, 0x00, 6), 1.000, 0.1110, _dm1_no_fault),
    BackgroundMessage("DM1 brakes", j1939_id(65226, 0x0B, 6), 1.000, 0.6170, _dm1_no_fault),
    BackgroundMessage("TSC1 transmission to engine", _TSC1_ID, 0.010, 0.0005, _tsc1),
    BackgroundMessage("PropB transmission", j1939_id(0xFF10, 0x03, 6), 0.100, 0.0725,
                      _prop_b_transmission),
    BackgroundMessage("PropB cluster", j1939_id(0xFFC8, 0x17, 6), 0.200, 0.1515,
                      _prop_b_cluster),
    BackgroundMessage("PropA body to engine", j1939_id(0xEF00, 0x21, 6, 0x00), 0.500, 0.3330,
                      _prop_a_body),
)
"""The unrelated traffic of ``background=True``: J1939 PGNs from other ECUs at usual rates."""

_OWN_PGNS: Final = frozenset(
    {PGN_EBC2, PGN_HRW, PGN_CCVS1, PGN_VDS, PGN_EEC1, PGN_ETC2, PGN_TIRE1, PGN_TIRE2,
     PGN_TIREVS_EST}
)
assert not _OWN_PGNS & {m.pgn for m in BACKGROUND}

