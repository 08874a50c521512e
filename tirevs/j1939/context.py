"""The context messages: the J1939 parameter groups that say when the torque balance does
not hold (braking, a clutch open, a shift, a retarder, ABS/ASR, grades) and what the engine's
torque is relative to (EEC3's friction), from ``dbc/tirevs-context.dbc``.

They are read with their own tables, never merged into the inputs' codec: CCVS1 and VDS have
fields in both files (a CCVS1 frame is the inputs' speed AND the context's switches). The
needs follow the inputs' convention (``SignalNeed.factor``: SI units per DBC unit);
:func:`encode_needs` inverts them for an encoder (the simulator's). EC1 is not here: its
reassembly from BAM is the torque chain's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace
from typing import Final

from tirevs.j1939.dbc import (
    MessageNeed,
    PathLike,
    SignalNeed,
    as_paths,
    compile_output,
    find_message,
    load_dbc,
)
from tirevs.j1939.decoding import raw_limits
from tirevs.j1939.ids import parameter_group_of
from tirevs.resources import DBC_DIR

CONTEXT_DBC: Final = DBC_DIR / "tirevs-context.dbc"
PGN_ERC1: Final = 61440   #: 0xF000 electronic retarder controller 1
PGN_EBC1: Final = 61441   #: 0xF001 electronic brake controller 1
PGN_ETC1: Final = 61442   #: 0xF002 electronic transmission controller 1
PGN_EEC3: Final = 65247   #: 0xFEDF electronic engine controller 3
PGN_CCVS1: Final = 65265  #: 0xFEF1 (the switches byte; the speed is an input)
PGN_VDS: Final = 65256    #: 0xFEE8 (the altitude; speed and pitch are inputs)
_RPM: Final = 2.0 * math.pi / 60.0  # [rad/s] per [rpm]
#: J1939-71's default periods [s], for a DBC without GenMsgCycleTime
DEFAULT_PERIOD_S: Final = {"EBC1": 0.1, "ETC1": 0.01, "ERC1": 0.1, "EEC3": 0.25,
                           "CCVS1_CONTEXT": 0.1, "VDS_CONTEXT": 1.0}


def _code(name: str, spn: int) -> SignalNeed:
    return SignalNeed(name, spn, "", 1.0, enumerated=True, key=name)


def _num(name: str, spn: int, unit: str, factor: float = 1.0) -> SignalNeed:
    return SignalNeed(name, spn, unit, factor, key=name)


#: the context messages and their signals (SI per DBC unit: rad/s for speeds, percent, m)
CONTEXT_NEEDS: Final = (
    MessageNeed("EBC1", PGN_EBC1, (_code("ASREngineControlActive", 561),
                                   _code("ASRBrakeControlActive", 562),
                                   _code("ABSActive", 563), _code("EBSBrakeSwitch", 1121),
                                   _num("BrakePedalPosition", 521, "%"))),
    MessageNeed("ETC1", PGN_ETC1, (_code("TransDrivelineEngaged", 560),
                                   _code("TransShiftInProcess", 574),
                                   _num("TransOutputShaftSpeed", 191, "rpm", _RPM),
                                   _num("TransInputShaftSpeed", 161, "rpm", _RPM))),
    MessageNeed("ERC1", PGN_ERC1, (_num("ActualRetarderPercentTorque", 520, "%"),)),
    MessageNeed("EEC3", PGN_EEC3, (_num("NominalFrictionPercentTorque", 514, "%"),)),
    MessageNeed("CCVS1_CONTEXT", PGN_CCVS1, (_code("BrakeSwitch", 597),
                                             _code("ClutchSwitch", 598))),
    MessageNeed("VDS_CONTEXT", PGN_VDS, (_num("Altitude", 580, "m"),)),
)

#: one decoded field: ``(shift, mask, valid_max, na_min, scale, offset)`` as
#: :meth:`tirevs.j1939.decoding.Decoder.field_table` gives them (value in SI units)
Field = tuple[int, int, int, int, float, float]


def encode_needs(needs: Iterable[MessageNeed] = CONTEXT_NEEDS) -> tuple[MessageNeed, ...]:
    """The needs with their factors inverted (DBC units per SI unit), for an encoder."""
    return tuple(replace(n, signals=tuple(replace(s, factor=1.0 / s.factor)
                                          for s in n.signals)) for n in needs)


class ContextTables:
    """The decoding tables of the context messages the DBC files define: per message name,
    its PGN, minimum data length, fields by signal name and period [s]."""

    def __init__(self, tables: dict[str, tuple[int, int, dict[str, Field], float]]) -> None:
        self.tables = tables

    @classmethod
    def from_files(cls, paths: PathLike | Iterable[PathLike] = CONTEXT_DBC) -> ContextTables:
        """Load the files (none: no context). A message none of them defines is left out;
        one they define is checked as the inputs are (a DbcError names the problem)."""
        dbs = [(path, load_dbc(path)) for path in as_paths(paths)]
        pgns = {parameter_group_of(m.frame_id) for _, db in dbs for m in db.messages}
        tables = {}
        for need in CONTEXT_NEEDS:
            if need.pgn not in pgns or not _defines(dbs, need):
                continue
            path, message = find_message(dbs, need)
            period = (message.cycle_time or 0) / 1000.0 or DEFAULT_PERIOD_S.get(need.name, 0.1)
            tables[need.name] = (need.pgn, message.length, _fields(path, message, need),
                                 period)
        return cls(tables)

    def field(self, message: str, signal: str) -> tuple[int, Field] | None:
        """``(pgn, field)`` of a context signal, or None when the DBC has none."""
        table = self.tables.get(message)
        if table is None or signal not in table[2]:
            return None
        return table[0], table[2][signal]

    def __bool__(self) -> bool:
        return bool(self.tables)


def _defines(dbs, need: MessageNeed) -> bool:
    """Whether the files' message of ``need``'s PGN has its signals (CCVS1 and VDS are
    inputs too: only the context file's message of that PGN has the context signals)."""
    names = {s.name for _, db in dbs for m in db.messages
             if parameter_group_of(m.frame_id) == need.pgn for s in m.signals}
    return all(s.name in names for s in need.signals)


def _fields(path: str, message, need: MessageNeed) -> dict[str, Field]:
    """The decoding fields of a checked message (SI units)."""
    compile_output(path, message, encode_needs((need,))[0])
    out = {}
    for s in need.signals:
        signal = message.get_signal_by_name(s.name)
        valid_max, na_min = raw_limits(signal.length)
        out[s.name] = (signal.start, (1 << signal.length) - 1, valid_max, na_min,
                       signal.scale * s.factor, signal.offset * s.factor)
    return out
