"""The simulated ground truth: one :class:`TruthRow` per wheel and instant, and its CSV file."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import IO, Final

from tirevs.logs.candump import TextSink


@dataclass(frozen=True, slots=True)
class TruthRow:
    """Ground truth of one wheel at one instant (what the estimators should find).

    Attributes
    ----------
    t_s : float
        Simulation time [s] of the integration step.
    location : int
        J1939 tire location (SPN 929) of the wheel.
    v_mps : float
        Vehicle speed [m/s] (common to all wheels).
    omega_radps : float
        Wheel speed [rad/s].
    temperature_degc : float
        Tire temperature [degC].
    pressure_kpa : float
        Inflation pressure [kPa] (the model's P, 100 kPa per bar).
    radius_m : float
        Effective rolling radius [m], eqs. (12)-(13).
    crr : float
        Rolling resistance coefficient [-], eq. (5).
    torque_nm : float
        Torque on the wheel [N m] (0 on a wheel that is not driven).
    """

    t_s: float
    location: int
    v_mps: float
    omega_radps: float
    temperature_degc: float
    pressure_kpa: float
    radius_m: float
    crr: float
    torque_nm: float


TRUTH_COLUMNS: Final = tuple(f.name for f in dataclasses.fields(TruthRow))
"""The truth CSV's header: the fields of :class:`TruthRow`."""


class TruthCsvWriter(TextSink):
    """Writes :class:`TruthRow` records as CSV with the header :data:`TRUTH_COLUMNS`."""

    def __init__(self, path_or_file: str | os.PathLike[str] | IO[str]) -> None:
        super().__init__(path_or_file)
        self.file.write(",".join(TRUTH_COLUMNS) + "\n")
        self.count = 0

    def write(self, r: TruthRow) -> None:
        self.file.write(
            f"{r.t_s:.6f},{r.location},{r.v_mps:.9g},{r.omega_radps:.9g},"
            f"{r.temperature_degc:.9g},{r.pressure_kpa:.9g},{r.radius_m:.9g},{r.crr:.9g},"
            f"{r.torque_nm:.9g}\n"
        )
        self.count += 1

    def __enter__(self) -> TruthCsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_truth_csv(rows: Iterable[TruthRow], path_or_file: str | os.PathLike[str] | IO[str]
                    ) -> int:
    """Write truth rows as CSV (:data:`TRUTH_COLUMNS`); returns the row count."""
    with TruthCsvWriter(path_or_file) as out:
        for r in rows:
            out.write(r)
        return out.count
