"""Tests of tirevs.j1939.codec: the DBC files, the fast decoder/encoder and the J1939 rules.

Expected values are worked out by hand from the J1939 scaling (raw * scale + offset, then
km/h / 3.6, deg * pi / 180, rpm * 2 pi / 60); cantools serves as the reference for the fast
decoder and encoder on random payloads.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import cantools
import numpy as np
import pytest

from tirevs.errors import DbcError
from tirevs.j1939.codec import (
    Ccvs1Frame,
    Codec,
    Ebc2Frame,
    Eec1Frame,
    Etc2Frame,
    HrwFrame,
    OutputFrame,
    Rejected,
    RejectReason,
    VdsFrame,
)
from tirevs.j1939.ids import PGN_ID_MASK, tire_location_code

pytestmark = pytest.mark.timeout(10)

DBC_DIR = Path(__file__).resolve().parents[1] / "dbc"
INPUTS = DBC_DIR / "tirevs-inputs.dbc"
OUTPUTS = DBC_DIR / "tirevs-outputs.dbc"

KMH = 1 / 3.6
_RPM = 2 * math.pi / 60  # [rad/s] per [rpm]
NAN = math.nan

# Default identifiers (priority << 26 | PGN << 8 | SA) of the input messages in the DBC.
ID_EBC2 = 0x18FEBF0B
ID_HRW = 0x08FE6E0B
ID_CCVS1 = 0x18FEF100
ID_VDS = 0x18FEE81C
ID_EEC1 = 0x0CF00400
ID_ETC2 = 0x18F00503


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec.from_files([INPUTS], [OUTPUTS])


@pytest.fixture(scope="module")
def in_db() -> cantools.database.can.Database:
    return cantools.database.load_file(INPUTS, strict=True, frame_id_mask=PGN_ID_MASK)


@pytest.fixture(scope="module")
def out_db() -> cantools.database.can.Database:
    return cantools.database.load_file(OUTPUTS, strict=True, frame_id_mask=PGN_ID_MASK)


def le16(raw: int) -> list[int]:
    return [raw & 0xFF, raw >> 8]


# --------------------------------------------------------------------------------------------
# DBC files
# --------------------------------------------------------------------------------------------


def test_dbc_files_load_strict_as_extended_j1939(
    in_db: cantools.database.can.Database, out_db: cantools.database.can.Database
) -> None:
    expected = {
        "EBC2": 0x18FEBF0B,
        "HRW": 0x08FE6E0B,
        "CCVS1": 0x18FEF100,
        "VDS": 0x18FEE81C,
        "EEC1": 0x0CF00400,
        "ETC2": 0x18F00503,
        "TIRE1": 0x18FEF433,
        "TIRE2": 0x18FC4233,
        "TIREVS_EST": 0x18FF4233,
        "ADDRESS_CLAIMED": 0x18EEFF33,
        "TPRS": 0x18AEFF17,  # PDU1 to global, from the instrument cluster
        "TPRI": 0x18FDB933,
    }
    messages = {m.name: m for m in [*in_db.messages, *out_db.messages]}
    assert set(messages) == set(expected)
    for name, frame_id in expected.items():
        message = messages[name]
        assert message.frame_id == frame_id, name
        assert message.is_extended_frame, name
        assert message.protocol == "j1939", name
        assert message.length == 8, name


def test_output_cycle_times_are_what_the_shipped_configs_send(
    out_db: cantools.database.can.Database,
) -> None:
    """GenMsgCycleTime as SavvyCAN and Vector tools read it: per tire location (the
    messages carry one tire each), TIREVS_EST every 1 / estimate_rate_hz, TIRE1 and TIRE2
    every tire_period_s; and the J1939 attributes those tools match on."""
    import yaml

    root = DBC_DIR.parent
    by_name = {m.name: m for m in out_db.messages}
    configs = [*sorted((root / "configs").glob("*.yaml")), root / "docker" / "tirevs.yaml"]
    rates = []
    for path in configs:
        data = yaml.safe_load(path.read_text()) or {}
        if "wheels" not in data:
            continue  # not a service configuration (the truck, Table III)
        output = data.get("output") or {}
        rates.append(path.name)
        assert by_name["TIREVS_EST"].cycle_time == pytest.approx(
            1000.0 / output.get("estimate_rate_hz", 10.0)), path
        for name in ("TIRE1", "TIRE2"):
            assert by_name[name].cycle_time == pytest.approx(
                1000.0 * output.get("tire_period_s", 10.0)), (path, name)
    assert {"paper-truck-virtual.yaml", "tirevs.yaml"} <= set(rates)
    assert out_db.dbc.attributes["ProtocolType"].value == "J1939"
    frame_format = out_db.dbc.attribute_definitions["VFrameFormat"]
    assert frame_format.choices[3] == "J1939PG"
    for m in out_db.messages:
        assert m.dbc.attributes["VFrameFormat"].value == 3, m.name


def test_estimate_layout_fills_64_bits_and_reserves_all_ones(
    out_db: cantools.database.can.Database,
) -> None:
    message = out_db.get_message_by_name("TIREVS_EST")
    assert sum(s.length for s in message.signals) == 64
    for signal in message.signals:
        if signal.choices is None and signal.name not in (
            "TireLocation",
            "EstimateQuality",
            "AliveCounter",
        ):
            raw_max = round((signal.maximum - signal.offset) / signal.scale)
            assert raw_max >> (signal.length - 8) <= 0xFA, signal.name


def test_codec_lists_input_pgns_and_cycle_times(codec: Codec) -> None:
    assert codec.input_pgns == {65215, 65134, 65265, 65256, 61444, 61445}
    assert codec.input_cycle_time_s[65134] == pytest.approx(0.020)
    assert codec.input_cycle_time_s[65256] == pytest.approx(1.0)
    filters = codec.can_filters()
    assert {f["can_id"] for f in filters} == {pgn << 8 for pgn in codec.input_pgns}
    assert all(f["can_mask"] == PGN_ID_MASK and f["extended"] for f in filters)


# --------------------------------------------------------------------------------------------
# Decoding known payloads
# --------------------------------------------------------------------------------------------


def test_decode_ebc2_gives_absolute_wheel_speeds(codec: Codec) -> None:
    # Front axle 0x5000 = 20480 / 256 = 80 km/h; relative raw r -> r/16 - 7.8125 km/h.
    data = bytes([*le16(0x5000), 125, 126, 144, 100, 1, 249])
    frame = codec.decode(ID_EBC2, data, 12.5)
    assert isinstance(frame, Ebc2Frame)
    assert (frame.t_s, frame.pgn, frame.source_address) == (12.5, 65215, 0x0B)
    assert (frame.na_mask, frame.error_mask) == (0, 0)
    expected_kmh = {
        "front_axle_mps": 80.0,
        "front_left_mps": 80.0,  # 125/16 - 7.8125 = 0
        "front_right_mps": 80.0625,
        "rear_left_mps": 81.1875,  # 144/16 - 7.8125 = 1.1875
        "rear_right_mps": 78.4375,  # 100/16 - 7.8125 = -1.5625
        "rear2_left_mps": 72.25,  # the range's second and last-but-one steps
        "rear2_right_mps": 87.75,
    }
    for name, kmh in expected_kmh.items():
        assert getattr(frame, name) == pytest.approx(kmh / 3.6, rel=1e-12), name


def test_ebc2_relative_speed_at_its_range_end_is_not_a_measurement(codec: Codec) -> None:
    # raw 0 and 250 are -7.8125 and +7.8125 km/h: a wheel that far from the front axle is
    # clamped by its sender, its speed unknown (a 20 % loss on a drive axle read through a
    # 0.50 m brake radius passes +7.8 km/h at 80 km/h)
    data = bytes([*le16(0x5000), 0, 125, 250, 100, 249, 1])
    frame = codec.decode(ID_EBC2, data, 1.0)
    assert frame.na_mask == 0b0000_1010 and frame.error_mask == 0
    assert math.isnan(frame.front_left_mps) and math.isnan(frame.rear_left_mps)
    assert frame.front_right_mps == pytest.approx(80.0 / 3.6, rel=1e-12)
    assert frame.rear2_left_mps == pytest.approx(87.75 / 3.6, rel=1e-12)


def test_decode_hrw(codec: Codec) -> None:
    data = bytes([*le16(0x5000), *le16(0x5010), *le16(0x0100), *le16(0xFAFF)])
    frame = codec.decode(ID_HRW, data, 1.0)
    assert isinstance(frame, HrwFrame)
    assert frame.pgn == 65134 and frame.source_address == 0x0B
    np.testing.assert_allclose(
        [frame.front_left_mps, frame.front_right_mps, frame.rear_left_mps, frame.rear_right_mps],
        np.array([80.0, 80.0625, 1.0, 64255 / 256]) / 3.6,
        rtol=1e-12,
    )
    assert (frame.na_mask, frame.error_mask) == (0, 0)


def test_decode_ccvs1(codec: Codec) -> None:
    data = bytes([0xFF, *le16(12800), 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])  # 12800/256 = 50 km/h
    frame = codec.decode(ID_CCVS1, data, 1.0)
    assert isinstance(frame, Ccvs1Frame)
    assert frame.vehicle_speed_mps == pytest.approx(50 / 3.6, rel=1e-12)


def test_decode_vds(codec: Codec) -> None:
    # 40 km/h = 10240 raw; pitch 2 deg = (2 + 200) * 128 = 25856 raw.
    data = bytes([0xFF, 0xFF, *le16(10240), *le16(25856), 0xFF, 0xFF])
    frame = codec.decode(ID_VDS, data, 1.0)
    assert isinstance(frame, VdsFrame)
    assert frame.gnss_speed_mps == pytest.approx(40 / 3.6, rel=1e-12)
    assert frame.pitch_rad == pytest.approx(math.radians(2.0), rel=1e-12)
    nose_down = codec.decode(ID_VDS, bytes([0xFF, 0xFF, 0, 0, *le16(25344), 0xFF, 0xFF]), 1.0)
    assert isinstance(nose_down, VdsFrame)
    assert nose_down.pitch_rad == pytest.approx(math.radians(-2.0), rel=1e-12)


def test_decode_eec1(codec: Codec) -> None:
    # Torque 175 - 125 = 50 %; engine speed 1200 rpm = 9600 raw at 0.125 rpm/bit.
    data = bytes([0xFF, 0xFF, 175, *le16(9600), 0xFF, 0xFF, 0xFF])
    frame = codec.decode(ID_EEC1, data, 1.0)
    assert isinstance(frame, Eec1Frame)
    assert frame.engine_torque_pct == pytest.approx(50.0)
    assert frame.engine_speed_radps == pytest.approx(1200 * 2 * math.pi / 60, rel=1e-12)


def test_decode_etc2(codec: Codec) -> None:
    # Gear ratio 3500 * 0.001 = 3.5; current gear 130 - 125 = 5, 124 - 125 = -1 (reverse).
    frame = codec.decode(ID_ETC2, bytes([0xFF, *le16(3500), 130, 0xFF, 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Etc2Frame)
    assert frame.gear_ratio == pytest.approx(3.5, rel=1e-12)
    assert frame.current_gear == 5.0
    reverse = codec.decode(ID_ETC2, bytes([0xFF, *le16(3500), 124, 0xFF, 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(reverse, Etc2Frame)
    assert reverse.current_gear == -1.0


@pytest.mark.parametrize(
    "arbitration_id",
    [ID_HRW, 0x18FE6E0B, 0x0CFE6E21, 0x1CFE6EFE, 0x00FE6E00, 0x1CFE6E33],
)
def test_any_source_address_and_priority_decode_the_same(codec: Codec, arbitration_id: int) -> None:
    data = bytes([*le16(0x5000), *le16(0x5010), *le16(0x0100), *le16(0x1234)])
    reference = codec.decode(ID_HRW, data, 3.0)
    frame = codec.decode(arbitration_id, data, 3.0)
    assert isinstance(frame, HrwFrame) and isinstance(reference, HrwFrame)
    assert frame.values() == reference.values()
    assert frame.source_address == arbitration_id & 0xFF


def test_decode_accepts_bytearray_memoryview_and_longer_data(codec: Codec) -> None:
    data = bytes([*le16(0x5000), *le16(0x5010), *le16(0x0100), *le16(0x1234)])
    reference = codec.decode(ID_HRW, data, 3.0)
    for other in (bytearray(data), memoryview(data), data + b"\x00\x00"):
        assert codec.decode(ID_HRW, other, 3.0) == reference


# --------------------------------------------------------------------------------------------
# Not available, error, rejected
# --------------------------------------------------------------------------------------------


def test_hrw_not_available_error_and_reserved_give_nan(codec: Codec) -> None:
    # Most significant byte: 0xFF n/a, 0xFE error, 0xFB reserved; 0xFA is still valid.
    data = bytes([0x00, 0xFF, 0x12, 0xFE, 0x00, 0xFB, 0xFF, 0xFA])
    frame = codec.decode(ID_HRW, data, 1.0)
    assert isinstance(frame, HrwFrame)
    assert math.isnan(frame.front_left_mps)
    assert math.isnan(frame.front_right_mps)
    assert math.isnan(frame.rear_left_mps)
    assert frame.rear_right_mps == pytest.approx(0xFAFF / 256 / 3.6, rel=1e-12)
    assert frame.na_mask == 0b0001
    assert frame.error_mask == 0b0110


def test_all_ones_frames_are_entirely_not_available(codec: Codec) -> None:
    for arbitration_id in (ID_EBC2, ID_HRW, ID_CCVS1, ID_VDS, ID_EEC1, ID_ETC2):
        frame = codec.decode(arbitration_id, b"\xff" * 8, 1.0)
        assert frame is not None and not isinstance(frame, Rejected)
        assert all(math.isnan(v) for v in frame.values().values()), frame
        assert frame.na_mask == (1 << len(frame.VALUE_FIELDS)) - 1
        assert frame.error_mask == 0


def test_ebc2_missing_relative_or_front_speed(codec: Codec) -> None:
    data = bytes([*le16(0x5000), 0xFF, 0xFE, 125, 125, 125, 125])
    frame = codec.decode(ID_EBC2, data, 1.0)
    assert isinstance(frame, Ebc2Frame)
    assert math.isnan(frame.front_left_mps) and math.isnan(frame.front_right_mps)
    assert frame.rear_left_mps == pytest.approx(80 / 3.6, rel=1e-12)
    assert (frame.na_mask, frame.error_mask) == (0b0000010, 0b0000100)

    # Front axle speed in error: every absolute wheel speed is in error, none is a number.
    frame = codec.decode(ID_EBC2, bytes([0x00, 0xFE, 125, 0xFF, 125, 125, 125, 125]), 1.0)
    assert isinstance(frame, Ebc2Frame)
    assert all(math.isnan(v) for v in frame.values().values())
    assert (frame.na_mask, frame.error_mask) == (0, 0b1111111)

    # Front axle speed not available; a wheel that is itself in error stays in error.
    frame = codec.decode(ID_EBC2, bytes([0x00, 0xFF, 0xFE, 125, 125, 125, 125, 125]), 1.0)
    assert isinstance(frame, Ebc2Frame)
    assert (frame.na_mask, frame.error_mask) == (0b1111101, 0b0000010)


def test_etc2_park_is_not_a_gear(codec: Codec) -> None:
    frame = codec.decode(ID_ETC2, bytes([0xFF, *le16(3500), 0xFB, 0xFF, 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Etc2Frame)
    assert math.isnan(frame.current_gear)
    assert frame.error_mask == 0b10


@pytest.mark.parametrize("length", range(8))
def test_short_dlc_is_rejected(codec: Codec, length: int) -> None:
    result = codec.decode(ID_HRW, bytes(length), 7.0)
    assert result == Rejected(7.0, ID_HRW, RejectReason.SHORT_DLC)


def test_bad_frame_kinds_are_rejected(codec: Codec) -> None:
    data = bytes(8)
    cases = [
        ({"is_extended": False}, RejectReason.NOT_EXTENDED),
        ({"is_remote": True}, RejectReason.REMOTE_FRAME),
        ({"is_fd": True}, RejectReason.FD_FRAME),
        ({"is_error": True}, RejectReason.ERROR_FRAME),
    ]
    for flags, reason in cases:
        result = codec.decode(ID_EEC1, data, 2.0, **flags)
        assert isinstance(result, Rejected), flags
        assert result.reason is reason


def test_unknown_ids_return_none(codec: Codec) -> None:
    assert codec.decode(0x18FECA00, bytes(8), 1.0) is None  # DM1
    assert codec.decode(0x18FEF433, bytes(8), 1.0) is None  # our own TIRE1
    assert codec.decode(0x123, bytes(8), 1.0, is_extended=False) is None
    assert codec.decode(0x18FEBE0B, bytes(2), 1.0) is None  # unknown id: not even DLC-checked
    assert codec.decode(0x19FE6E0B, bytes(8), 1.0) is None  # data page 1: another PGN than HRW


def test_decode_never_raises_on_random_frames(codec: Codec) -> None:
    rng = random.Random(1)
    ids = [ID_EBC2, ID_HRW, ID_CCVS1, ID_VDS, ID_EEC1, ID_ETC2, 0x18FECA00]
    for _ in range(500):
        arbitration_id = rng.choice(ids) & ~0xFF | rng.randrange(256)
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        result = codec.decode(arbitration_id, data, 0.0)
        if len(data) < 8 and result is not None:
            assert isinstance(result, Rejected)


# --------------------------------------------------------------------------------------------
# Fast decoder against cantools
# --------------------------------------------------------------------------------------------


def _j1939_valid(raw: int, length: int) -> bool:
    if length >= 8:
        return raw >> (length - 8) <= 0xFA
    return raw <= (1 << length) - 3


def _j1939_na(raw: int, length: int) -> bool:
    if length >= 8:
        return raw >> (length - 8) == 0xFF
    return raw == (1 << length) - 1


# record field -> (DBC signals it is built from, SI conversion of their sum)
REFERENCE = {
    "EBC2": {
        "front_axle_mps": (("FrontAxleSpeed",), KMH),
        "front_left_mps": (("FrontAxleSpeed", "RelSpeedFrontLeft"), KMH),
        "front_right_mps": (("FrontAxleSpeed", "RelSpeedFrontRight"), KMH),
        "rear_left_mps": (("FrontAxleSpeed", "RelSpeedRear1Left"), KMH),
        "rear_right_mps": (("FrontAxleSpeed", "RelSpeedRear1Right"), KMH),
        "rear2_left_mps": (("FrontAxleSpeed", "RelSpeedRear2Left"), KMH),
        "rear2_right_mps": (("FrontAxleSpeed", "RelSpeedRear2Right"), KMH),
    },
    "HRW": {
        "front_left_mps": (("FrontLeftWheelSpeed",), KMH),
        "front_right_mps": (("FrontRightWheelSpeed",), KMH),
        "rear_left_mps": (("RearLeftWheelSpeed",), KMH),
        "rear_right_mps": (("RearRightWheelSpeed",), KMH),
    },
    "CCVS1": {"vehicle_speed_mps": (("WheelBasedVehicleSpeed",), KMH)},
    "VDS": {
        "gnss_speed_mps": (("NavigationBasedVehicleSpeed",), KMH),
        "pitch_rad": (("Pitch",), math.pi / 180),
    },
    "EEC1": {
        "engine_torque_pct": (("ActualEnginePercentTorque",), 1.0),
        "engine_speed_radps": (("EngineSpeed",), 2 * math.pi / 60),
    },
    "ETC2": {
        "gear_ratio": (("TransActualGearRatio",), 1.0),
        "current_gear": (("TransCurrentGear",), 1.0),
    },
}


HIGH_RES = "ActualEnginePercentTorqueHighRes"  # SPN 4154, 0-7 valid, 8-15 not available


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_fast_decoder_matches_cantools_on_random_payloads(
    codec: Codec, in_db: cantools.database.can.Database, name: str
) -> None:
    message = in_db.get_message_by_name(name)
    lengths = {s.name: s.length for s in message.signals}
    rng = np.random.default_rng(sorted(REFERENCE).index(name))
    compared = 0
    for payload in rng.integers(0, 256, size=(300, 8), dtype=np.uint8):
        data = payload.tobytes()
        # Random source address and priority; cantools looks up by the masked id.
        arbitration_id = message.frame_id & PGN_ID_MASK | int(rng.integers(0, 8)) << 26 | 0x42
        physical = in_db.get_message_by_frame_id(arbitration_id).decode(data, decode_choices=False)
        raw = message.decode(data, decode_choices=False, scaling=False)
        frame = codec.decode(arbitration_id, data, 0.5)
        assert frame is not None and not isinstance(frame, Rejected)
        assert frame.source_address == 0x42
        for index, (field, (signals, factor)) in enumerate(REFERENCE[name].items()):
            value = getattr(frame, field)
            bit = 1 << index
            # EBC2's relative speeds at their range's ends are the sender's clamp
            clamped = any(s.startswith("RelSpeed") and raw[s] in (0, 250) for s in signals)
            valid = all(_j1939_valid(raw[s], lengths[s]) for s in signals)
            if valid and clamped:
                assert math.isnan(value) and frame.na_mask & bit, field
                assert not frame.error_mask & bit, field
            elif valid:
                expected = sum(physical[s] for s in signals) * factor
                if field == "engine_torque_pct" and raw[HIGH_RES] <= 7:
                    expected += physical[HIGH_RES]  # SPN 4154 adds its fraction when valid
                assert value == pytest.approx(expected, rel=1e-12, abs=1e-12), field
                assert not (frame.na_mask | frame.error_mask) & bit
                compared += 1
            else:
                assert math.isnan(value), field
                is_na = [_j1939_na(raw[s], lengths[s]) for s in signals]
                invalid = [not _j1939_valid(raw[s], lengths[s]) for s in signals]
                errored = any(bad and not na for bad, na in zip(invalid, is_na, strict=True))
                assert bool(frame.error_mask & bit) == errored, field
                assert bool(frame.na_mask & bit) == (not errored), field
    assert compared > 250 * len(REFERENCE[name])


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------


def test_default_and_explicit_identifiers(codec: Codec) -> None:
    assert codec.encode_tire1(0x00, 800e3, 20.0, tire_status=0, threshold=2)[0] == 0x18FEF433
    assert codec.encode_tire2(0x00, 800e3)[0] == 0x18FC4233
    assert codec.encode_estimate(0, 800e3, 20.0, 0.5, 0.006, 0, 5, 0)[0] == 0x18FF4233
    frame_id, _ = codec.encode_tire1(
        0x00, 800e3, 20.0, tire_status=0, threshold=2, source_address=0x40, priority=3
    )
    assert frame_id == 0x0CFEF440
    with pytest.raises(ValueError, match="source address"):
        codec.encode_tire2(0, 1.0, source_address=0xFF)
    with pytest.raises(ValueError, match="priority"):
        codec.encode_tire2(0, 1.0, priority=8)


def test_tire1_known_frame(codec: Codec) -> None:
    # Location 0x12; 848 kPa = raw 212; 40 degC = (40 + 273) * 32 = 10016 = 0x2720;
    # enable 1, status 0, fault 0, extended support 1 -> 0b01_00_00_01; leak 12.3 Pa/s = 123;
    # bits 56-60 unused (1s), threshold 2 at bit 61 -> 0b010_11111.
    _, data = codec.encode_tire1(0x12, 848e3, 40.0, tire_status=0, threshold=2, leak_rate_pa_s=12.3)
    assert data == bytes([0x12, 212, 0x20, 0x27, 0b0100_0001, 123, 0, 0b0101_1111])


def test_tire2_unused_bytes_are_ff(codec: Codec) -> None:
    _, data = codec.encode_tire2(0x13, 1234e3, 900e3)
    assert data == bytes([0x13, *le16(1234), *le16(900), 0xFF, 0xFF, 0xFF])


def _tire1_values(rng: random.Random) -> tuple[dict[str, float], dict[str, float]]:
    si = {
        "location": rng.randrange(251),
        "pressure_pa": rng.uniform(0, 1000e3),
        "temperature_degc": rng.uniform(-273, 1734.9),
        "sensor_enable": rng.randrange(4),
        "tire_status": rng.randrange(4),
        "electrical_fault": rng.randrange(4),
        "extended_pressure_support": rng.randrange(4),
        "leak_rate_pa_s": rng.uniform(0, 6425.5),
        "threshold": rng.randrange(8),
    }
    dbc = {
        "TireLocation": si["location"],
        "TirePressure": si["pressure_pa"] / 1000,
        "TireTemperature": si["temperature_degc"],
        "TireSensorEnableStatus": si["sensor_enable"],
        "TireStatus": si["tire_status"],
        "TireSensorElectricalFault": si["electrical_fault"],
        "ExtendedTirePressureSupport": si["extended_pressure_support"],
        "TireAirLeakageRate": si["leak_rate_pa_s"],
        "TirePressureThresholdDetection": si["threshold"],
    }
    return si, dbc


def _estimate_values(rng: random.Random) -> tuple[list[float], dict[str, float]]:
    args = [
        rng.randrange(251),
        rng.uniform(0, 3212.75e3),
        rng.uniform(-50, 200.875),
        rng.uniform(0.3, 0.7015),
        rng.uniform(0, 0.0125),
        rng.randrange(4),
        rng.randrange(8),
        rng.randrange(15),
    ]
    dbc = {
        "TireLocation": args[0],
        "TirePressure": args[1] / 1000,
        "TireTemperature": args[2],
        "EffectiveRadius": args[3],
        "RollingResistanceCoeff": args[4],
        "EstimatorStatus": args[5],
        "EstimateQuality": args[6],
        "AliveCounter": args[7],
    }
    return args, dbc


def test_encoders_match_cantools(codec: Codec, out_db: cantools.database.can.Database) -> None:
    rng = random.Random(7)
    for _ in range(300):
        si, dbc = _tire1_values(rng)
        location = si.pop("location")
        pressure = si.pop("pressure_pa")
        temperature = si.pop("temperature_degc")
        _, data = codec.encode_tire1(location, pressure, temperature, **si)  # type: ignore[arg-type]
        assert data == out_db.encode_message("TIRE1", dbc, padding=True, strict=True)

        args = [rng.randrange(251), rng.uniform(0, 64255e3), rng.uniform(0, 64255e3)]
        _, data = codec.encode_tire2(*args)
        reference = {
            "TireLocation": args[0],
            "TirePressureExtendedRange": args[1] / 1000,
            "RequiredTirePressure": args[2] / 1000,
        }
        assert data == out_db.encode_message("TIRE2", reference, padding=True, strict=True)

        est_args, dbc = _estimate_values(rng)
        _, data = codec.encode_estimate(*est_args)
        assert data == out_db.encode_message("TIREVS_EST", dbc, padding=True, strict=True)


def test_round_trip_within_one_lsb(codec: Codec, out_db: cantools.database.can.Database) -> None:
    rng = random.Random(11)
    tire1 = out_db.get_message_by_name("TIRE1")
    est = out_db.get_message_by_name("TIREVS_EST")
    for _ in range(200):
        si, dbc = _tire1_values(rng)
        location = si.pop("location")
        pressure = si.pop("pressure_pa")
        temperature = si.pop("temperature_degc")
        _, data = codec.encode_tire1(location, pressure, temperature, **si)  # type: ignore[arg-type]
        decoded = tire1.decode(data, decode_choices=False)
        for signal in tire1.signals:
            assert abs(decoded[signal.name] - dbc[signal.name]) <= signal.scale, signal.name

        est_args, dbc = _estimate_values(rng)
        _, data = codec.encode_estimate(*est_args)
        decoded = est.decode(data, decode_choices=False)
        for signal in est.signals:
            assert abs(decoded[signal.name] - dbc[signal.name]) <= signal.scale, signal.name


def test_nan_is_sent_as_not_available(codec: Codec, out_db: cantools.database.can.Database) -> None:
    _, data = codec.encode_tire1(0x10, NAN, NAN, tire_status=0, threshold=2)
    raw = out_db.get_message_by_name("TIRE1").decode(data, decode_choices=False, scaling=False)
    assert raw["TirePressure"] == 0xFF
    assert raw["TireTemperature"] == 0xFFFF
    assert raw["TireAirLeakageRate"] == 0xFFFF  # the default leak rate is nan
    assert data[1] == 0xFF and data[2:4] == b"\xff\xff" and data[5:7] == b"\xff\xff"
    assert data[7] & 0b1_1111 == 0b1_1111  # unused bits 56-60

    _, data = codec.encode_tire2(0x10, NAN)
    assert data == bytes([0x10]) + b"\xff" * 7

    _, data = codec.encode_estimate(0x10, NAN, NAN, NAN, NAN, 0, 5, 1)
    raw = out_db.get_message_by_name("TIREVS_EST").decode(data, decode_choices=False, scaling=False)
    assert raw["TirePressure"] == 0xFFFF
    assert raw["TireTemperature"] == 0x7FF
    assert raw["EffectiveRadius"] == 0xFFF
    assert raw["RollingResistanceCoeff"] == 0xFF
    assert (raw["EstimatorStatus"], raw["EstimateQuality"], raw["AliveCounter"]) == (0, 5, 1)


def test_values_are_clamped_not_wrapped(
    codec: Codec, out_db: cantools.database.can.Database
) -> None:
    tire1 = out_db.get_message_by_name("TIRE1")

    def tire1_raw(pressure_pa: float, temperature_degc: float, leak: float) -> dict[str, int]:
        _, data = codec.encode_tire1(
            0x10, pressure_pa, temperature_degc, tire_status=0, threshold=2, leak_rate_pa_s=leak
        )
        return tire1.decode(data, decode_choices=False, scaling=False)  # type: ignore[return-value]

    raw = tire1_raw(2000e3, 5000.0, 1e9)  # 2000 kPa -> 1000 kPa
    assert (raw["TirePressure"], raw["TireTemperature"], raw["TireAirLeakageRate"]) == (
        250,
        64255,
        64255,
    )
    raw = tire1_raw(-50e3, -500.0, -1.0)
    assert (raw["TirePressure"], raw["TireTemperature"], raw["TireAirLeakageRate"]) == (0, 0, 0)
    raw = tire1_raw(math.inf, -math.inf, math.inf)
    assert (raw["TirePressure"], raw["TireTemperature"], raw["TireAirLeakageRate"]) == (
        250,
        0,
        64255,
    )

    est = out_db.get_message_by_name("TIREVS_EST")
    _, data = codec.encode_estimate(0x10, 1e9, 1000.0, 1.0, 1.0, 0, 5, 1)
    decoded = est.decode(data, decode_choices=False)
    assert decoded["TirePressure"] == pytest.approx(3212.75)
    assert decoded["TireTemperature"] == pytest.approx(200.875)
    assert decoded["EffectiveRadius"] == pytest.approx(0.7015)
    assert decoded["RollingResistanceCoeff"] == pytest.approx(0.0125)
    _, data = codec.encode_estimate(0x10, -1.0, -100.0, 0.1, -1.0, 0, 5, 1)
    decoded = est.decode(data, decode_choices=False)
    assert decoded["TirePressure"] == 0
    assert decoded["TireTemperature"] == pytest.approx(-50.0)
    assert decoded["EffectiveRadius"] == pytest.approx(0.3)
    assert decoded["RollingResistanceCoeff"] == 0


def test_codes_out_of_range_are_sent_as_not_available(
    codec: Codec, out_db: cantools.database.can.Database
) -> None:
    # Clamping a code could turn it into another meaning (threshold -1 -> 0 "extreme over").
    _, data = codec.encode_tire1(300, 800e3, 20.0, tire_status=-1, threshold=9, sensor_enable=7)
    raw = out_db.get_message_by_name("TIRE1").decode(data, decode_choices=False, scaling=False)
    assert raw["TireLocation"] == 0xFF
    assert raw["TireStatus"] == 3
    assert raw["TirePressureThresholdDetection"] == 7
    assert raw["TireSensorEnableStatus"] == 3
    assert raw["TirePressure"] == 200


def test_estimate_counter_wraps_at_15(codec: Codec) -> None:
    counters = [
        codec.encode_estimate(0, 1e5, 20.0, 0.5, 0.005, 0, 5, n)[1][7] >> 4
        for n in (0, 14, 15, 16, 31)
    ]
    assert counters == [0, 14, 0, 1, 1]


# output signal -> (the name decode_output gives its value, SI per DBC unit; None: a code)
OUTPUT_KEYS = {
    "TIRE1": {
        "TireLocation": ("location", None),
        "TirePressure": ("pressure_pa", 1000.0),
        "TireTemperature": ("temperature_degc", 1.0),
        "TireSensorEnableStatus": ("sensor_enable", None),
        "TireStatus": ("tire_status", None),
        "TireSensorElectricalFault": ("electrical_fault", None),
        "ExtendedTirePressureSupport": ("extended_pressure_support", None),
        "TireAirLeakageRate": ("leak_rate_pa_s", 1.0),
        "TirePressureThresholdDetection": ("threshold", None),
    },
    "TIRE2": {
        "TireLocation": ("location", None),
        "TirePressureExtendedRange": ("pressure_pa", 1000.0),
        "RequiredTirePressure": ("required_pressure_pa", 1000.0),
    },
    "TIREVS_EST": {
        "TireLocation": ("location", None),
        "TirePressure": ("pressure_pa", 1000.0),
        "TireTemperature": ("temperature_degc", 1.0),
        "EffectiveRadius": ("radius_m", 1.0),
        "RollingResistanceCoeff": ("crr", 1.0),
        "EstimatorStatus": ("status", None),
        "EstimateQuality": ("quality", None),
        "AliveCounter": ("counter", None),
    },
}


@pytest.mark.parametrize("name", sorted(OUTPUT_KEYS))
def test_decode_output_matches_cantools_on_random_payloads(
    codec: Codec, out_db: cantools.database.can.Database, name: str
) -> None:
    message = out_db.get_message_by_name(name)
    rng = np.random.default_rng(sorted(OUTPUT_KEYS).index(name))
    for payload in rng.integers(0, 256, size=(300, 8), dtype=np.uint8):
        data = payload.tobytes()
        arbitration_id = message.frame_id & PGN_ID_MASK | int(rng.integers(0, 8)) << 26 | 0x42
        physical = message.decode(data, decode_choices=False)
        raw = message.decode(data, decode_choices=False, scaling=False)
        frame = codec.decode_output(arbitration_id, data, 0.5)
        assert isinstance(frame, OutputFrame)
        assert (frame.name, frame.source_address, frame.t_s) == (name, 0x42, 0.5)
        assert frame.pgn == message.frame_id >> 8 & 0x3FFFF
        assert set(frame.values) == {key for key, _ in OUTPUT_KEYS[name].values()}
        for signal in message.signals:
            key, factor = OUTPUT_KEYS[name][signal.name]
            value = frame.values[key]
            if factor is None:
                assert value == raw[signal.name], signal.name
            elif _j1939_valid(raw[signal.name], signal.length):
                expected = physical[signal.name] * factor
                assert value == pytest.approx(expected, rel=1e-12, abs=1e-12), signal.name
            else:
                assert math.isnan(value), signal.name


def test_decode_output_inverts_the_encoders(codec: Codec) -> None:
    arb, data = codec.encode_estimate(0x13, 812.34e3, 31.3, 0.51234, 0.00613, 1, 4, 22)
    frame = codec.decode_output(arb, data, 2.0)
    assert isinstance(frame, OutputFrame) and frame.name == "TIREVS_EST"
    v = frame.values
    assert (v["location"], v["status"], v["quality"], v["counter"]) == (0x13, 1, 4, 7)
    assert v["pressure_pa"] == pytest.approx(812.34e3, abs=25.0)  # half a 0.05 kPa step
    assert v["temperature_degc"] == pytest.approx(31.3, abs=0.0625)
    assert v["radius_m"] == pytest.approx(0.51234, abs=0.5e-4)
    assert v["crr"] == pytest.approx(0.00613, abs=2.5e-5)
    arb, data = codec.encode_tire1(0x13, 600e3, NAN, tire_status=0, threshold=3)
    frame = codec.decode_output(arb, data, 2.0)
    assert isinstance(frame, OutputFrame) and frame.name == "TIRE1"
    assert frame.values["pressure_pa"] == 600e3 and frame.values["threshold"] == 3
    assert math.isnan(frame.values["temperature_degc"])
    arb, data = codec.encode_tire2(0x13, 600e3)
    frame = codec.decode_output(arb, data, 2.0)
    assert isinstance(frame, OutputFrame) and frame.values["pressure_pa"] == 600e3
    assert math.isnan(frame.values["required_pressure_pa"])


def test_decode_output_ignores_other_frames_and_rejects_short_ones(codec: Codec) -> None:
    assert codec.decode_output(ID_HRW, bytes(8), 1.0) is None
    arb, data = codec.encode_tire2(0x13, 600e3)
    short = codec.decode_output(arb, data[:7], 1.0)
    assert isinstance(short, Rejected) and short.reason is RejectReason.SHORT_DLC


def test_tire_location_code() -> None:
    assert tire_location_code(0, 0) == 0x00
    assert tire_location_code(1, 3) == 0x13
    assert tire_location_code(15, 10) == 0xFA
    for axle, position in [(15, 11), (16, 0), (0, 16), (-1, 0)]:
        with pytest.raises(ValueError):
            tire_location_code(axle, position)


# --------------------------------------------------------------------------------------------
# EEC1 high-resolution torque (SPN 4154: byte 1 bits 5-8, 0.125 %/bit, 0-0.875 %)
# --------------------------------------------------------------------------------------------


def test_eec1_high_resolution_fraction_is_added_to_spn_513(codec: Codec) -> None:
    # High nibble 5 -> 0.625 %; low nibble (engine torque mode, not read) all ones.
    frame = codec.decode(ID_EEC1, bytes([0x5F, 0xFF, 175, *le16(9600), 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Eec1Frame)
    assert frame.engine_torque_pct == 50.625
    assert (frame.na_mask, frame.error_mask) == (0, 0)
    # The fraction is never negative: -10.5 % is SPN 513 = 114 - 125 = -11 % plus 0.5 %.
    frame = codec.decode(ID_EEC1, bytes([0x4F, 0xFF, 114, *le16(9600), 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Eec1Frame)
    assert frame.engine_torque_pct == -10.5


@pytest.mark.parametrize("nibble", [8, 13, 14, 15])
def test_eec1_fraction_not_available_leaves_spn_513_alone(codec: Codec, nibble: int) -> None:
    data = bytes([nibble << 4 | 0xF, 0xFF, 175, *le16(9600), 0xFF, 0xFF, 0xFF])
    frame = codec.decode(ID_EEC1, data, 1.0)
    assert isinstance(frame, Eec1Frame)
    assert frame.engine_torque_pct == 50.0
    assert (frame.na_mask, frame.error_mask) == (0, 0)


def test_eec1_fraction_without_spn_513_is_not_available(codec: Codec) -> None:
    frame = codec.decode(ID_EEC1, bytes([0x3F, 0xFF, 0xFF, *le16(9600), 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Eec1Frame)
    assert math.isnan(frame.engine_torque_pct)
    assert (frame.na_mask, frame.error_mask) == (0b01, 0)


def _without_high_res(tmp_path: Path) -> Path:
    lines = [line for line in INPUTS.read_text().splitlines() if HIGH_RES not in line]
    path = tmp_path / INPUTS.name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_dbc_without_spn_4154_reads_and_writes_whole_percent(tmp_path: Path) -> None:
    codec = Codec.from_files([_without_high_res(tmp_path)], [OUTPUTS])
    frame = codec.decode(ID_EEC1, bytes([0x5F, 0xFF, 175, *le16(9600), 0xFF, 0xFF, 0xFF]), 1.0)
    assert isinstance(frame, Eec1Frame)
    assert frame.engine_torque_pct == 50.0  # bits 4-7 are not a signal of this DBC
    _, data = codec.encode_input("EEC1", {"engine_torque_pct": 74.6})
    assert data == bytes([0xFF, 0xFF, 75 + 125, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])


def test_fraction_that_does_not_fill_one_percent_is_refused(tmp_path: Path) -> None:
    path = _edited_copy(tmp_path, INPUTS, "(0.125,0) [0|0.875]", "(0.1,0) [0|0.7]")
    with pytest.raises(DbcError, match=r"EEC1 \(PGN 61444\): signal ActualEnginePercentTorqueHi"):
        Codec.from_files([path], [OUTPUTS])


# --------------------------------------------------------------------------------------------
# Input encoders (what the bus simulator sends)
# --------------------------------------------------------------------------------------------

# record field -> (DBC signal, SI per DBC unit) for the messages whose fields map one to one
DIRECT = {
    name: {field: (signals[0], factor) for field, (signals, factor) in fields.items()}
    for name, fields in REFERENCE.items()
    if name not in ("EBC2", "EEC1")
}


def _random_record(rng: random.Random, name: str) -> dict[str, float]:
    def kmh() -> float:
        return rng.uniform(0.0, 250.99) / 3.6

    if name == "EBC2":
        front = rng.uniform(10.0, 240.0) / 3.6
        values = {"front_axle_mps": front}
        for field in Ebc2Frame.VALUE_FIELDS[1:]:
            values[field] = front + rng.uniform(-7.75, 7.75) / 3.6
        return values
    if name == "EEC1":
        return {
            "engine_torque_pct": rng.uniform(-125.0, 125.0),
            "engine_speed_radps": rng.uniform(0.0, 8031.8) * 2 * math.pi / 60,
        }
    if name == "VDS":
        return {"gnss_speed_mps": kmh(), "pitch_rad": math.radians(rng.uniform(-200, 301.99))}
    if name == "ETC2":
        return {"gear_ratio": rng.uniform(0.0, 64.25), "current_gear": rng.randrange(-125, 126)}
    record = {"HRW": HrwFrame, "CCVS1": Ccvs1Frame}[name]
    return {field: kmh() for field in record.VALUE_FIELDS}


# Largest decode error of each field [SI]: half a step of the DBC scaling (EBC2: half a step
# of the relative speed, since SPN 90x is taken against the quantised SPN 904).
HALF_STEP = {
    "HRW": 0.5 / 256 / 3.6,
    "CCVS1": 0.5 / 256 / 3.6,
    "VDS": 0.5 / 256 / 3.6,
    "EBC2": 0.5 * 0.0625 / 3.6,
}


@pytest.mark.parametrize("name", ["EBC2", "HRW", "CCVS1", "VDS", "EEC1", "ETC2"])
def test_encode_input_is_the_inverse_of_decode(codec: Codec, name: str) -> None:
    rng = random.Random(name)
    half = {
        "pitch_rad": 0.5 / 128 * math.pi / 180,
        "engine_torque_pct": 0.5 * 0.125,
        "engine_speed_radps": 0.5 * 0.125 * 2 * math.pi / 60,
        "gear_ratio": 0.5 * 0.001,
        "current_gear": 0.0,
    }
    for _ in range(300):
        values = _random_record(rng, name)
        frame_id, data = codec.encode_input(name, values)
        frame = codec.decode(frame_id, data, 0.0)
        assert frame is not None and not isinstance(frame, Rejected)
        assert (frame.na_mask, frame.error_mask) == (0, 0)
        for field, value in values.items():
            tol = half.get(field, HALF_STEP.get(name, 0.0))
            assert abs(getattr(frame, field) - value) <= tol * (1 + 1e-9), (field, value)


@pytest.mark.parametrize("name", sorted(DIRECT))
def test_encode_input_matches_cantools(
    codec: Codec, in_db: cantools.database.can.Database, name: str
) -> None:
    rng = random.Random(name)
    for _ in range(200):
        values = _random_record(rng, name)
        dbc = {signal: values[field] / factor for field, (signal, factor) in DIRECT[name].items()}
        _, data = codec.encode_input(name, values)
        assert data == in_db.encode_message(name, dbc, padding=True, strict=True)


def test_encode_eec1_matches_cantools_with_the_torque_split(
    codec: Codec, in_db: cantools.database.can.Database
) -> None:
    rng = random.Random(3)
    for _ in range(200):
        eighths = rng.randrange(-1000, 1001)  # the torque in exact 0.125 % steps
        speed_rpm = rng.randrange(64256) * 0.125
        values = {"engine_torque_pct": eighths / 8, "engine_speed_radps": speed_rpm * _RPM}
        dbc = {
            "ActualEnginePercentTorque": eighths // 8,
            HIGH_RES: (eighths % 8) / 8,
            "EngineSpeed": speed_rpm,
        }
        _, data = codec.encode_input("EEC1", values)
        assert data == in_db.encode_message("EEC1", dbc, padding=True, strict=True)


def test_encode_input_identifiers(codec: Codec) -> None:
    assert codec.input_names == ("EBC2", "HRW", "CCVS1", "VDS", "EEC1", "ETC2")
    ids = [codec.encode_input(name, {})[0] for name in codec.input_names]
    assert ids == [ID_EBC2, ID_HRW, ID_CCVS1, ID_VDS, ID_EEC1, ID_ETC2]
    assert [codec.input_frame_id(name) for name in codec.input_names] == ids
    frame_id, _ = codec.encode_input("HRW", {}, source_address=0x21, priority=6)
    assert frame_id == 0x18FE6E21
    with pytest.raises(ValueError, match="unknown input message 'TIRE1'"):
        codec.encode_input("TIRE1", {})
    with pytest.raises(ValueError, match="HRW: unknown field 'rear_left_kmh'"):
        codec.encode_input("HRW", {"rear_left_kmh": 80.0})
    with pytest.raises(ValueError, match="source address"):
        codec.encode_input("HRW", {}, source_address=0xFF)


def test_encode_input_missing_and_nan_are_not_available(codec: Codec) -> None:
    for name in codec.input_names:
        assert codec.encode_input(name, {})[1] == b"\xff" * 8, name
    _, data = codec.encode_input("HRW", {"rear_left_mps": 80 / 3.6, "front_left_mps": NAN})
    assert data == bytes([0xFF, 0xFF, 0xFF, 0xFF, *le16(0x5000), 0xFF, 0xFF])
    # Unused bits stay 1: CCVS1 bytes 1 and 4-8, EEC1's torque mode nibble and bytes 2, 6-8.
    _, data = codec.encode_input("CCVS1", {"vehicle_speed_mps": 50 / 3.6})
    assert data == bytes([0xFF, *le16(12800), 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])
    _, data = codec.encode_input("EEC1", {"engine_torque_pct": 50.625, "engine_speed_radps": NAN})
    assert data == bytes([0x5F, 0xFF, 175, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])
    _, data = codec.encode_input(
        "EEC1", {"engine_torque_pct": NAN, "engine_speed_radps": 1200 * _RPM}
    )
    assert data == bytes([0xFF, 0xFF, 0xFF, *le16(9600), 0xFF, 0xFF, 0xFF])
    # Without the front axle speed no EBC2 wheel speed can be sent.
    _, data = codec.encode_input("EBC2", {"rear_left_mps": 80 / 3.6})
    assert data == b"\xff" * 8


def test_encode_input_clamps_to_the_dbc_range(codec: Codec) -> None:
    _, data = codec.encode_input(
        "HRW",
        {
            "front_left_mps": 1e3,
            "front_right_mps": -1.0,
            "rear_left_mps": math.inf,
            "rear_right_mps": -math.inf,
        },
    )
    assert data == bytes([*le16(64255), 0, 0, *le16(64255), 0, 0])
    _, data = codec.encode_input("EEC1", {"engine_torque_pct": 300.0})
    assert data[:3] == bytes([0x0F, 0xFF, 250])  # 125 % + 0 %, not 125.875 %
    _, data = codec.encode_input("EEC1", {"engine_torque_pct": -math.inf})
    assert data[:3] == bytes([0x0F, 0xFF, 0])
    _, data = codec.encode_input("ETC2", {"gear_ratio": 100.0, "current_gear": -200})
    assert data[1:4] == bytes([*le16(64255), 0])
    # EBC2: a wheel more than 7.8125 km/h away from the front axle is clamped to the range.
    _, data = codec.encode_input(
        "EBC2", {"front_axle_mps": 80 / 3.6, "rear_left_mps": 100 / 3.6, "rear_right_mps": 0.0}
    )
    assert data == bytes([*le16(0x5000), 0xFF, 0xFF, 250, 0, 0xFF, 0xFF])


def test_encode_ebc2_relative_speed_is_taken_against_the_quantised_front(codec: Codec) -> None:
    # SPN 904 of 80.001 km/h is sent as 80.0 km/h (raw 20480); the wheel at 81.001 km/h must
    # then be +1.0 km/h (raw 141 = (1.0 + 7.8125) * 16), the nearest step of the truth.
    front = 80.001 / 3.6
    frame_id, data = codec.encode_input(
        "EBC2", {"front_axle_mps": front, "rear_left_mps": front + 1 / 3.6}
    )
    assert data[:2] == bytes(le16(20480)) and data[4] == 141
    frame = codec.decode(frame_id, data, 0.0)
    assert isinstance(frame, Ebc2Frame)
    assert frame.rear_left_mps == pytest.approx(81.0 / 3.6, rel=1e-12)


# --------------------------------------------------------------------------------------------
# Load-time checks
# --------------------------------------------------------------------------------------------


def _edited_copy(tmp_path: Path, source: Path, old: str, new: str) -> Path:
    text = source.read_text()
    assert old in text
    path = tmp_path / source.name
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            "SG_ RearLeftWheelSpeed :",
            "SG_ RearLeftSpeed :",
            r"message HRW \(PGN 65134\): signal RearLeftWheelSpeed missing",
        ),
        ("BO_ 2566842396 VDS:", "BO_ 2566842651 VDS:", r"no message VDS \(PGN 65256\)"),
        (
            '(0.125,0) [0|8031.875] "rpm"',
            '(0.125,0) [0|8031.875] "1/min"',
            r"message EEC1 \(PGN 61444\): signal EngineSpeed has unit '1/min', expected 'rpm'",
        ),
        (
            "SG_ Pitch : 32|16@1+",
            "SG_ Pitch : 47|16@0+",
            r"signal Pitch is big endian",
        ),
        (
            "BO_ 2566844672 CCVS1:",
            "BO_ 419361024 CCVS1:",
            r"cannot parse: .*Standard frame id 0x18fef100 is more than 11 bits in message CCVS1",
        ),
        ("SG_ TransCurrentGear : 24|8", "SG_ TransCurrentGear : 20|8", r"cannot parse: .*overlap"),
    ],
)
def test_bad_input_dbc_raises_one_line_dbc_error(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    path = _edited_copy(tmp_path, INPUTS, old, new)
    with pytest.raises(DbcError, match=expected) as info:
        Codec.from_files([path], [OUTPUTS])
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message


def test_output_range_reaching_not_available_raises(tmp_path: Path) -> None:
    path = _edited_copy(tmp_path, OUTPUTS, "(4,0) [0|1000]", "(4,0) [0|1020]")
    with pytest.raises(DbcError, match=r"TIRE1 \(PGN 65268\): signal TirePressure: maximum"):
        Codec.from_files([INPUTS], [path])


def test_missing_file_and_duplicate_pgn(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="cannot read"):
        Codec.from_files([tmp_path / "nope.dbc"], [OUTPUTS])
    with pytest.raises(DbcError, match=r"PGN 65215 .*more than once"):
        Codec.from_files([INPUTS, INPUTS], [OUTPUTS])
    with pytest.raises(DbcError, match="no message TIRE1"):
        Codec.from_files([INPUTS], [INPUTS])
