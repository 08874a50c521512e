"""The paper's quarter car, sampled as in section IV: :func:`simulate` runs the plant
(:mod:`tirevs.sim.plant`) on one wheel and returns its ground truth and noisy, quantised
measurements at every sampling instant, for ``tirevs reproduce`` and ``tirevs observability``.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from tirevs.datatypes import Sample, Trajectory
from tirevs.sim.plant import Gains, Sampling, Start, event_rows, quarter_car_kernel
from tirevs.sim.scenario import Scenario


@dataclass(frozen=True)
class SimResult(Trajectory):
    """Ground truth and measurements at each sampling instant (arrays of equal length).

    Truth: the :class:`~tirevs.datatypes.Trajectory` fields; inputs: ``torque`` (what the
    plant received); measurements: ``v_meas``, ``omega_meas``, ``torque_meas``.
    """

    scenario: Scenario
    torque: np.ndarray
    v_meas: np.ndarray
    omega_meas: np.ndarray
    torque_meas: np.ndarray

    def samples(self) -> Iterator[Sample]:
        """The measurements as :class:`Sample` records, in time order."""
        for t, v, w, u in zip(self.t.tolist(), self.v_meas.tolist(), self.omega_meas.tolist(),
                              self.torque_meas.tolist()):
            yield Sample(t, v, w, u)

    def truth(self, name: str) -> np.ndarray:
        return getattr(self, name)


_Columns = collections.namedtuple(
    "_Columns", [f.name for f in dataclasses.fields(SimResult) if f.name != "scenario"])
"""SimResult's arrays, as the kernel fills them."""


def simulate(scenario: Scenario, base_dir: Path | None = None) -> SimResult:
    """Run the plant of ``scenario`` on one wheel; return truth and measurements.

    The noise is drawn from a seeded PCG64 generator, so a scenario gives the same result
    every time. With measured feedback the controller reads the sampled speed measurement.
    """
    ini = scenario.initial
    h = scenario.step_s
    n_steps = int(round(scenario.duration_s / h))
    every = int(round(scenario.measurement.period_s / h))
    n_out = n_steps // every + 1
    rng = np.random.Generator(np.random.PCG64(scenario.noise.seed))
    noise = rng.standard_normal((3, n_out))
    c = scenario.controller
    mm = scenario.measurement
    nz = scenario.noise
    sampling = Sampling(every, int(nz.code()), nz.level, nz.torque_level, mm.quantise_v_mps,
                        mm.quantise_omega_radps, mm.quantise_torque_nm, c.feedback == "measured")
    out = _Columns(*(np.empty(n_out) for _ in _Columns._fields))
    quarter_car_kernel(scenario.plant_params().to_array(),
                             Start(ini.v_mps, ini.omega_radps, ini.temperature_degc,
                                   ini.pressure_bar),
                             scenario.ambient_temperature_degc, h, n_steps,
                             scenario.speed_points(base_dir), scenario.speed.kind == "table",
                             event_rows(scenario.pressure_events), Gains.of(c), sampling, noise,
                             out)
    return SimResult(scenario=scenario, **out._asdict())
