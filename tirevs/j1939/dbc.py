"""What the codec needs from the DBC files: loading them, checking them, compiling layouts.

At load time each message and signal tirevs uses must be present and of a form the codec
can handle (little endian, unsigned, 2-32 bits, the expected unit and SPN, a range to clamp
to); each is then compiled into a table of shifts, masks, scales and offsets already
converted to SI units, so that decoding and encoding need no cantools.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Final, TypeAlias

import cantools

from tirevs.errors import DbcError
from tirevs.j1939.decoding import InField, InputLayout, builder_for, raw_limits
from tirevs.j1939.encoding import Encoder, InputEncoder, OutField
from tirevs.j1939.ids import (
    PGN_CCVS1,
    PGN_EBC2,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_ID_MASK,
    PGN_TIRE1,
    PGN_TIRE2,
    PGN_TIREVS_EST,
    PGN_TPRI,
    PGN_TPRS,
    PGN_VDS,
    parameter_group_of,
    source_address_of,
)
from tirevs.j1939.records import (
    Ccvs1Frame,
    Ebc2Frame,
    Eec1Frame,
    Etc2Frame,
    HrwFrame,
    InputFrame,
    VdsFrame,
)

__all__ = [
    "EST_NEED",
    "INPUT_NEEDS",
    "TIRE1_NEED",
    "TIRE2_NEED",
    "TPRI_NEED",
    "TPRS_NEED",
    "MessageNeed",
    "PathLike",
    "SignalNeed",
    "as_paths",
    "compile_input",
    "compile_input_encoder",
    "compile_output",
    "find_message",
    "load_dbc",
]

_KMH: Final = 1.0 / 3.6  # [m/s] per [km/h]
_DEG: Final = math.pi / 180.0  # [rad] per [deg]
_RPM: Final = 2.0 * math.pi / 60.0  # [rad/s] per [rpm]
_KPA: Final = 1000.0  # [Pa] per [kPa]


@dataclass(frozen=True, slots=True)
class SignalNeed:
    """One signal the codec uses, and what the DBC must say about it."""

    name: str
    spn: int | None
    unit: str  # the DBC unit the factor converts from; "" for none
    factor: float = 1.0  # SI (or record) units per DBC unit
    enumerated: bool = False  # an output code, never clamped
    optional: bool = False  # may be missing from the DBC (the codec then does without)
    raw_max: int | None = None  # largest valid raw value if the J1939 default does not apply
    key: str = ""  # an output value's name (the encoder argument); "" for an input


@dataclass(frozen=True, slots=True)
class MessageNeed:
    """One message the codec uses: its PGN and its signals, in the codec's order."""

    name: str
    pgn: int
    signals: tuple[SignalNeed, ...]


def _kmh(name: str, spn: int) -> SignalNeed:
    return SignalNeed(name, spn, "km/h", _KMH)


INPUT_NEEDS: Final = (
    (
        MessageNeed(
            "EBC2",
            PGN_EBC2,
            (
                _kmh("FrontAxleSpeed", 904),
                _kmh("RelSpeedFrontLeft", 905),
                _kmh("RelSpeedFrontRight", 906),
                _kmh("RelSpeedRear1Left", 907),
                _kmh("RelSpeedRear1Right", 908),
                _kmh("RelSpeedRear2Left", 909),
                _kmh("RelSpeedRear2Right", 910),
            ),
        ),
        Ebc2Frame,
    ),
    (
        MessageNeed(
            "HRW",
            PGN_HRW,
            (
                _kmh("FrontLeftWheelSpeed", 1592),
                _kmh("FrontRightWheelSpeed", 1593),
                _kmh("RearLeftWheelSpeed", 1594),
                _kmh("RearRightWheelSpeed", 1595),
            ),
        ),
        HrwFrame,
    ),
    (MessageNeed("CCVS1", PGN_CCVS1, (_kmh("WheelBasedVehicleSpeed", 84),)), Ccvs1Frame),
    (
        MessageNeed(
            "VDS",
            PGN_VDS,
            (_kmh("NavigationBasedVehicleSpeed", 517), SignalNeed("Pitch", 583, "deg", _DEG)),
        ),
        VdsFrame,
    ),
    (
        MessageNeed(
            "EEC1",
            PGN_EEC1,
            (
                SignalNeed("ActualEnginePercentTorque", 513, "%"),
                SignalNeed("EngineSpeed", 190, "rpm", _RPM),
                # SPN 4154: valid 0-7 (0-0.875 %); 8-15 not available
                SignalNeed("ActualEnginePercentTorqueHighRes", 4154, "%", optional=True,
                            raw_max=7),
            ),
        ),
        Eec1Frame,
    ),
    (
        MessageNeed(
            "ETC2",
            PGN_ETC2,
            (
                SignalNeed("TransActualGearRatio", 526, ""),
                SignalNeed("TransCurrentGear", 523, ""),
            ),
        ),
        Etc2Frame,
    ),
)


