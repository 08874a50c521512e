"""The monitored wheels' lifecycle: waiting for complete inputs, started, diverged, reset.

Every wheel's estimator state is a row of one array (:class:`tirevs.engine.kernel.Bank`),
stepped by one compiled call per frame; each row has its own estimator (driven wheels the
configured one, free-rolling wheels ``freeroll``), truck parameters and gains.
:class:`WheelSet` starts a wheel from its first complete inputs (or a checkpoint), stops it
when it diverges, and says why its estimate is (not) valid.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from tirevs.config import DRIVEN_RADIUS, ServiceConfig, WheelConfig
from tirevs.datatypes import NAN, Sample
from tirevs.engine import kernel
from tirevs.engine.admission import Admission
from tirevs.engine.checkpoint import WheelCheckpoint
from tirevs.engine.plausibility import Plausibility
from tirevs.engine.report import HELD_REASONS, Reason
from tirevs.engine.stats import EngineStats
from tirevs.engine.warning import UnderInflationMonitor
from tirevs.estimators import Estimator, InitialGuess, make_estimator
from tirevs.estimators.base import T_BOUNDS_DEGC
from tirevs.estimators.freeroll import EBC2_STEP_MPS
from tirevs.j1939.ids import INPUT_PGNS, PGN_EEC1, PGN_ETC2
from tirevs.model import I_FZ
from tirevs.ratelimit import RateLimitedLog

log = logging.getLogger("tirevs.engine.engine")

#: at most one log line per this much bus time for clock jumps, and per wheel for resets
EVENT_LOG_PERIOD_S = 10.0


class Wheel:
    """Configuration, estimator, warning monitor and publication state of one wheel."""

    __slots__ = ("cfg", "est", "monitor", "route", "speed_pgn", "started", "counter",
                 "diverged_at", "next_tire", "published_valid", "resume", "index", "checks",
                 "prm")

    def __init__(self, index: int, cfg: WheelConfig, est: Estimator,
                 monitor: UnderInflationMonitor, route: np.void) -> None:
        self.index = index
        self.cfg = cfg
        self.est = est
        self.monitor = monitor
        self.route = route  # the kernel's record of this wheel (its omega and its time)
        self.speed_pgn = INPUT_PGNS[cfg.speed_signal.split(".")[0]]
        self.started = False
        self.counter = 0
        self.diverged_at = -math.inf
        self.next_tire = -math.inf
        self.published_valid = False
        self.resume: WheelCheckpoint | None = None
        self.prm = est.params.to_array()
        #: which of its quantities may be published (tirevs.engine.plausibility)
        self.checks = Plausibility(self.prm, est.t_ambient_degc,
                                   open_loop_temperature=est.name == "freeroll",
                                   observes_crr=est.name != "freeroll")

    @property
    def omega(self) -> float:
        return float(self.route["omega"])

    @property
    def t_omega(self) -> float:
        return float(self.route["t_omega"])


class WheelSet:
    """The wheels, their estimators in one :class:`~tirevs.engine.kernel.Bank`, and their
    lifecycle."""

    def __init__(self, config: ServiceConfig, admission: Admission, stats: EngineStats) -> None:
        self.config = config
        self.inputs = admission
        self.stats = stats
        truck = config.truck_params()
        self.wheels: list[Wheel] = []
        for i, w in enumerate(config.wheels):
            est = _make_estimator(config, w, w.params(truck))
            p_nom_kpa = est.params.nominal_pressure_bar * 100.0
            mon = UnderInflationMonitor(config.warning, w.reference_pressure_kpa or p_nom_kpa,
                                        config.estimator.ambient_temperature_degc)
            self.wheels.append(Wheel(i, w, est, mon, admission.state.wheels[i]))
        self.bank = _bank([wh.est for wh in self.wheels])
        self.waiting: list[Wheel] = list(self.wheels)  # not started yet (or again)
        #: per wheel: learning its calibration (set by tirevs.engine.calibration)
        self.calibrating = [False] * len(self.wheels)
        #: per wheel: its calibration has no scale yet, it starts once seeded (set by
        #: tirevs.engine.calibration: started on a reference 2-3 % off, an estimator at
        #: a_R 0.015 diverges and restarts over and over until then)
        self.seeding = [False] * len(self.wheels)
        #: per wheel: what the warning monitor takes off the pressure estimate [kPa]: the
        #: common mode the wheels show together (set by the calibration's relative
        #: comparison; a loss no other wheel shares stays whole)
        self.warning_offset_kpa = [0.0] * len(self.wheels)
        admission.clock["waiting"] = len(self.waiting)
        # views of the inputs' times, bound once for reason() (a field of the record costs
        # three times as much to read)
        clock = admission.state.clock
        self._t_v, self._t_torque, self._t_gear = (clock[name] for name in
                                                   ("t_v", "t_torque", "t_gear"))
        self._t_omega = admission.state.wheels["t_omega"]
        self._held_until = clock["held_until"]
        self._log_reset = [RateLimitedLog(log, logging.WARNING, EVENT_LOG_PERIOD_S)
                           for _ in self.wheels]

    def set_load(self, load: float) -> None:
        """Put a learnt load, ``load`` times each wheel's configured one, into the
        estimators' parameters (their rows of the bank, and theirs for the Python path):
        a driven wheel's slip from its torque, eq. (1)-(2) and (8), goes with 1 / F_z, and
        the thermal model (11) with F_z. tirevs.engine.reference learns it only where every
        driven wheel runs the radius estimator (``reference.corrected``)."""
        for wh in self.wheels:
            _, _, prm, _ = wh.est.kernel()
            self.bank.params[wh.index, I_FZ] = prm[I_FZ] = wh.prm[I_FZ] * load

    def apply(self, t_s: float) -> None:
        """Apply the measurements in ``bank.meas`` (rows v, omega, u; nan = not in this
        frame) to every running wheel in one compiled call, and start the wheels that wait
        for their first complete inputs (the Python path's; the compiled path steps the
        wheels itself)."""
        active = self.bank.active
        waiting = self.waiting
        if t_s < self._held_until[0]:  # a gate holds some wheel (tirevs.engine.gates)
            self.stats.count("samples", kernel.hold_rows(*self.bank, *self.inputs.state, t_s))
        if waiting:
            started = [wh for wh in waiting
                       if not self.seeding[wh.index] and self._start(wh, t_s)]
            for wh in started:
                waiting.remove(wh)
                active[wh.index] = False  # it has had this frame's measurements
            self.inputs.clock["waiting"] = len(waiting)
            n, bad = kernel.step_rows(*self.bank, t_s)
            for wh in started:
                active[wh.index] = True
        else:
            n, bad = kernel.step_rows(*self.bank, t_s)
        self.stats.count("samples", n)
        if bad:
            self.diverged(t_s)

    def diverged(self, t_s: float) -> None:
        """Stop and flag the wheels the last step took out of the physical region."""
        for wh in self.wheels:
            if wh.started and not self.bank.active[wh.index]:
                self.stop(wh)
                self.stats.resets += 1
                wh.diverged_at = t_s
                x = wh.est.state
                if not wh.cfg.driven and T_BOUNDS_DEGC[0] < x[2] < T_BOUNDS_DEGC[1]:
                    # a free wheel's temperature is the thermal model's alone, whatever its
                    # pressure did: it restarts from it, at the reference pressure
                    wh.resume = WheelCheckpoint(wh.cfg.location, float(x[2]),
                                                wh.monitor.reference_kpa / 100.0, 0.0, 0.0,
                                                wh.monitor.level)
                self._log_reset[wh.index](
                    t_s, "wheel %s: estimator diverged at t=%.3f s (P=%g bar, T=%g degC); "
                    "reset", wh.cfg.name, t_s, x[3], x[2])

    def stop(self, wh: Wheel) -> None:
        """The wheel waits for its next complete inputs to start again."""
        wh.started = False
        self.bank.active[wh.index] = False
        if wh not in self.waiting:
            self.waiting.append(wh)
        self.inputs.clock["waiting"] = len(self.waiting)

    def _start(self, wh: Wheel, t_s: float) -> bool:
        """Start a wheel's estimator from the first complete set of inputs: the measured
        speeds, and a checkpoint's temperature and pressure or else the ambient temperature
        and the reference pressure."""
        inputs = self._inputs(wh)
        if inputs is None:
            return False
        v, u = inputs
        ck = wh.resume
        wh.resume = None  # a checkpoint seeds one start only, not a reset after divergence
        if ck is not None:
            wh.est.reset(InitialGuess(v, wh.omega, ck.temperature_degc, ck.pressure_bar),
                         sd_temperature_degc=ck.sd_temperature_degc or None,
                         sd_pressure_bar=ck.sd_pressure_bar or None)
        else:
            wh.est.reset(InitialGuess(v, wh.omega,
                                      self.config.estimator.ambient_temperature_degc,
                                      wh.monitor.reference_kpa / 100.0))
        x = wh.est.state
        wh.checks.start(t_s, float(x[2]), v, known=ck is not None,
                        pressure_kpa=float(x[3]) * 100.0)
        wh.est.update(Sample(t_s, v, wh.omega, u))
        wh.started = True
        self.bank.active[wh.index] = True
        self.stats.count("samples")
        return True

    def _inputs(self, wh: Wheel) -> tuple[float, float] | None:
        """A wheel's speed reference and wheel torque now (nan on a free wheel, which has
        none), or None while they or its wheel speed are not all there."""
        v = self.inputs.input("v") * float(wh.route["v_scale"])
        u = self.inputs.wheel_torque() if wh.cfg.driven else NAN
        if not (v == v and wh.omega == wh.omega and (u == u or not wh.cfg.driven)):
            return None
        return v, u

    def reason(self, wh: Wheel, now: float) -> Reason:
        """Why the wheel's estimate is (not) valid at bus time ``now``."""
        if now - wh.diverged_at < 1.0:
            return Reason.DIVERGED
        if not wh.started:
            if wh.cfg.driven and not self.inputs.clock["k_torque"] > 0.0:
                return Reason.NO_REFERENCE_TORQUE  # nan until EC1 (none configured)
            return Reason.CALIBRATING if self.seeding[wh.index] and \
                self._inputs(wh) is not None else Reason.WAITING
        stale = self.inputs.stale_s
        if now - self._t_omega[wh.index] > stale[wh.speed_pgn]:
            return Reason.WHEEL_SPEED_STALE
        if now - self._t_v[0] > stale[self.inputs.v_pgn]:
            return Reason.VEHICLE_SPEED_STALE
        if wh.cfg.driven:  # on a free wheel no torque reaches it: EEC1 and ETC2 do not matter
            if now - self._t_torque[0] > stale[PGN_EEC1]:
                return Reason.TORQUE_STALE
            if now - self._t_gear[0] > stale[PGN_ETC2]:
                return Reason.GEAR_STALE
        if self.calibrating[wh.index]:
            return Reason.CALIBRATING
        gate = self.inputs.gate_holding(wh.index, now)
        if gate >= 0:
            return HELD_REASONS[gate]
        return Reason.OK


