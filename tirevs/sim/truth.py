"""The simulated ground truth: one :class:`TruthRow` per wheel and instant, and its CSV file."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import IO, Final

from tirevs.logs.candump import DEFAULT_EPOCH_S, TextSink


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


TRUTH_COLUMNS: Final = ("timestamp", "tire_location", "v_mps", "omega_radps",
                         "temperature_degc", "pressure_kpa", "radius_m", "crr", "torque_nm")
"""The truth CSV's header: the fields of :class:`TruthRow`, with the names of replay's
estimates CSV (:data:`tirevs.replay.outputs.CSV_COLUMNS`) where they are the same thing:
``timestamp`` is on the clock of the candump log the simulator writes (``epoch_s + t_s``)
and ``tire_location`` is the SPN 929 location, so the two files join on
``(tire_location, timestamp)`` as they are (an as-of join: each estimate with the last
truth row at or before it)."""


class TruthCsvWriter(TextSink):
    """Writes :class:`TruthRow` records as CSV with the header :data:`TRUTH_COLUMNS`,
    time stamped ``epoch_s + t_s`` like the simulator's candump log."""

    def __init__(self, path_or_file: str | os.PathLike[str] | IO[str], *,
                 epoch_s: float = DEFAULT_EPOCH_S) -> None:
        super().__init__(path_or_file)
        self.file.write(",".join(TRUTH_COLUMNS) + "\n")
        self.epoch_s = epoch_s
        self.count = 0

    def write(self, r: TruthRow) -> None:
        self.file.write(
            f"{self.epoch_s + r.t_s:.6f},{r.location},{r.v_mps:.9g},{r.omega_radps:.9g},"
            f"{r.temperature_degc:.9g},{r.pressure_kpa:.9g},{r.radius_m:.9g},{r.crr:.9g},"
            f"{r.torque_nm:.9g}\n"
        )
        self.count += 1

    def __enter__(self) -> TruthCsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_truth_csv(rows: Iterable[TruthRow], path_or_file: str | os.PathLike[str] | IO[str],
                    *, epoch_s: float = DEFAULT_EPOCH_S) -> int:
    """Write truth rows as CSV (:data:`TRUTH_COLUMNS`, time stamps ``epoch_s + t_s``);
    returns the row count."""
    with TruthCsvWriter(path_or_file, epoch_s=epoch_s) as out:
        for r in rows:
            out.write(r)
        return out.count