def _code(name: str, spn: int | None, key: str) -> SignalNeed:
    return SignalNeed(name, spn, "", 1.0, enumerated=True, key=key)


def _num(name: str, spn: int | None, unit: str, key: str, factor: float = 1.0) -> SignalNeed:
    return SignalNeed(name, spn, unit, factor, key=key)


# Output signals in the order of the encoder arguments, named as those; factor is DBC units
# per SI unit.
TIRE1_NEED: Final = MessageNeed(
    "TIRE1",
    PGN_TIRE1,
    (
        _code("TireLocation", 929, "location"),
        _num("TirePressure", 241, "kPa", "pressure_pa", 1.0 / _KPA),
        _num("TireTemperature", 242, "degC", "temperature_degc"),
        _code("TireSensorEnableStatus", 1699, "sensor_enable"),
        _code("TireStatus", 1698, "tire_status"),
        _code("TireSensorElectricalFault", 1697, "electrical_fault"),
        _code("ExtendedTirePressureSupport", 6990, "extended_pressure_support"),
        _num("TireAirLeakageRate", 2586, "Pa/s", "leak_rate_pa_s"),
        _code("TirePressureThresholdDetection", 2587, "threshold"),
    ),
)
TIRE2_NEED: Final = MessageNeed(
    "TIRE2",
    PGN_TIRE2,
    (
        _code("TireLocation", 6987, "location"),
        _num("TirePressureExtendedRange", 6988, "kPa", "pressure_pa", 1.0 / _KPA),
        _num("RequiredTirePressure", 6989, "kPa", "required_pressure_pa", 1.0 / _KPA),
    ),
)
EST_NEED: Final = MessageNeed(
    "TIREVS_EST",
    PGN_TIREVS_EST,
    (
        _code("TireLocation", None, "location"),
        _num("TirePressure", None, "kPa", "pressure_pa", 1.0 / _KPA),
        _num("TireTemperature", None, "degC", "temperature_degc"),
        _num("EffectiveRadius", None, "m", "radius_m"),
        _num("RollingResistanceCoeff", None, "", "crr"),
        _code("EstimatorStatus", None, "status"),
        _code("EstimateQuality", None, "quality"),
        _code("AliveCounter", None, "counter"),
    ),
)

# The reference pressure: TPRS (received, read with its encoder's unpack) and its answer TPRI
TPRS_NEED: Final = MessageNeed(
    "TPRS",
    PGN_TPRS,
    (
        _code("TireLocation", 3192, "location"),
        _num("ReferenceTirePressureSetting", 3193, "kPa", "reference_pa", 1.0 / _KPA),
    ),
)
TPRI_NEED: Final = MessageNeed(
    "TPRI",
    PGN_TPRI,
    (
        _code("TireLocation", 3190, "location"),
        _num("ReferenceTirePressure", 3191, "kPa", "reference_pa", 1.0 / _KPA),
    ),
)

PathLike: TypeAlias = "str | os.PathLike[str]"


