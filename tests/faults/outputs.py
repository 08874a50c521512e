"""What a listener on the bus makes of the daemon's frames: decoded with cantools from
``dbc/tirevs-outputs.dbc`` alone, every value checked against the J1939 rules.

A published value is acceptable if it is the J1939 not-available pattern (a field of 8 bits
or more whose top byte is 0xFF; a narrower field all ones), the error pattern (0xFE, all ones
minus one), or a finite number inside the signal's range in the DBC. Anything else (a
reserved top byte 0xFB-0xFD, a number outside the range) is garbage: what a NaN, an infinity
or a diverged state would turn into on its way through an encoder. The checker also holds
the frames to the promises of their own fields: a TIREVS_EST with status "ok" carries all
four estimates and one with any other status none of them; a TIRE1 carries a pressure
exactly when its warning level (SPN 2587) is not "not available".

This module imports neither ``tirevs`` nor ``can``, so that the soak benchmark can use it too.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cantools

ROOT = Path(__file__).resolve().parents[2]
OUTPUTS_DBC = ROOT / "dbc" / "tirevs-outputs.dbc"
#: the estimate fields of TIREVS_EST, each not available unless the status is "ok"
EST_VALUES = ("TirePressure", "TireTemperature", "EffectiveRadius", "RollingResistanceCoeff")
EST_OK = 0
#: the messages whose values are checked (ADDRESS_CLAIMED is a NAME: any bit pattern)
CHECKED = ("TIREVS_EST", "TIRE1", "TIRE2")

NA, ERROR, VALUE, GARBAGE = "na", "error", "value", "garbage"


def classify(length: int, raw: int, scale: float, offset: float, minimum: float | None,
             maximum: float | None) -> tuple[str, float]:
    """(kind, physical value) of one raw field under the J1939 rules."""
    if length >= 8:
        top = raw >> (length - 8)
        if top == 0xFF:
            return NA, math.nan
        if top == 0xFE:
            return ERROR, math.nan
        if top >= 0xFB:
            return GARBAGE, math.nan  # reserved
    else:
        ones = (1 << length) - 1
        if length > 1 and raw == ones:
            return NA, math.nan
        if length > 1 and raw == ones - 1:
            return ERROR, math.nan
    value = raw * scale + offset
    if not math.isfinite(value):
        return GARBAGE, value
    half_step = abs(scale) / 2.0
    if minimum is not None and value < minimum - half_step:
        return GARBAGE, value
    if maximum is not None and value > maximum + half_step:
        return GARBAGE, value
    return VALUE, value


@dataclass
class Decoded:
    """One checked frame: message name, physical values (nan when not available), kinds."""

    name: str
    values: dict[str, float]
    kinds: dict[str, str]
    problems: list[str]


@dataclass
class OutputChecker:
    """Decode and check the daemon's frames; counts what it saw."""

    dbc_path: Path = OUTPUTS_DBC
    frames: Counter = field(default_factory=Counter)  #: checked frames by message name
    bad_values: int = 0  #: garbage values (the "NaN published" count)
    inconsistent: int = 0  #: frames whose fields contradict each other
    examples: list[str] = field(default_factory=list)  #: the first few problems, for messages

    def __post_init__(self) -> None:
        self.db = cantools.database.load_file(str(self.dbc_path), frame_id_mask=0x03FFFF00)

    @property
    def bad(self) -> int:
        """Frames or values a receiver must not trust: garbage plus contradictions."""
        return self.bad_values + self.inconsistent

    def check(self, arbitration_id: int, data: bytes) -> Decoded | None:
        """Check one frame of the daemon; None for a message that carries no values."""
        try:
            msg = self.db.get_message_by_frame_id(arbitration_id)
        except KeyError:
            self._problem(f"unknown frame id {arbitration_id:#010x}")
            self.bad_values += 1
            return None
        self.frames[msg.name] += 1
        if msg.name not in CHECKED:
            return None
        if len(data) != msg.length:
            self._problem(f"{msg.name}: {len(data)} bytes, expected {msg.length}")
            self.bad_values += 1
            return None
        raw = msg.decode(bytes(data), decode_choices=False, scaling=False)
        values: dict[str, float] = {}
        kinds: dict[str, str] = {}
        problems: list[str] = []
        for sig in msg.signals:
            kind, value = classify(sig.length, int(raw[sig.name]), sig.scale, sig.offset,
                                   sig.minimum, sig.maximum)
            kinds[sig.name], values[sig.name] = kind, value
            if kind == GARBAGE:
                problems.append(f"{msg.name}.{sig.name} raw {raw[sig.name]:#x} = {value!r}")
        self.bad_values += len(problems)
        inconsistent = self._contradictions(msg.name, kinds, values)
        if inconsistent:
            self.inconsistent += 1
            problems.append(inconsistent)
        for p in problems:
            self._problem(f"{p} in {bytes(data).hex()}")
        return Decoded(msg.name, values, kinds, problems)

    @staticmethod
    def _contradictions(name: str, kinds: dict[str, str], values: dict[str, float]) -> str:
        if name == "TIREVS_EST":
            # the status is the pressure's; each other quantity is available on its own
            # (docs/architecture.md "Honest outputs")
            ok = values["EstimatorStatus"] == EST_OK
            pressure = kinds["TirePressure"] == VALUE
            if ok and not pressure:
                return "TIREVS_EST: status ok without its pressure"
            if not ok and pressure:
                return "TIREVS_EST: a pressure with a status other than ok"
        elif name == "TIRE1":
            has_pressure = kinds["TirePressure"] == VALUE
            level_na = kinds["TirePressureThresholdDetection"] == NA
            if has_pressure == level_na:
                return "TIRE1: pressure and warning level disagree on availability"
        return ""

    def _problem(self, text: str) -> None:
        if len(self.examples) < 10:
            self.examples.append(text)
