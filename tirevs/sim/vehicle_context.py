"""What a truck's ECUs send on a real drive (:mod:`tirevs.sim.vehicle_drive`) beside the
inputs: EBC1 (brake pedal, ABS/ASR), ETC1 (shift in process), ERC1 (retarder torque), EEC3
(friction torque), EC1 (reference torque, every 5 s over J1939-21 BAM), CCVS1's brake and
clutch switches and VDS's altitude, from ``dbc/tirevs-context.dbc``; and the inputs as a real
drive changes them (EEC1 in whole percent with its friction, ETC2 lagging the gearbox, VDS
pitch from the grade).

The context DBC is compiled by :func:`tirevs.j1939.dbc.compile_output` into its own
:class:`ContextCodec`, never merged with the inputs' (CCVS1 and VDS have fields in both
files): a CCVS1 or VDS frame is the inputs' frame AND the context's, since each sets every
bit it does not define to 1.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Final, NamedTuple

import numpy as np

from tirevs.j1939.codec import Codec
from tirevs.j1939.context import CONTEXT_DBC, encode_needs
from tirevs.j1939.context import CONTEXT_NEEDS as CONTEXT_NEEDS_SI
from tirevs.j1939.dbc import (
    MessageNeed,
    PathLike,
    SignalNeed,
    as_paths,
    compile_output,
    find_message,
    load_dbc,
)
from tirevs.j1939.encoding import Encoder
from tirevs.j1939.transport import CONTROL_BAM, PACKET_BYTES, PGN_TP_CM, PGN_TP_DT
from tirevs.sim.scenario import Scenario
from tirevs.sim.vehicle import VehicleLayout
from tirevs.sim.vehicle_encoders import VehicleEncoders, VehicleRow

PGN_EC1: Final = 65251  #: 0xFEE3 engine configuration 1
_RPM: Final = 60.0 / (2.0 * math.pi)  # [rpm] per [rad/s]
_TP_PRIORITY: Final = 7
BAM_GAP_S: Final = 0.05  #: between the frames of a BAM session (J1939-21: 50-200 ms)
EC1_IDLE_RPM: Final = 600.0


def _num(name: str, spn: int, unit: str, factor: float = 1.0) -> SignalNeed:
    return SignalNeed(name, spn, unit, factor, key=name)


#: the context messages, their signals in the order :meth:`ContextCodec.encode` takes them
#: (SI units: rad/s for speeds, percent, metres, N m): the engine's decoding needs
#: (:mod:`tirevs.j1939.context`) inverted, and EC1
CONTEXT_NEEDS: Final = encode_needs(CONTEXT_NEEDS_SI) + (
    MessageNeed("EC1", PGN_EC1, (_num("EngineSpeedAtIdlePoint1", 188, "rpm", _RPM),
                                 _num("EngineReferenceTorque", 544, "Nm"))),
)
#: period [s] and first frame [s] of each context message a real drive sends
CONTEXT_SCHEDULE: Final = {"EBC1": (0.100, 0.0160), "ETC1": (0.010, 0.0020),
                           "ERC1": (0.100, 0.0185), "EEC3": (0.250, 0.0210),
                           "EC1": (5.000, 0.5000)}


class ContextCodec:
    """The encoders of the context messages (:data:`CONTEXT_NEEDS`) from DBC files."""

    def __init__(self, encoders: dict[str, Encoder]) -> None:
        self._encoders = encoders

    @classmethod
    def from_files(cls, paths: PathLike | Iterable[PathLike] = CONTEXT_DBC) -> ContextCodec:
        """Load and check the files (a :class:`~tirevs.errors.DbcError` names the problem)."""
        dbs = [(path, load_dbc(path)) for path in as_paths(paths)]
        return cls({need.name: compile_output(*find_message(dbs, need), need)
                    for need in CONTEXT_NEEDS})

    def encoder(self, name: str) -> Encoder:
        return self._encoders[name]

    def encode(self, name: str, values: Sequence[float]) -> tuple[int, bytes]:
        """The identifier and data of message ``name`` (values in :data:`CONTEXT_NEEDS`'s
        order; nan: not available; codes outside their range: not available)."""
        return self._encoders[name].encode(values)


def bam_frames(payload: bytes, pgn: int, source_address: int) -> list[tuple[int, bytes]]:
    """A J1939-21 BAM session of ``payload``: TP.CM (to the global address, control 32, size,
    packets, 0xFF, PGN) and the TP.DT packets numbered from 1, 7 bytes each, the last padded
    with 0xFF."""
    n = -(-len(payload) // PACKET_BYTES)
    head = _TP_PRIORITY << 26 | source_address
    cm_id = head | (PGN_TP_CM | 0xFF) << 8
    dt_id = head | (PGN_TP_DT | 0xFF) << 8
    size = len(payload)
    out = [(cm_id, bytes([CONTROL_BAM, size & 0xFF, size >> 8, n, 0xFF, pgn & 0xFF,
                          pgn >> 8 & 0xFF, pgn >> 16 & 0xFF]))]
    for k in range(n):
        chunk = payload[PACKET_BYTES * k:PACKET_BYTES * (k + 1)]
        out.append((dt_id, bytes([k + 1]) + chunk.ljust(PACKET_BYTES, b"\xff")))
    return out


class DriveRow(NamedTuple):
    """The driveline at one step (:class:`~tirevs.sim.vehicle_drive.DriveRecord`'s
    columns as floats)."""

    brake_nm: float
    retarder_nm: float
    gear: float
    reported_gear: float
    clutch_open: float
    distance_m: float
    altitude_m: float
    grade_pct: float
    engine_pct: float
    friction_pct: float
    engine_radps: float


def _and(a: bytes, b: bytes) -> bytes:
    return (int.from_bytes(a, "little") & int.from_bytes(b, "little")).to_bytes(len(a),
                                                                                 "little")


class DriveEncoders(VehicleEncoders):
    """:class:`~tirevs.sim.vehicle_encoders.VehicleEncoders` on a real drive: every frame's
    row carries a :class:`DriveRow` (``row.drive``); the context messages besides."""

    def __init__(self, layout: VehicleLayout, scenario: Scenario, codec: Codec,
                 context: ContextCodec) -> None:
        super().__init__(layout, scenario, codec)
        spec = layout.spec
        self.context = context
        self._ratios = spec.gearbox.ratios if scenario.shifting else (spec.torque.gear_ratio,)
        self._shifting = scenario.shifting
        self._axle_ratio = spec.torque.axle_ratio
        self._retarder_ref = spec.retarder.max_wheel_torque_nm
        self._brake_max = 1.0  # set by the simulator: the service brake's largest torque
        payload = context.encoder("EC1").pack(
            [EC1_IDLE_RPM / _RPM, spec.torque.engine_reference_torque_nm])
        self.ec1_frames = bam_frames(payload, PGN_EC1, context.encoder("EC1").source_address)

    def set_brake_max(self, brake_max_nm: float) -> None:
        """The service brake torque [N m] of 100 % pedal (EBC1 SPN 521)."""
        self._brake_max = brake_max_nm

    def ccvs1(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
              ) -> tuple[int, bytes]:
        arbitration_id, data = super().ccvs1(t, row, z, off, k)
        d = row.drive
        switches = self.context.encoder("CCVS1_CONTEXT").pack(
            [1 if d.brake_nm > 0.0 else 0, 1 if d.clutch_open else 0])
        return arbitration_id, _and(data, switches)

    def vds(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
            ) -> tuple[int, bytes]:
        arbitration_id, data = super().vds(t, row, z, off, k)
        alt = row.drive.altitude_m if self.gnss_available(t) else math.nan
        return arbitration_id, _and(data, self.context.encoder("VDS_CONTEXT").pack([alt]))

    def pitch_rad(self, row: VehicleRow) -> float:
        return math.atan(0.01 * row.drive.grade_pct)

    def eec1(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        """Whole percent (SPN 513) with SPN 4154 not available, as many engines send it."""
        pct = row.drive.engine_pct
        pct += self._torque_level * abs(pct) * z[off]
        arbitration_id, data = self.codec.encode_input("EEC1", {
            "engine_torque_pct": float(round(pct)),
            "engine_speed_radps": row.drive.engine_radps})
        return arbitration_id, bytes([data[0] | 0xF0]) + data[1:]

    def etc2(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        g = int(row.drive.reported_gear)
        gear = g + 1 if self._shifting else self._torque.current_gear
        return self.codec.encode_input("ETC2", {"gear_ratio": self._ratios[g],
                                                "current_gear": gear})

    def ebc1(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        b = row.drive.brake_nm
        return self.context.encode("EBC1", [0, 0, 0, 1 if b > 0.0 else 0,
                                            100.0 * b / self._brake_max])

    def etc1(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        d = row.drive
        out = self._driven_omega(row) * self._axle_ratio
        shifting = d.clutch_open > 0.0
        return self.context.encode("ETC1", [0 if shifting else 1, 1 if shifting else 0, out,
                                            math.nan if shifting else d.engine_radps])

    def erc1(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        pct = -100.0 * row.drive.retarder_nm / self._retarder_ref if self._retarder_ref \
            else 0.0
        return self.context.encode("ERC1", [pct])

    def eec3(self, t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        return self.context.encode("EEC3", [row.drive.friction_pct])

    def ec1_packet(self, j: int):
        """The encoder of frame ``j`` of EC1's BAM session (TP.CM, then the packets)."""
        frame = self.ec1_frames[j]

        def encode(t: float, row: VehicleRow, z: np.ndarray, off: int, k: int
                   ) -> tuple[int, bytes]:
            return frame

        return encode