def as_paths(paths: PathLike | Iterable[PathLike]) -> list[str]:
    """One path or several, as a list of strings."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    return [os.fspath(p) for p in paths]


#: the databases loaded, by (path, modification time, size): an engine reads the inputs',
#: outputs' and context files (the context twice), a replay builds an engine per log; the
#: databases are only read (layouts compiled from them)
_LOADED: dict[tuple[str, int, int], cantools.database.can.Database] = {}


def load_dbc(path: str) -> cantools.database.can.Database:
    """Load one DBC file strictly; a :class:`DbcError` of one line names it and the problem.
    A file loaded before and not changed since is not parsed again."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise DbcError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    key = (os.fspath(path), st.st_mtime_ns, st.st_size)
    db = _LOADED.get(key)
    if db is None:
        db = _LOADED[key] = _parse_dbc(path)
    return db


def _parse_dbc(path: str) -> cantools.database.can.Database:
    try:
        db = cantools.database.load_file(
            path, database_format="dbc", strict=True, frame_id_mask=PGN_ID_MASK
        )
    except OSError as exc:
        raise DbcError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except (cantools.database.Error, ValueError, LookupError, TypeError) as exc:
        text = " ".join(str(exc).split())
        raise DbcError(f"{path}: cannot parse: {text}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"{path}: not a CAN database")
    return db


def find_message(
    dbs: Sequence[tuple[str, cantools.database.can.Database]], need: MessageNeed
) -> tuple[str, cantools.database.can.Message]:
    """The one message of ``need``'s PGN among the files, with its file; checked."""
    found = [
        (path, message)
        for path, db in dbs
        for message in db.messages
        if parameter_group_of(message.frame_id) == need.pgn
    ]
    if not found:
        where = ", ".join(path for path, _ in dbs) or "(no DBC file given)"
        raise DbcError(f"{where}: no message {need.name} (PGN {need.pgn}) found")
    if len(found) > 1:
        names = ", ".join(f"{path}: {message.name}" for path, message in found)
        raise DbcError(f"PGN {need.pgn} ({need.name}) is defined more than once: {names}")
    path, message = found[0]
    where = f"{path}: message {message.name} (PGN {need.pgn})"
    if not message.is_extended_frame:
        raise DbcError(f"{where}: not an extended (29-bit) frame; BO_ ids need bit 31 set")
    if message.is_container or message.is_multiplexed():
        raise DbcError(f"{where}: multiplexed or container messages are not supported")
    return path, message


def _check_signal(
    path: str, message: cantools.database.can.Message, need: SignalNeed
) -> cantools.database.can.Signal:
    """The signal ``need`` names in ``message``, checked against what the codec handles."""
    where = f"{path}: message {message.name} (PGN {parameter_group_of(message.frame_id)})"
    try:
        signal = message.get_signal_by_name(need.name)
    except KeyError:
        raise DbcError(f"{where}: signal {need.name} missing") from None
    where = f"{where}: signal {need.name}"
    problem = None
    unit = signal.unit or ""
    if signal.byte_order != "little_endian":
        problem = "is big endian; J1939 fields are little endian (@1)"
    elif signal.is_signed or signal.is_float:
        problem = "must be an unsigned integer field (@1+)"
    elif not 2 <= signal.length <= 32:
        problem = f"has {signal.length} bits; tirevs handles 2-32"
    elif unit != need.unit:
        problem = f"has unit {unit!r}, expected {need.unit!r}"
    elif need.spn is not None and signal.spn not in (None, 0, need.spn):
        problem = f"has SPN {signal.spn}, expected {need.spn}"
    elif not signal.scale > 0:
        problem = f"has scale {signal.scale}; it must be positive"
    elif need.enumerated and (signal.scale != 1 or signal.offset != 0):
        problem = "is a code and must have scale 1 and offset 0"
    if problem is not None:
        raise DbcError(f"{where} {problem}")
    return signal


def compile_input(
    path: str, message: cantools.database.can.Message, need: MessageNeed, record: type[InputFrame]
) -> InputLayout:
    """The decoding layout of an input message, in SI units (optional signals if present)."""
    fields: list[InField] = []
    for index, signal_need in enumerate(_present_signals(message, need).signals):
        signal = _check_signal(path, message, signal_need)
        valid_max, na_min = raw_limits(signal.length)
        if signal_need.raw_max is not None:
            valid_max = signal_need.raw_max
            na_min = valid_max + 1
        k = signal_need.factor
        fields.append(
            (
                signal.start,
                (1 << signal.length) - 1,
                valid_max,
                na_min,
                signal.scale * k,
                signal.offset * k,
                1 << index,
            )
        )
    return InputLayout(need.pgn, message.length, tuple(fields), builder_for(record, len(fields)))


def _present_signals(message: cantools.database.can.Message, need: MessageNeed) -> MessageNeed:
    """``need`` without the optional signals that ``message`` does not define."""
    names = {signal.name for signal in message.signals}
    signals = tuple(s for s in need.signals if not s.optional or s.name in names)
    return need if len(signals) == len(need.signals) else replace(need, signals=signals)


def compile_input_encoder(
    path: str, message: cantools.database.can.Message, need: MessageNeed,
    record: type[InputFrame]
) -> InputEncoder:
    """The encoder of an input message from ``record``'s fields: the output compiler with
    the factors inverted."""
    present = _present_signals(message, need)
    inverted = replace(
        present, signals=tuple(replace(s, factor=1.0 / s.factor) for s in present.signals)
    )
    encoder = compile_output(path, message, inverted)
    if need.pgn == PGN_EEC1 and len(present.signals) == 3:
        # The fraction must fill exactly one step of SPN 513 for SPN 513 + SPN 4154 to work.
        lo, hi, scale, offset = encoder.field_range(2)
        whole = encoder.field_range(0)[2]
        if lo != 0 or offset != 0.0 or not math.isclose((hi + 1) * scale, whole, rel_tol=1e-12):
            raise DbcError(
                f"{path}: message {message.name} (PGN {need.pgn}): signal"
                f" {present.signals[2].name} must count steps of {scale} from 0 that add up"
                f" to one step ({whole}) of {present.signals[0].name}"
            )
    return InputEncoder(encoder, record.VALUE_FIELDS)


def compile_output(
    path: str, message: cantools.database.can.Message, need: MessageNeed
) -> Encoder:
    """The encoder of an output message (or, with inverted factors, of an input one)."""
    fields: list[OutField] = []
    covered = 0
    for signal_need in need.signals:
        signal = _check_signal(path, message, signal_need)
        where = f"{path}: message {message.name} (PGN {need.pgn}): signal {signal.name}"
        all_ones = (1 << signal.length) - 1
        if signal.minimum is None or signal.maximum is None:
            raise DbcError(f"{where} needs a [minimum|maximum] range to clamp to")
        k = signal_need.factor
        lo = round((signal.minimum - signal.offset) / signal.scale)
        hi = round((signal.maximum - signal.offset) / signal.scale)
        if not signal_need.enumerated and hi > raw_limits(signal.length)[0]:
            raise DbcError(
                f"{where}: maximum {signal.maximum} reaches the J1939 error/not-available"
                " patterns; lower it"
            )
        if not 0 <= lo <= hi <= all_ones:
            raise DbcError(
                f"{where}: range [{signal.minimum}|{signal.maximum}] does not fit the field"
            )
        fields.append(
            (
                signal.start,
                signal_need.enumerated,
                signal.scale / k,
                signal.offset / k,
                lo,
                hi,
                all_ones,
            )
        )
        covered |= all_ones << signal.start
    all_bits = (1 << (8 * message.length)) - 1
    return Encoder(
        message.name,
        need.pgn,
        (message.frame_id >> 26) & 0x7,
        source_address_of(message.frame_id),
        message.length,
        all_bits & ~covered,
        tuple(fields),
        tuple(s.key or s.name for s in need.signals),
    )

