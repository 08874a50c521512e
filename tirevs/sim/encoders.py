"""What the simulated truck's ECUs send: the plant's state at a frame's step encoded as the
J1939 inputs of tirevs (through :meth:`tirevs.j1939.codec.Codec.encode_input`, so quantised by
the DBC scaling) with the scenario's measurement noise, and the background messages' data."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final, NamedTuple, TypeAlias

import numpy as np

from tirevs import model
from tirevs.config import ServiceConfig
from tirevs.j1939.codec import Codec
from tirevs.sim.background import BackgroundContext, BackgroundMessage
from tirevs.sim.plant import noise_sigma
from tirevs.sim.scenario import Scenario

#: the wheel positions of HRW (the first four) and EBC2 (all six), as record fields
POSITIONS: Final = (
    "front_left",
    "front_right",
    "rear_left",
    "rear_right",
    "rear2_left",
    "rear2_right",
)
_FREE_ROLLING: Final = frozenset(POSITIONS[:4])  # a 4x2 truck: no second rear axle
_NAN: Final = math.nan


class PlantRow(NamedTuple):
    """The plant at one step, as plain floats: vehicle speed, the controller's torque, and per
    monitored wheel (config order) its speed, temperature and pressure."""

    v_mps: float
    torque_nm: float
    omega_radps: list[float]
    temperature_degc: list[float]
    pressure_bar: list[float]


Encoder: TypeAlias = Callable[[float, PlantRow, np.ndarray, int, int], tuple[int, bytes]]
"""``encode(t_s, row, z, offset, k) -> (arbitration_id, data)``: frame ``k`` of a message at
``t_s``, its noise the standard normal draws ``z[offset:]``."""


class InputEncoders:
    """The ECUs of a truck whose monitored wheels are those of ``config``.

    A monitored wheel's speed is sent at its own position; a position the config does not
    monitor (the front axle of a 4x2 truck, say) rolls freely at ``v / R(P_nom, v)`` with the
    truck's loaded radius as brake radius, so that EBC2's front axle speed exists; a second
    rear axle nobody monitors is sent as not available.

    Raises
    ------
    ValueError
        For a wheel speed signal two wheels share, a gear ratio that is not positive, or
        no ``torque.engine_reference_torque_nm`` (EEC1 is sent in percent of it).
    """

    def __init__(self, config: ServiceConfig, scenario: Scenario, codec: Codec,
                 prm: np.ndarray, gear_ratio: float | None, current_gear: float) -> None:
        self.codec = codec
        self.wheels = config.wheels
        self.gear_ratio = float(gear_ratio or config.torque.gear_ratio or 1.0)
        if not self.gear_ratio > 0:
            raise ValueError("gear_ratio must be > 0")
        self.current_gear = float(current_gear)
        self._prm = prm
        self._k_torque = config.torque.pct_to_wheel_nm_per_ratio
        if not self._k_torque > 0:  # EEC1's percent needs a reference torque
            raise ValueError("torque.engine_reference_torque_nm must be set to simulate EEC1")
        self._axle_ratio = config.torque.axle_ratio
        self._n_driven_truck = config.torque.driven_wheels
        self._driven = [w.driven for w in config.wheels]
        self._ambient = scenario.ambient_temperature_degc
        self._noise_model = int(scenario.noise.code())
        self._noise_level = scenario.noise.level
        self._torque_level = scenario.noise.torque_level
        # wheel positions: monitored wheel (index) or free rolling (-1) or absent (None)
        self._position_wheel: dict[str, int | None] = {
            pos: (-1 if pos in _FREE_ROLLING else None) for pos in POSITIONS
        }
        claimed: dict[str, str] = {}
        for k, w in enumerate(config.wheels):
            pos = w.speed_signal.split(".", 1)[1].removesuffix("_mps")
            if pos in claimed:
                raise ValueError(f"wheels {claimed[pos]} and {w.name} both are the {pos} wheel")
            claimed[pos] = w.name
            self._position_wheel[pos] = k

    def _noisy(self, x: float, z: float) -> float:
        """``x`` measured with the scenario's noise and the standard normal draw ``z``."""
        # the kernels' own noise law, interpreted: plain Python arithmetic, frame by frame
        return x + noise_sigma.py_func(x, self._noise_model, self._noise_level) * z

    def _wheel_speeds(self, row: PlantRow, z: np.ndarray, off: int, positions: Sequence[str]
                      ) -> dict[str, float]:
        """The brake ECU's wheel speeds [m/s]: (omega + noise) times its rolling radius."""
        v = row.v_mps
        out: dict[str, float] = {}
        free_omega = _NAN
        for n, pos in enumerate(positions):
            k = self._position_wheel[pos]
            if k is None:
                continue  # not on this truck: not available
            if k >= 0:
                w = row.omega_radps[k]
                radius = self.wheels[k].brake_radius_m
            else:
                if free_omega != free_omega:
                    p_nom = self._prm[model.I_PNOM]
                    free_omega = v / float(model.effective_radius(p_nom, v, self._prm))
                w = free_omega
                radius = self._prm[model.I_RL]
            out[pos + "_mps"] = self._noisy(w, z[off + n]) * radius
        return out

    def hrw(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int) -> tuple[int, bytes]:
        return self.codec.encode_input("HRW", self._wheel_speeds(row, z, off, POSITIONS[:4]))

    def ebc2(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        speeds = self._wheel_speeds(row, z, off, POSITIONS)
        front = 0.5 * (speeds.get("front_left_mps", _NAN) + speeds.get("front_right_mps", _NAN))
        return self.codec.encode_input("EBC2", {"front_axle_mps": front, **speeds})

    def ccvs1(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int
              ) -> tuple[int, bytes]:
        return self.codec.encode_input("CCVS1",
                                       {"vehicle_speed_mps": self._noisy(row.v_mps, z[off])})

    def vds(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int) -> tuple[int, bytes]:
        return self.codec.encode_input(
            "VDS", {"gnss_speed_mps": self._noisy(row.v_mps, z[off]), "pitch_rad": 0.0})

    def _torque_pct(self, u: float) -> float:
        return u / (self._k_torque * self.gear_ratio)

    def _engine_speed(self, row: PlantRow) -> float:
        omegas = [w for w, driven in zip(row.omega_radps, self._driven) if driven]
        return sum(omegas) / len(omegas) * self._axle_ratio * self.gear_ratio

    def eec1(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        u = row.torque_nm
        u_meas = u + self._torque_level * abs(u) * z[off]
        return self.codec.encode_input("EEC1", {"engine_torque_pct": self._torque_pct(u_meas),
                                                "engine_speed_radps": self._engine_speed(row)})

    def etc2(self, t: float, row: PlantRow, z: np.ndarray, off: int, k: int
             ) -> tuple[int, bytes]:
        return self.codec.encode_input("ETC2", {"gear_ratio": self.gear_ratio,
                                                "current_gear": self.current_gear})

    def background(self, m: BackgroundMessage) -> Encoder:
        """The encoder of background message ``m`` (its data from speed, torque, power)."""

        def encode(t: float, row: PlantRow, z: np.ndarray, off: int, k: int
                   ) -> tuple[int, bytes]:
            u = row.torque_nm
            power_kw = u * self._engine_speed(row) / (self._axle_ratio * self.gear_ratio) \
                * self._n_driven_truck / 1000.0
            ctx = BackgroundContext(t, k, row.v_mps, self._torque_pct(u), power_kw,
                                    self._ambient)
            return m.arbitration_id, m.payload(ctx)

        return encode
