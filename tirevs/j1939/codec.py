"""J1939 frames <-> SI records at the bus edge; the only module that imports cantools.

The DBC files are the source of truth for every layout. At load time (:meth:`Codec.from_files`)
the codec checks that each message and signal it needs is present and of a form it can handle,
then compiles each one into a small table of shifts, masks, scales and offsets, already
converted to SI units. Decoding and encoding then use only integer arithmetic in plain
Python; the tests check both directions against cantools on random payloads. On CPython 3.11
a decode, J1939 rules and frozen record included, costs about 2-3 us (about half of it is
building the record), less than cantools' decode followed by the same rules, and an encode
about a quarter of cantools' ``encode_message``; ``benchmarks/bench_codec.py`` measures it.

Not available and error values (J1939)
--------------------------------------
In a received field of 8 bits or more, the top 8 bits decide: ``0xFF`` is *not available*,
``0xFE`` is *error*, ``0xFB``-``0xFD`` are reserved (counted here as error, since a correct
sender never sends them); valid data has at most ``0xFA`` there (0-250 for one byte, 0-64255
for two). In a narrower field all ones is *not available* and all ones minus one is *error*.
A field that is not valid decodes to ``nan``, never to a number, and sets its bit in the
record's ``na_mask`` or ``error_mask``.

EEC1 actual engine percent torque
---------------------------------
SPN 513 (byte 3, 1 %/bit, offset -125 %) carries whole percent; SPN 4154 "actual engine percent
torque high resolution" (byte 1, bits 5-8, i.e. start bit 4, 4 bits, 0.125 %/bit, 0-0.875 %)
adds the fraction. The decoded ``engine_torque_pct`` is SPN 513 + SPN 4154 when the fraction
is valid (raw 0-7); raw 8-15 (older senders leave the nibble at all ones) mean *not available*,
and then the value is SPN 513 alone, with no mask bit set, since the torque itself is valid.
SPN 4154 is optional in the DBC: without it the codec reads and writes SPN 513 alone. Since the
fraction is never negative, SPN 513 is the floor of the torque: -10.5 % is sent as -11 % plus
0.5 %.

EBC2 relative wheel speeds
--------------------------
SPN 905-910 give each wheel's speed *relative to the front axle speed* SPN 904 (the mean of
the two front wheels), for the front wheels and for the rear axles alike. The codec returns
absolute wheel speeds, ``wheel = SPN 904 + SPN 90x``; a wheel is not available if either term
is, and in error if either term is in error.

Encoding rules
--------------
A ``nan`` value is sent as the not-available pattern (all ones) of its field. A numeric value
is clamped to the signal's ``[minimum, maximum]`` from the DBC (never raising, never
wrapping), then rounded to the nearest raw step. An enumerated field (location, status codes)
is never clamped, since the nearest code may mean something else (threshold 0 is "extreme
over pressure"): a code outside the DBC range is sent as not available. Unused bits are 1.

The same rules hold for the input messages, which :meth:`Codec.encode_input` builds from the
fields of the decoded records (for a simulated truck and for tests): ``encode_input`` is the
inverse of :meth:`Codec.decode` to within one step of the DBC scaling. EBC2's relative speeds
are computed against the *quantised* front axle speed, so that SPN 904 + SPN 90x decodes to the
nearest step of the wheel speed; EEC1's torque is split into SPN 513 and SPN 4154.

TIREVS_EST layout (proprietary B, PGN 65346 = 0xFF42, 8 bytes, 64 bits used)
-----------------------------------------------------------------------------
====== ==== ======================= ============ ======== ============================
bits   len  field                   scale        offset   valid range
====== ==== ======================= ============ ======== ============================
0-7    8    tire location           SPN 929 code          0-250
8-23   16   pressure                0.05 kPa     0        0-3212.75 kPa
24-31  8    rolling resistance      5e-5         0        0-0.0125
32-42  11   temperature             0.125 degC   -50 degC -50-200.875 degC
43-54  12   effective radius        0.1 mm       0.3 m    0.3-0.7015 m
55-56  2    status                  0 ok, 1 stale, 2 diverged/error, 3 n/a
57-59  3    quality                 0 (lowest)-5 (highest), 6 error, 7 n/a
60-63  4    alive counter           0-14, wraps; 15 n/a
====== ==== ======================= ============ ======== ============================

The temperature has 11 bits at 0.125 degC rather than 12 at 0.0625 degC so that status,
quality (3 bits) and the counter fit in 64 bits; an eighth of a degree is finer than any tire
temperature estimate. The 11- and 12-bit fields follow the same top-8-bits rule as the
standard ones, which is why their valid ranges end at raw ``0x7D7`` and ``0xFAF``.
"""

from __future__ import annotations

import enum
import math
import os
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import ClassVar, Final, TypeAlias

import cantools

from tirevs.errors import DbcError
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
    PGN_VDS,
    pgn_of,
    source_address_of,
)

