"""The paper's quarter car, sampled as in section IV: :func:`simulate` runs the plant
(:mod:`tirevs.sim.plant`) on one wheel and returns its ground truth and noisy, quantised
measurements at every sampling instant, for ``tirevs reproduce`` and ``tirevs observability``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from tirevs.datatypes import Sample
from tirevs.sim.plant import event_rows, quarter_car_kernel
from tirevs.sim.scenario import Scenario


@dataclass(frozen=True)
class SimResult:
    """Ground truth and measurements at each sampling instant (arrays of equal length).

    Truth: ``v``, ``omega``, ``temperature``, ``pressure`` (bar), ``radius``, ``crr``; inputs:
    ``torque`` (what the plant received); measurements: ``v_meas``, ``omega_meas``,
    ``torque_meas``.
    """

    scenario: Scenario
    t: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    temperature: np.ndarray
    pressure: np.ndarray
    radius: np.ndarray
    crr: np.ndarray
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


def simulate(scenario: Scenario, base_dir: Path | None = None) -> SimResult:
    """Run the plant of ``scenario`` on one wheel; return truth and measurements.

    The noise is drawn from a seeded PCG64 generator, so a scenario gives the same result
    every time. With measured feedback the controller reads the sampled speed measurement.
    """
    prm = scenario.plant_params().to_array()
    ini = scenario.initial
    x0 = np.array([ini.v_mps, ini.omega_radps, ini.temperature_degc, ini.pressure_bar])
    h = scenario.step_s
    n_steps = int(round(scenario.duration_s / h))
    every = int(round(scenario.measurement.period_s / h))
    n_out = n_steps // every + 1
    rng = np.random.Generator(np.random.PCG64(scenario.noise.seed))
    noise = rng.standard_normal((3, n_out))
    pts = scenario.speed_points(base_dir)
    c = scenario.controller
    ctrl = np.array([c.kp_nm_per_mps, c.ki_nm_per_m, c.kd_nms2_per_m, c.torque_limit_nm])
    mm = scenario.measurement
    quant = np.array([mm.quantise_v_mps, mm.quantise_omega_radps, mm.quantise_torque_nm])
    nz = scenario.noise
    out = quarter_car_kernel(prm, x0, scenario.ambient_temperature_degc, h, n_steps, every, pts,
                             scenario.speed.kind == "table", event_rows(scenario.pressure_events),
                             ctrl, noise[0], noise[1], noise[2], int(nz.code()), nz.level,
                             nz.torque_level, quant, c.feedback == "measured")
    return SimResult(scenario, *out)
