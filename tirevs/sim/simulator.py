"""The plant: fixed-step integration of the paper's truck model, eq. (14).

A :class:`Scenario` (from YAML) sets the speed profile, the speed controller of section IV,
the pressure events (the paper's 20 % drop, a step that stays, a slow leak), the ambient
temperature, measurement noise, sampling period and quantisation. :func:`simulate` returns
ground truth and measurements at every sampling instant.

Pressure follows the ideal-gas law (6) from the initial state, scaled by the fraction of the
initial air mass still in the tire, which the pressure events change. The integration is a
classic fourth-order Runge-Kutta at ``step_s`` (the paper's 2e-4 s by default), compiled with
numba.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
from numba import njit

from tirevs import model
from tirevs.config import CONFIG_DIR, load_dataclass, load_model_params, read_yaml
from tirevs.datatypes import Sample
from tirevs.errors import ConfigError
from tirevs.model import FASTMATH, ModelParams


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    """Reference speed of the speed controller.

    ``kind``: ``constant`` (``v_mps``), ``steps`` (``points`` = [[t_s, v_mps], ...], held
    from each t) or ``table`` (a drive cycle, ``points`` interpolated linearly; ``file`` may
    name a two-column CSV ``t_s,v_mps`` instead, relative to the scenario file).
    """

    kind: str = "constant"
    v_mps: float = 14.0
    points: tuple[tuple[float, float], ...] = ()
    file: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("constant", "steps", "table"):
            raise ValueError("kind must be constant, steps or table")
        if self.kind != "constant" and not self.points and not self.file:
            raise ValueError("kind needs points or a file")
        times = [p[0] for p in self.points]
        if any(b < a for a, b in zip(times, times[1:])):
            raise ValueError("points must be in time order")


@dataclass(frozen=True, slots=True)
class PressureEvent:
    """A change of the air mass in the tire.

    ``kind``: ``drop`` (pressure is ``1 - fraction`` of its value from ``start_s`` to
    ``end_s``, the paper's event), ``step`` (from ``start_s`` on, for good), ``leak``
    (``rate_kpa_per_min`` of the initial pressure lost per minute from ``start_s``, until
    ``end_s`` if given).
    """

    kind: str = "drop"
    start_s: float = 90.0
    end_s: float = math.inf
    fraction: float = 0.2
    rate_kpa_per_min: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("drop", "step", "leak"):
            raise ValueError("kind must be drop, step or leak")
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        if not -1.0 < self.fraction < 1.0:
            raise ValueError("fraction must be in (-1, 1)")

    def code(self) -> int:
        return {"drop": 0, "step": 1, "leak": 2}[self.kind]


@dataclass(frozen=True, slots=True)
class Controller:
    """Speed controller of section IV: a PID on the speed error, torque out.

    The integrator starts at the torque that holds the initial state (a bumpless start).
    ``feedback``: ``true`` (the plant's own speed) or ``measured`` (the noisy measurement).
    """

    kp_nm_per_mps: float = 5000.0
    ki_nm_per_m: float = 2000.0
    kd_nms2_per_m: float = 0.0
    feedback: str = "true"
    torque_limit_nm: float = 20000.0

    def __post_init__(self) -> None:
        if self.feedback not in ("true", "measured"):
            raise ValueError("feedback must be true or measured")


@dataclass(frozen=True, slots=True)
class Noise:
    """Measurement noise on v and omega ("a white noise with a variance 0.5 % of measured
    values").

    ``model``: ``relative_std`` (standard deviation = ``level * |value|``, our reading) or
    ``relative_variance`` (variance = ``level * |value|`` in the signal's SI unit squared).
    """

    model: str = "relative_std"
    level: float = 0.005
    seed: int = 1
    torque_level: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in ("relative_std", "relative_variance"):
            raise ValueError("model must be relative_std or relative_variance")
        if self.level < 0 or self.torque_level < 0:
            raise ValueError("level must be >= 0")


@dataclass(frozen=True, slots=True)
class Measurement:
    """Sampling of the measurements: period (0.2 ms as the paper, 10/20/100 ms as CAN) and
    quantisation steps (0 = none)."""

    period_s: float = 2e-4
    quantise_v_mps: float = 0.0
    quantise_omega_radps: float = 0.0
    quantise_torque_nm: float = 0.0

    def __post_init__(self) -> None:
        if self.period_s <= 0:
            raise ValueError("period_s must be > 0")


@dataclass(frozen=True, slots=True)
class InitialState:
    """Plant state at t = 0 (section IV: [14 28 25 8.2])."""

    v_mps: float = 14.0
    omega_radps: float = 28.0
    temperature_degc: float = 25.0
    pressure_bar: float = 8.2


@dataclass(frozen=True, slots=True)
class Scenario:
    """A simulated drive. The YAML keys are these fields; ``plant`` holds overrides of the
    truck parameters (Table III's mismatch: the plant differs, the estimators keep the
    nominal truck)."""

    name: str = "paper"
    duration_s: float = 200.0
    step_s: float = 2e-4
    truck: str = ""
    plant: dict = field(default_factory=dict)
    initial: InitialState = InitialState()
    ambient_temperature_degc: float = 25.0
    speed: SpeedProfile = SpeedProfile()
    controller: Controller = Controller()
    pressure_events: tuple[PressureEvent, ...] = ()
    noise: Noise = Noise()
    measurement: Measurement = Measurement()

    def __post_init__(self) -> None:
        if self.duration_s <= 0 or self.step_s <= 0:
            raise ValueError("duration_s must be > 0")
        ratio = self.measurement.period_s / self.step_s
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError("step_s must divide measurement.period_s")

    def with_changes(self, **changes: Any) -> "Scenario":
        import dataclasses
        return dataclasses.replace(self, **changes)

    def truck_params(self) -> ModelParams:
        """The nominal truck (what the estimators assume)."""
        return load_model_params(self.truck or None)

    def plant_params(self) -> ModelParams:
        """The truck the plant simulates: the nominal one with ``plant`` overrides."""
        base = self.truck_params()
        if not self.plant:
            return base
        try:
            return base.replace(**self.plant)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"scenario {self.name}: plant: {exc}") from None

    def speed_points(self, base_dir: Path | None = None) -> np.ndarray:
        """Speed profile as rows ``[t_s, v_mps]`` plus the interpolation flag."""
        sp = self.speed
        if sp.kind == "constant":
            return np.array([[0.0, sp.v_mps]])
        if sp.file:
            path = Path(sp.file)
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            try:
                pts = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"{path}: cannot read drive cycle: {exc}") from None
            if pts.shape[1] != 2:
                raise ConfigError(f"{path}: drive cycle needs two columns t_s,v_mps")
            return pts
        return np.array(sp.points, dtype=float)


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read a scenario YAML file (see ``configs/scenarios/``)."""
    path = Path(path)
    data = read_yaml(path) or {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping")
    data = dict(data)
    if overrides:
        data.update(overrides)
    if data.get("truck"):
        truck = Path(data["truck"])
        if not truck.is_absolute():
            data["truck"] = str((path.parent / truck).resolve())
    sc = load_dataclass(Scenario, data, str(path))
    if not isinstance(sc.plant, dict):
        raise ConfigError(f"{path}: plant: expected a mapping of truck parameters")
    # Validate the plant overrides now, naming the key.
    try:
        load_dataclass(ModelParams, {**sc.truck_params().to_dict(), **sc.plant}, str(path),
                       "plant")
    except ConfigError:
        raise
    return sc


PAPER_SCENARIO = CONFIG_DIR / "scenarios" / "paper.yaml"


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


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _air_fraction(t: float, events: np.ndarray, p0: float) -> float:
    m = 1.0
    for k in range(events.shape[0]):
        kind = events[k, 0]
        start = events[k, 1]
        end = events[k, 2]
        if t < start:
            continue
        if kind == 0.0:
            if t < end:
                m *= 1.0 - events[k, 3]
        elif kind == 1.0:
            m *= 1.0 - events[k, 3]
        else:
            rate_bar_s = events[k, 4] / 100.0 / 60.0
            dur = (t if t < end else end) - start
            m -= rate_bar_s * dur / p0
    return m if m > 0.0 else 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _speed_ref(t: float, pts: np.ndarray, interp: bool) -> float:
    n = pts.shape[0]
    if t <= pts[0, 0] or n == 1:
        return pts[0, 1]
    if t >= pts[n - 1, 0]:
        return pts[n - 1, 1]
    # binary search for the segment
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if pts[mid, 0] <= t:
            lo = mid
        else:
            hi = mid
    if not interp:
        return pts[lo, 1]
    t0 = pts[lo, 0]
    t1 = pts[hi, 0]
    return pts[lo, 1] + (pts[hi, 1] - pts[lo, 1]) * (t - t0) / (t1 - t0)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _plant_kernel(prm, x0, t_amb, h, n_steps, every, pts, interp, events, ctrl, noise_v,
                  noise_w, noise_u, noise_kind, noise_level, torque_level, quant, fb_measured):
    """Integrate the plant; write truth and measurements every ``every`` steps."""
    n_out = n_steps // every + 1
    out = np.empty((11, n_out))
    v = x0[0]
    w = x0[1]
    temp = x0[2]
    p0 = x0[3]
    t0_temp = x0[2]
    kp = ctrl[0]
    ki = ctrl[1]
    kd = ctrl[2]
    ulim = ctrl[3]
    # bumpless start: the integrator holds the torque of the initial steady state
    _, u_ss, _ = model.steady_state(v, temp, p0, prm)
    integ = u_ss
    v_fb = v
    prev_err = _speed_ref(0.0, pts, interp) - v
    k_out = 0
    u = u_ss
    for i in range(n_steps + 1):
        t = i * h
        m = _air_fraction(t, events, p0)
        p = model.ideal_gas_pressure(temp, t0_temp, p0) * m
        # controller at the plant rate
        err = _speed_ref(t, pts, interp) - v_fb
        u = kp * err + integ + kd * (err - prev_err) / h
        if u > ulim:
            u = ulim
        elif u < -ulim:
            u = -ulim
        else:
            integ += ki * err * h
        prev_err = err
        if i % every == 0:
            j = k_out
            radius = model.effective_radius(p, v, prm)
            out[0, j] = t
            out[1, j] = v
            out[2, j] = w
            out[3, j] = temp
            out[4, j] = p
            out[5, j] = radius
            out[6, j] = model.crr(temp, p, v, prm)
            out[7, j] = u
            if noise_kind == 0:
                sv = noise_level * abs(v)
                sw = noise_level * abs(w)
            else:
                sv = math.sqrt(noise_level * abs(v))
                sw = math.sqrt(noise_level * abs(w))
            vm = v + sv * noise_v[j]
            wm = w + sw * noise_w[j]
            um = u + torque_level * abs(u) * noise_u[j]
            if quant[0] > 0.0:
                vm = quant[0] * math.floor(vm / quant[0] + 0.5)
            if quant[1] > 0.0:
                wm = quant[1] * math.floor(wm / quant[1] + 0.5)
            if quant[2] > 0.0:
                um = quant[2] * math.floor(um / quant[2] + 0.5)
            out[8, j] = vm
            out[9, j] = wm
            out[10, j] = um
            k_out += 1
            if fb_measured:
                v_fb = vm
        if not fb_measured:
            v_fb = v
        if i == n_steps:
            break
        # RK4 on (v, omega, T); pressure follows T through (6) at the event's air fraction
        tm = t + 0.5 * h
        m_mid = _air_fraction(tm, events, p0)
        m_end = _air_fraction(t + h, events, p0)
        a1, b1, c1 = model.derivatives(v, w, temp, p, u, t_amb, prm)
        p2 = model.ideal_gas_pressure(temp + 0.5 * h * c1, t0_temp, p0) * m_mid
        a2, b2, c2 = model.derivatives(v + 0.5 * h * a1, w + 0.5 * h * b1, temp + 0.5 * h * c1,
                                       p2, u, t_amb, prm)
        p3 = model.ideal_gas_pressure(temp + 0.5 * h * c2, t0_temp, p0) * m_mid
        a3, b3, c3 = model.derivatives(v + 0.5 * h * a2, w + 0.5 * h * b2, temp + 0.5 * h * c2,
                                       p3, u, t_amb, prm)
        p4 = model.ideal_gas_pressure(temp + h * c3, t0_temp, p0) * m_end
        a4, b4, c4 = model.derivatives(v + h * a3, w + h * b3, temp + h * c3, p4, u, t_amb, prm)
        v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        w += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        temp += h / 6.0 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    return out[:, :k_out]


def simulate(scenario: Scenario, base_dir: Path | None = None) -> SimResult:
    """Run the plant of ``scenario`` and return truth and measurements.

    The noise is drawn from a seeded PCG64 generator, so a scenario gives the same result
    every time.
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
    interp = scenario.speed.kind == "table"
    events = np.array([[e.code(), e.start_s, e.end_s, e.fraction, e.rate_kpa_per_min]
                       for e in scenario.pressure_events], dtype=float).reshape(-1, 5)
    c = scenario.controller
    ctrl = np.array([c.kp_nm_per_mps, c.ki_nm_per_m, c.kd_nms2_per_m, c.torque_limit_nm])
    mm = scenario.measurement
    quant = np.array([mm.quantise_v_mps, mm.quantise_omega_radps, mm.quantise_torque_nm])
    nz = scenario.noise
    out = _plant_kernel(prm, x0, scenario.ambient_temperature_degc, h, n_steps, every, pts,
                        interp, events, ctrl, noise[0], noise[1], noise[2],
                        0 if nz.model == "relative_std" else 1, nz.level, nz.torque_level,
                        quant, c.feedback == "measured")
    cols = [out[k] for k in range(11)]
    return SimResult(scenario, *cols)