__all__ = [
    "Ccvs1Frame",
    "Codec",
    "DecodeResult",
    "Ebc2Frame",
    "Eec1Frame",
    "Etc2Frame",
    "HrwFrame",
    "InputFrame",
    "RejectReason",
    "Rejected",
    "VdsFrame",
]

NAN: Final = math.nan

_KMH: Final = 1.0 / 3.6  # [m/s] per [km/h]
_DEG: Final = math.pi / 180.0  # [rad] per [deg]
_RPM: Final = 2.0 * math.pi / 60.0  # [rad/s] per [rpm]
_KPA: Final = 1000.0  # [Pa] per [kPa]

# The estimate's alive counter counts 0..14; 15 (all ones) is "not available".
_COUNTER_MODULUS: Final = 15


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class InputFrame:
    """Base of the decoded input records; one subclass per input PGN.

    The values of a subclass are its fields after the ones below, listed in
    ``VALUE_FIELDS``. Bit ``i`` of ``na_mask`` (``error_mask``) is set when the value
    ``VALUE_FIELDS[i]`` is ``nan`` because the sender marked it not available (in error or
    with a reserved pattern).

    Attributes
    ----------
    t_s : float
        Receive time stamp [s] on the bus clock.
    pgn : int
        Parameter group number of the frame.
    source_address : int
        J1939 source address of the sender.
    na_mask : int
        Values that are not available (bit per ``VALUE_FIELDS`` entry).
    error_mask : int
        Values flagged as error or reserved (bit per ``VALUE_FIELDS`` entry).
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ()

    t_s: float
    pgn: int
    source_address: int
    na_mask: int
    error_mask: int

    def values(self) -> dict[str, float]:
        """Return the values by field name (for logs and tests, not for the hot path)."""
        return {name: getattr(self, name) for name in self.VALUE_FIELDS}


@dataclass(frozen=True, slots=True)
class Ebc2Frame(InputFrame):
    """EBC2 wheel speed information (PGN 65215), as absolute wheel speeds.

    Attributes
    ----------
    front_axle_mps : float
        Front axle speed SPN 904 (mean of the front wheels) [m/s].
    front_left_mps, front_right_mps : float
        Front wheel speeds [m/s]: SPN 904 + SPN 905 (906).
    rear_left_mps, rear_right_mps : float
        Rear axle 1 wheel speeds [m/s]: SPN 904 + SPN 907 (908).
    rear2_left_mps, rear2_right_mps : float
        Rear axle 2 wheel speeds [m/s]: SPN 904 + SPN 909 (910).
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = (
        "front_axle_mps",
        "front_left_mps",
        "front_right_mps",
        "rear_left_mps",
        "rear_right_mps",
        "rear2_left_mps",
        "rear2_right_mps",
    )

    front_axle_mps: float
    front_left_mps: float
    front_right_mps: float
    rear_left_mps: float
    rear_right_mps: float
    rear2_left_mps: float
    rear2_right_mps: float


@dataclass(frozen=True, slots=True)
class HrwFrame(InputFrame):
    """HRW high resolution wheel speed (PGN 65134, SPN 1592-1595).

    Attributes
    ----------
    front_left_mps, front_right_mps, rear_left_mps, rear_right_mps : float
        Wheel speeds [m/s] as the brake controller converts them with its configured radius.
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = (
        "front_left_mps",
        "front_right_mps",
        "rear_left_mps",
        "rear_right_mps",
    )

    front_left_mps: float
    front_right_mps: float
    rear_left_mps: float
    rear_right_mps: float


@dataclass(frozen=True, slots=True)
class Ccvs1Frame(InputFrame):
    """CCVS1 (PGN 65265).

    Attributes
    ----------
    vehicle_speed_mps : float
        Wheel-based vehicle speed SPN 84 [m/s].
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ("vehicle_speed_mps",)

    vehicle_speed_mps: float


@dataclass(frozen=True, slots=True)
class VdsFrame(InputFrame):
    """VDS vehicle direction/speed (PGN 65256).

    Attributes
    ----------
    gnss_speed_mps : float
        Navigation-based vehicle speed SPN 517 [m/s].
    pitch_rad : float
        Vehicle pitch SPN 583 [rad], positive nose up.
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ("gnss_speed_mps", "pitch_rad")

    gnss_speed_mps: float
    pitch_rad: float


@dataclass(frozen=True, slots=True)
class Eec1Frame(InputFrame):
    """EEC1 electronic engine controller 1 (PGN 61444).

    Attributes
    ----------
    engine_torque_pct : float
        Actual engine percent torque [%] of the engine reference torque (-125-125): SPN 513
        plus the high-resolution fraction SPN 4154 (0.125 % steps) when the sender gives it.
    engine_speed_radps : float
        Engine speed SPN 190 [rad/s].
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ("engine_torque_pct", "engine_speed_radps")

    engine_torque_pct: float
    engine_speed_radps: float