def _make_estimator(config: ServiceConfig, w: WheelConfig, params) -> Estimator:
    """A wheel's estimator: the configured one on a driven wheel (``radius``: ``freeroll``
    with its drive slip), ``freeroll`` on a free one (its wheel-speed quantisation that of
    the wheel's message)."""
    t_amb = config.estimator.ambient_temperature_degc
    radius = config.estimator.name == DRIVEN_RADIUS
    if w.driven and not radius:
        return make_estimator(config.estimator.name, params, config.estimator.gains,
                              t_ambient_degc=t_amb)
    gains = dict(config.estimator.freeroll_gains)
    if w.driven:
        gains["driven"] = 1.0  # its drive slip from the wheel torque
    if w.dual:
        gains["tires"] = 2.0
    if w.speed_signal.startswith("EBC2."):
        gains.setdefault("omega_step_mps", EBC2_STEP_MPS)
    return make_estimator("freeroll", params, gains, t_ambient_degc=t_amb)


def _bank(estimators: list[Estimator]) -> kernel.Bank:
    """The kernel's rows of the estimators (each bound to its state row): kinds, states,
    parameters and gains, rows padded to the longest."""
    n = len(estimators)
    kinds = np.zeros(n, dtype=np.int64)
    states = np.zeros((n, max(e.n_state for e in estimators)))
    first = estimators[0].kernel()
    params = np.zeros((n, first[2].shape[0]))
    gains = np.zeros((n, max(e.kernel()[3].shape[0] for e in estimators)))
    for i, est in enumerate(estimators):
        step, _, prm, g = est.kernel()
        if step not in kernel.KIND_OF_STEP:
            raise ValueError(f"estimator {est.name!r} has no compiled path")
        kinds[i] = int(kernel.KIND_OF_STEP[step])  # an IntEnum argument is slow to dispatch
        est.bind(states[i, :est.n_state])
        params[i] = prm
        gains[i, :g.shape[0]] = g
    return kernel.Bank(kinds, states, params, gains, np.full((3, n), NAN),
                       np.zeros(n, dtype=np.bool_))