@dataclass(frozen=True, slots=True)
class Etc2Frame(InputFrame):
    """ETC2 electronic transmission controller 2 (PGN 61445).

    Attributes
    ----------
    gear_ratio : float
        Transmission actual gear ratio SPN 526 [-].
    current_gear : float
        Transmission current gear SPN 523: negative reverse, 0 neutral, positive forward;
        ``nan`` if not available (J1939's "park", 251, is in the reserved range and reads as
        an error).
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ("gear_ratio", "current_gear")

    gear_ratio: float
    current_gear: float


class RejectReason(enum.Enum):
    """Why a frame with one of our input PGNs was not decoded."""

    SHORT_DLC = "data shorter than the message length"
    NOT_EXTENDED = "11-bit identifier"
    REMOTE_FRAME = "remote frame"
    FD_FRAME = "CAN FD frame"
    ERROR_FRAME = "error frame"


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame that :meth:`Codec.decode` refused; the caller counts these per reason.

    Attributes
    ----------
    t_s : float
        Receive time stamp [s].
    arbitration_id : int
        CAN identifier as received.
    reason : RejectReason
        Why the frame was refused.
    """

    t_s: float
    arbitration_id: int
    reason: RejectReason


DecodeResult: TypeAlias = InputFrame | Rejected | None


# --------------------------------------------------------------------------------------------
# What the codec needs from the DBC files
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _SignalNeed:
    name: str
    spn: int | None
    unit: str  # the DBC unit the factor converts from; "" for none
    factor: float = 1.0  # SI (or record) units per DBC unit
    enumerated: bool = False  # an output code, never clamped
    optional: bool = False  # may be missing from the DBC (the codec then does without)
    raw_max: int | None = None  # largest valid raw value if the J1939 default does not apply


@dataclass(frozen=True, slots=True)
class _MessageNeed:
    name: str
    pgn: int
    signals: tuple[_SignalNeed, ...]


def _kmh(name: str, spn: int) -> _SignalNeed:
    return _SignalNeed(name, spn, "km/h", _KMH)


_INPUT_NEEDS: Final = (
    (
        _MessageNeed(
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
        _MessageNeed(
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
    (_MessageNeed("CCVS1", PGN_CCVS1, (_kmh("WheelBasedVehicleSpeed", 84),)), Ccvs1Frame),
    (
        _MessageNeed(
            "VDS",
            PGN_VDS,
            (_kmh("NavigationBasedVehicleSpeed", 517), _SignalNeed("Pitch", 583, "deg", _DEG)),
        ),
        VdsFrame,
    ),
    (
        _MessageNeed(
            "EEC1",
            PGN_EEC1,
            (
                _SignalNeed("ActualEnginePercentTorque", 513, "%"),
                _SignalNeed("EngineSpeed", 190, "rpm", _RPM),
                # SPN 4154: valid 0-7 (0-0.875 %); 8-15 not available
                _SignalNeed("ActualEnginePercentTorqueHighRes", 4154, "%", optional=True,
                            raw_max=7),
            ),
        ),
        Eec1Frame,
    ),
    (
        _MessageNeed(
            "ETC2",
            PGN_ETC2,
            (
                _SignalNeed("TransActualGearRatio", 526, ""),
                _SignalNeed("TransCurrentGear", 523, ""),
            ),
        ),
        Etc2Frame,
    ),
)


def _code(name: str, spn: int | None = None) -> _SignalNeed:
    return _SignalNeed(name, spn, "", 1.0, enumerated=True)


# Output signals in the order of the encoder arguments; factor is DBC units per SI unit.
_TIRE1_NEED: Final = _MessageNeed(
    "TIRE1",
    PGN_TIRE1,
    (
        _code("TireLocation", 929),
        _SignalNeed("TirePressure", 241, "kPa", 1.0 / _KPA),
        _SignalNeed("TireTemperature", 242, "degC"),
        _code("TireSensorEnableStatus", 1699),
        _code("TireStatus", 1698),
        _code("TireSensorElectricalFault", 1697),
        _code("ExtendedTirePressureSupport", 6990),
        _SignalNeed("TireAirLeakageRate", 2586, "Pa/s"),
        _code("TirePressureThresholdDetection", 2587),
    ),
)
_TIRE2_NEED: Final = _MessageNeed(
    "TIRE2",
    PGN_TIRE2,
    (
        _code("TireLocation", 6987),
        _SignalNeed("TirePressureExtendedRange", 6988, "kPa", 1.0 / _KPA),
        _SignalNeed("RequiredTirePressure", 6989, "kPa", 1.0 / _KPA),
    ),
)
_EST_NEED: Final = _MessageNeed(
    "TIREVS_EST",
    PGN_TIREVS_EST,
    (
        _code("TireLocation"),
        _SignalNeed("TirePressure", None, "kPa", 1.0 / _KPA),
        _SignalNeed("TireTemperature", None, "degC"),
        _SignalNeed("EffectiveRadius", None, "m"),
        _SignalNeed("RollingResistanceCoeff", None, ""),
        _code("EstimatorStatus"),
        _code("EstimateQuality"),
        _code("AliveCounter"),
    ),
)


# --------------------------------------------------------------------------------------------
# Compiled layouts
# --------------------------------------------------------------------------------------------


def _raw_limits(length: int) -> tuple[int, int]:
    """Return (largest valid raw value, smallest not-available raw value) of a field."""
    if length >= 8:
        shift = length - 8
        return (0xFB << shift) - 1, 0xFF << shift
    all_ones = (1 << length) - 1
    return all_ones - 2, all_ones


# One input field: (shift, mask, largest valid raw, smallest n/a raw, SI scale, SI offset,
# its bit in the record's masks).
_InField: TypeAlias = tuple[int, int, int, int, float, float, int]
# Called as build(t_s, pgn, source_address, na_mask, error_mask, *values): the record class
# itself, or a function that derives the record's values from the decoded fields.
_Builder: TypeAlias = Callable[..., InputFrame]


@dataclass(frozen=True, slots=True)
class _InputLayout:
    pgn: int
    length: int
    fields: tuple[_InField, ...]
    build: _Builder


_EBC2_WHEEL_BITS: Final = 0b111_1110


def _build_ebc2(
    t_s: float,
    pgn: int,
    sa: int,
    na: int,
    err: int,
    front: float,
    front_left: float,
    front_right: float,
    rear1_left: float,
    rear1_right: float,
    rear2_left: float,
    rear2_right: float,
) -> Ebc2Frame:
    """Turn EBC2's relative speeds (SPN 905-910) into absolute ones: SPN 904 + SPN 90x."""
    # A missing front axle speed (bit 0) makes every absolute wheel speed missing.
    if err & 1:
        err |= _EBC2_WHEEL_BITS
    elif na & 1:
        na |= _EBC2_WHEEL_BITS
    na &= ~err
    return Ebc2Frame(
        t_s,
        pgn,
        sa,
        na,
        err,
        front,
        front + front_left,
        front + front_right,
        front + rear1_left,
        front + rear1_right,
        front + rear2_left,
        front + rear2_right,
    )


_EEC1_FRACTION_BIT: Final = 0b100


def _build_eec1(
    t_s: float,
    pgn: int,
    sa: int,
    na: int,
    err: int,
    torque: float,
    speed: float,
    fraction: float,
) -> Eec1Frame:
    """Add the high-resolution fraction SPN 4154 to SPN 513 when the sender gives it."""
    if not (na | err) & _EEC1_FRACTION_BIT:
        torque += fraction  # nan stays nan
    return Eec1Frame(t_s, pgn, sa, na & 0b11, err & 0b11, torque, speed)


class _Encoder:
    """Packs SI values into one output message, built from its DBC layout."""

    __slots__ = ("_fields", "_fill", "length", "name", "pgn", "priority", "source_address")

    def __init__(
        self,
        name: str,
        pgn: int,
        priority: int,
        source_address: int,
        length: int,
        fill: int,
        fields: tuple[tuple[int, bool, float, float, int, int, int], ...],
    ) -> None:
        self.name = name
        self.pgn = pgn
        self.priority = priority
        self.source_address = source_address
        self.length = length
        self._fill = fill  # ones in every bit no field covers
        # (start bit, enumerated, SI scale, SI offset, lowest raw, highest raw, n/a raw)
        self._fields = fields

    def frame_id(self, source_address: int | None, priority: int | None) -> int:
        sa = self.source_address if source_address is None else source_address
        prio = self.priority if priority is None else priority
        if not (0 <= sa <= 253 and 0 <= prio <= 7):
            raise ValueError(
                f"{self.name}: source address {sa} must be 0-253 and priority {prio} 0-7"
            )
        return prio << 26 | self.pgn << 8 | sa

    @property
    def field_count(self) -> int:
        return len(self._fields)

    def raw(self, index: int, value: float) -> int:
        """The raw value :meth:`pack` would send for ``value`` in field ``index``."""
        _, enumerated, scale, offset, lo, hi, na = self._fields[index]
        if enumerated:
            return int(value) if lo <= value <= hi else na
        if value != value:
            return na
        x = (value - offset) / scale
        return hi if x >= hi else lo if x <= lo else round(x)

    def value(self, index: int, raw: int) -> float:
        """The SI value a raw value of field ``index`` stands for (nan if not available)."""
        _, _, scale, offset, _, _, na = self._fields[index]
        return NAN if raw == na else raw * scale + offset

    def field_range(self, index: int) -> tuple[int, int, float, float]:
        """(lowest raw, highest raw, SI scale, SI offset) of field ``index``."""
        _, _, scale, offset, lo, hi, _ = self._fields[index]
        return lo, hi, scale, offset

    def pack_raw(self, raws: Sequence[int]) -> bytes:
        """Pack raw field values (already checked) with the unused bits set."""
        payload = self._fill
        for field, raw in zip(self._fields, raws, strict=True):
            payload |= raw << field[0]
        return payload.to_bytes(self.length, "little")

    def pack(self, values: Sequence[float]) -> bytes:
        payload = self._fill
        for field, value in zip(self._fields, values, strict=True):
            start, enumerated, scale, offset, lo, hi, na = field
            if enumerated:
                raw = int(value) if lo <= value <= hi else na  # nan fails the test too
            elif value != value:  # nan
                raw = na
            else:
                x = (value - offset) / scale
                # Compare before rounding: clamps inf too, which round() would refuse.
                raw = hi if x >= hi else lo if x <= lo else round(x)
            payload |= raw << start
        return payload.to_bytes(self.length, "little")


# --------------------------------------------------------------------------------------------
# Loading and checking the DBC files
# --------------------------------------------------------------------------------------------

_PathLike: TypeAlias = "str | os.PathLike[str]"


def _as_paths(paths: _PathLike | Iterable[_PathLike]) -> list[str]:
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    return [os.fspath(p) for p in paths]


def _load(path: str) -> cantools.database.can.Database:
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


def _find_message(
    dbs: Sequence[tuple[str, cantools.database.can.Database]], need: _MessageNeed
) -> tuple[str, cantools.database.can.Message]:
    found = [
        (path, message)
        for path, db in dbs
        for message in db.messages
        if pgn_of(message.frame_id) == need.pgn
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
    path: str, message: cantools.database.can.Message, need: _SignalNeed
) -> cantools.database.can.Signal:
    where = f"{path}: message {message.name} (PGN {pgn_of(message.frame_id)})"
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


def _compile_input(
    path: str, message: cantools.database.can.Message, need: _MessageNeed, record: type[InputFrame]
) -> _InputLayout:
    fields: list[_InField] = []
    for index, signal_need in enumerate(_present_signals(message, need).signals):
        signal = _check_signal(path, message, signal_need)
        valid_max, na_min = _raw_limits(signal.length)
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
    build: _Builder = record
    if record is Ebc2Frame:
        build = _build_ebc2
    elif record is Eec1Frame and len(fields) == 3:
        build = _build_eec1
    return _InputLayout(need.pgn, message.length, tuple(fields), build)


def _present_signals(message: cantools.database.can.Message, need: _MessageNeed) -> _MessageNeed:
    """``need`` without the optional signals that ``message`` does not define."""
    names = {signal.name for signal in message.signals}
    signals = tuple(s for s in need.signals if not s.optional or s.name in names)
    return need if len(signals) == len(need.signals) else replace(need, signals=signals)


def _compile_input_encoder(
    path: str, message: cantools.database.can.Message, need: _MessageNeed
) -> _Encoder:
    """An encoder of an input message: the output compiler with the factors inverted."""
    present = _present_signals(message, need)
    inverted = replace(
        present, signals=tuple(replace(s, factor=1.0 / s.factor) for s in present.signals)
    )
    encoder = _compile_output(path, message, inverted)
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
    return encoder


def _compile_output(
    path: str, message: cantools.database.can.Message, need: _MessageNeed
) -> _Encoder:
    fields = []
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
        if not signal_need.enumerated and hi > _raw_limits(signal.length)[0]:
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
    return _Encoder(
        message.name,
        need.pgn,
        (message.frame_id >> 26) & 0x7,
        source_address_of(message.frame_id),
        message.length,
        all_bits & ~covered,
        tuple(fields),
    )


# --------------------------------------------------------------------------------------------
# The codec
# --------------------------------------------------------------------------------------------


class Codec:
    """Decode the J1939 inputs of tirevs and encode its outputs, per the DBC files.

    Build it with :meth:`from_files`. A codec holds only immutable tables once built, so one
    instance may be shared by the receiving and the sending thread.
    """

    __slots__ = (
        "_estimate",
        "_input_encoders",
        "_inputs",
        "_tire1",
        "_tire2",
        "input_cycle_time_s",
    )

    def __init__(
        self,
        inputs: Mapping[int, _InputLayout],
        tire1: _Encoder,
        tire2: _Encoder,
        estimate: _Encoder,
        input_cycle_time_s: Mapping[int, float],
        input_encoders: Mapping[str, tuple[_Encoder, tuple[str, ...]]] | None = None,
    ) -> None:
        self._inputs = dict(inputs)  # masked identifier -> layout
        # record name (EBC2, HRW, ...) -> (encoder, record fields it accepts)
        self._input_encoders = dict(input_encoders or {})
        self._tire1 = tire1
        self._tire2 = tire2
        self._estimate = estimate
        #: Nominal period [s] of each input PGN from the DBC (``GenMsgCycleTime``), if given.
        self.input_cycle_time_s: Mapping[int, float] = types.MappingProxyType(
            dict(input_cycle_time_s)
        )

    @classmethod
    def from_files(
        cls,
        input_dbc_paths: _PathLike | Iterable[_PathLike],
        output_dbc_paths: _PathLike | Iterable[_PathLike],
    ) -> Codec:
        """Load and check the DBC files and compile the messages tirevs uses.

        Parameters
        ----------
        input_dbc_paths, output_dbc_paths : path or iterable of paths
            DBC files holding the input messages (EBC2, HRW, CCVS1, VDS, EEC1, ETC2) and the
            output messages (TIRE1, TIRE2, TIREVS_EST). Each message must be defined once.

        Returns
        -------
        Codec

        Raises
        ------
        DbcError
            One line naming the file, message and signal: a file that cannot be read or
            parsed (strict), a missing message or signal, or one whose layout, unit or range
            the codec cannot use.
        """
        in_dbs = [(path, _load(path)) for path in _as_paths(input_dbc_paths)]
        out_dbs = [(path, _load(path)) for path in _as_paths(output_dbc_paths)]
        inputs: dict[int, _InputLayout] = {}
        input_encoders: dict[str, tuple[_Encoder, tuple[str, ...]]] = {}
        cycle_times: dict[int, float] = {}
        for need, record in _INPUT_NEEDS:
            path, message = _find_message(in_dbs, need)
            inputs[need.pgn << 8] = _compile_input(path, message, need, record)
            input_encoders[need.name] = (
                _compile_input_encoder(path, message, need),
                record.VALUE_FIELDS,
            )
            if message.cycle_time:
                cycle_times[need.pgn] = message.cycle_time / 1000.0
        encoders = [
            _compile_output(*_find_message(out_dbs, need), need)
            for need in (_TIRE1_NEED, _TIRE2_NEED, _EST_NEED)
        ]
        return cls(
            inputs, *encoders, input_cycle_time_s=cycle_times, input_encoders=input_encoders
        )

    @property
    def input_pgns(self) -> frozenset[int]:
        """The PGNs :meth:`decode` turns into records."""
        return frozenset(key >> 8 for key in self._inputs)

    def field_table(self, pgn: int) -> tuple[int, tuple[tuple[int, int, int, int, float, float],
                                                         ...]]:
        """The compiled layout of an input PGN, for a caller's own hot loop.

        Returns ``(length, fields)``: the minimum data length, and per raw field of the
        message, in DBC order (EBC2: front axle speed, then the relative speeds; EEC1: percent
        torque, engine speed, then SPN 4154's fraction if the DBC has it), the tuple ``(shift,
        mask, valid_max, na_min, scale, offset)``: ``raw = payload >> shift & mask`` of the
        little-endian payload is valid up to ``valid_max``, "not available" from ``na_min``
        on and "error" between, and ``value = raw * scale + offset`` in SI units.
        """
        layout = self._inputs[pgn << 8]
        return layout.length, tuple(f[:6] for f in layout.fields)

    def can_filters(self) -> list[dict[str, int | bool]]:
        """Return python-can receive filters that pass the input PGNs from any sender."""
        return [{"can_id": key, "can_mask": PGN_ID_MASK, "extended": True} for key in self._inputs]

    def decode(
        self,
        arbitration_id: int,
        data: bytes | bytearray | memoryview,
        timestamp: float,
        is_extended: bool = True,
        *,
        is_remote: bool = False,
        is_error: bool = False,
        is_fd: bool = False,
    ) -> DecodeResult:
        """Decode one received frame into an SI record.

        Never raises on bad data: a frame of one of our PGNs that cannot be decoded comes
        back as :class:`Rejected`, and a field marked not available or error (see the module
        docstring) is ``nan`` with its bit set in ``na_mask`` or ``error_mask``.

        Parameters
        ----------
        arbitration_id : int
            29-bit CAN identifier; priority and source address may be anything.
        data : bytes-like
            Payload; at least the DBC message length (extra bytes are ignored).
        timestamp : float
            Receive time [s] on the bus clock, copied to ``t_s``.
        is_extended : bool
            False for an 11-bit identifier, which J1939 never uses.
        is_remote, is_error, is_fd : bool
            Flags of the received frame (as in ``can.Message``).

        Returns
        -------
        InputFrame or Rejected or None
            The record (:class:`Ebc2Frame`, :class:`HrwFrame`, ...); :class:`Rejected`
            for an error frame or a malformed frame of an input PGN; ``None`` for any other
            identifier, which is not an error.
        """
        if is_error:
            return Rejected(timestamp, arbitration_id, RejectReason.ERROR_FRAME)
        layout = self._inputs.get(arbitration_id & PGN_ID_MASK)
        if layout is None:
            return None
        if not is_extended or is_remote or is_fd or len(data) < layout.length:
            if not is_extended:
                reason = RejectReason.NOT_EXTENDED
            elif is_remote:
                reason = RejectReason.REMOTE_FRAME
            elif is_fd:
                reason = RejectReason.FD_FRAME
            else:
                reason = RejectReason.SHORT_DLC
            return Rejected(timestamp, arbitration_id, reason)
        payload = int.from_bytes(data, "little")
        values: list[float] = []
        append = values.append
        na = err = 0
        for shift, mask, valid_max, na_min, scale, offset, bit in layout.fields:
            raw = payload >> shift & mask
            if raw <= valid_max:
                append(raw * scale + offset)
            elif raw >= na_min:
                append(NAN)
                na |= bit
            else:
                append(NAN)
                err |= bit
        return layout.build(timestamp, layout.pgn, arbitration_id & 0xFF, na, err, *values)

    @property
    def input_names(self) -> tuple[str, ...]:
        """The message names :meth:`encode_input` accepts (EBC2, HRW, CCVS1, VDS, EEC1, ETC2)."""
        return tuple(self._input_encoders)

    def input_frame_id(self, name: str) -> int:
        """The DBC's identifier (default priority and source address) of input ``name``."""
        return self._input_encoder(name)[0].frame_id(None, None)

    def _input_encoder(self, name: str) -> tuple[_Encoder, tuple[str, ...]]:
        try:
            return self._input_encoders[name]
        except KeyError:
            known = ", ".join(self._input_encoders)
            raise ValueError(f"unknown input message {name!r} (known: {known})") from None

    def encode_input(
        self,
        name: str,
        values: Mapping[str, float],
        *,
        source_address: int | None = None,
        priority: int | None = None,
    ) -> tuple[int, bytes]:
        """Build an input frame (what a brake, engine, transmission or GNSS ECU sends).

        The inverse of :meth:`decode`: ``values`` are SI values named as the fields of the
        decoded record (:class:`HrwFrame` and so on), and decoding the frame gives them back
        to within one step of the DBC scaling. A value that is ``nan`` or missing from
        ``values`` is sent as not available; a number is clamped to the DBC range and
        rounded to the nearest step; unused bits are 1. See the module docstring for EBC2's
        relative speeds and EEC1's high-resolution torque.

        Parameters
        ----------
        name : str
            ``"EBC2"``, ``"HRW"``, ``"CCVS1"``, ``"VDS"``, ``"EEC1"`` or ``"ETC2"``.
        values : mapping of str to float
            For example ``{"rear_left_mps": 22.2, "rear_right_mps": 22.3}`` for HRW [m/s];
            ``{"engine_torque_pct": 74.6, "engine_speed_radps": 125.0}`` for EEC1.
        source_address, priority : int, optional
            Identifier fields; default from the DBC.

        Returns
        -------
        tuple of (int, bytes)
            29-bit arbitration id (send as extended) and the data bytes.

        Raises
        ------
        ValueError
            For an unknown message name, a field the record does not have (a misspelt name
            would otherwise be sent silently as not available), or a bad source address or
            priority.
        """
        encoder, names = self._input_encoder(name)
        for key in values:
            if key not in names:
                raise ValueError(
                    f"{name}: unknown field {key!r} (known: {', '.join(names)})"
                )
        frame_id = encoder.frame_id(source_address, priority)
        get = values.get
        if name == "EBC2":
            # SPN 90x = wheel - SPN 904, against SPN 904 as the receiver will decode it.
            front_raw = encoder.raw(0, get(names[0], NAN))
            front = encoder.value(0, front_raw)
            raws = [front_raw]
            for index, field in enumerate(names[1:], start=1):
                raws.append(encoder.raw(index, get(field, NAN) - front))
            return frame_id, encoder.pack_raw(raws)
        if name == "EEC1" and encoder.field_count == 3:
            return frame_id, self._pack_eec1(
                encoder, get("engine_torque_pct", NAN), get("engine_speed_radps", NAN)
            )
        return frame_id, encoder.pack([get(field, NAN) for field in names])

    @staticmethod
    def _pack_eec1(encoder: _Encoder, torque_pct: float, speed_radps: float) -> bytes:
        """SPN 513 (whole percent, the floor) and SPN 4154 (the fraction) of one torque."""
        speed_raw = encoder.raw(1, speed_radps)
        if torque_pct != torque_pct:
            return encoder.pack_raw([encoder.raw(0, NAN), speed_raw, encoder.raw(2, NAN)])
        lo, hi, _, offset = encoder.field_range(0)
        frac_hi, step = encoder.field_range(2)[1:3]
        per_whole = frac_hi + 1  # fraction steps in one step of SPN 513
        x = (torque_pct - offset) / step  # in fraction steps above the lowest SPN 513 value
        n = hi * per_whole if x >= hi * per_whole else lo * per_whole if x <= lo * per_whole \
            else round(x)
        return encoder.pack_raw([n // per_whole, speed_raw, n % per_whole])

    def encode_tire1(
        self,
        location: int,
        pressure_pa: float,
        temperature_degc: float,
        *,
        tire_status: int,
        threshold: int,
        sensor_enable: int = 1,
        electrical_fault: int = 0,
        extended_pressure_support: int = 1,
        leak_rate_pa_s: float = NAN,
        source_address: int | None = None,
        priority: int | None = None,
    ) -> tuple[int, bytes]:
        """Build a TIRE1 frame (PGN 65268) for one tire.

        Parameters
        ----------
        location : int
            Tire location code SPN 929 (:func:`tire_location_code`).
        pressure_pa : float
            Gauge pressure [Pa] (SPN 241, 4 kPa steps, 0-1000 kPa).
        temperature_degc : float
            Tire temperature [degC] (SPN 242).
        tire_status : int
            SPN 1698: 0 ok, 1 leak detected, 2 error, 3 not supported.
        threshold : int
            SPN 2587: 0 extreme over, 1 over, 2 no warning, 3 under, 4 extreme under
            pressure, 5 not defined, 6 error, 7 not available.
        sensor_enable : int
            SPN 1699: 0 off, 1 on, 2 not defined, 3 not supported.
        electrical_fault : int
            SPN 1697: 0 ok, 1 fault, 2 error, 3 not supported.
        extended_pressure_support : int
            SPN 6990: 1 when the same pressure is also sent in TIRE2.
        leak_rate_pa_s : float
            Air leakage rate [Pa/s] (SPN 2586); ``nan`` if not estimated.
        source_address, priority : int, optional
            Identifier fields; default from the DBC (0x33, 6).

        Returns
        -------
        tuple of (int, bytes)
            29-bit arbitration id (send as extended) and the 8 data bytes.
        """
        enc = self._tire1
        return enc.frame_id(source_address, priority), enc.pack(
            (
                location,
                pressure_pa,
                temperature_degc,
                sensor_enable,
                tire_status,
                electrical_fault,
                extended_pressure_support,
                leak_rate_pa_s,
                threshold,
            )
        )

    def encode_tire2(
        self,
        location: int,
        pressure_pa: float,
        required_pressure_pa: float = NAN,
        *,
        source_address: int | None = None,
        priority: int | None = None,
    ) -> tuple[int, bytes]:
        """Build a TIRE2 frame (PGN 64578) for one tire; bytes 6-8 are 0xFF.

        Parameters
        ----------
        location : int
            Tire location code SPN 6987 (same coding as SPN 929).
        pressure_pa : float
            Gauge pressure [Pa] (SPN 6988, 1 kPa steps, 0-64255 kPa).
        required_pressure_pa : float
            Pressure the tire should have [Pa] (SPN 6989); ``nan`` if unknown.
        source_address, priority : int, optional
            Identifier fields; default from the DBC (0x33, 6).

        Returns
        -------
        tuple of (int, bytes)
            29-bit arbitration id and the 8 data bytes.
        """
        enc = self._tire2
        return enc.frame_id(source_address, priority), enc.pack(
            (location, pressure_pa, required_pressure_pa)
        )

    def encode_estimate(
        self,
        location: int,
        pressure_pa: float,
        temperature_degc: float,
        radius_m: float,
        crr: float,
        status: int,
        quality: int,
        counter: int,
        *,
        source_address: int | None = None,
        priority: int | None = None,
    ) -> tuple[int, bytes]:
        """Build a TIREVS_EST frame (proprietary B, PGN 65346) for one tire.

        See the module docstring for the layout and ranges.

        Parameters
        ----------
        location : int
            Tire location code (SPN 929 coding).
        pressure_pa : float
            Estimated gauge pressure [Pa] (0.05 kPa steps).
        temperature_degc : float
            Estimated tire temperature [degC] (0.125 degC steps).
        radius_m : float
            Effective rolling radius [m] (0.1 mm steps).
        crr : float
            Rolling resistance coefficient [-] (5e-5 steps).
        status : int
            0 ok, 1 stale, 2 diverged or error, 3 not available.
        quality : int
            0 (lowest) to 5 (highest), 6 error, 7 not available.
        counter : int
            Alive counter; sent modulo 15 (0-14), since 15 means not available.
        source_address, priority : int, optional
            Identifier fields; default from the DBC (0x33, 6).

        Returns
        -------
        tuple of (int, bytes)
            29-bit arbitration id and the 8 data bytes.
        """
        enc = self._estimate
        return enc.frame_id(source_address, priority), enc.pack(
            (
                location,
                pressure_pa,
                temperature_degc,
                radius_m,
                crr,
                status,
                quality,
                counter % _COUNTER_MODULUS,
            )
        )
