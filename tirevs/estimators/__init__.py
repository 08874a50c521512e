"""Estimators of the tire state: pure math, no threads, no CAN.

Every estimator has the same per-sample interface, :meth:`Estimator.update`, which
integrates the estimator from its last update to the sample's time stamp and applies the
sample's measurements; the daemon calls it on each CAN frame, replay calls it in log order,
and :meth:`Estimator.run` feeds a whole recording through the very same compiled step (so
batch and per-frame results are identical).

Five estimators are provided (``ALL_ESTIMATORS``; a config chooses among all but
``freeroll``, ``ESTIMATORS``, for its driven wheels):

``literal``
    The sliding-mode observer of eq. (18) exactly as printed, with the paper's gains.
``corrected``
    Eq. (18) with the corrections the model's sensitivities call for: the pressure
    injection's sign reversed (higher pressure -> larger radius -> *lower* wheel speed), the
    temperature and pressure gains sized to the physical rates, and boundary layers
    ``sat(e/phi)`` in place of ``sign(e)`` so that it also works at CAN sampling periods.
``freeroll``
    A free-rolling wheel's estimator (no torque): the radius against the speed reference,
    the pressure from it by (12)-(13), the temperature from (9)-(11); the engine runs it on
    every wheel configured ``driven: false``.
``ekf``
    An extended Kalman filter on the same model (14), with the measurement noise of the
    sensors, a random walk for pressure and a jump detector on the wheel-speed innovation
    that re-opens the pressure covariance when the tire loses (or regains) air quickly.
``ekf-mass``
    The EKF with the quarter car's load (its mass and normal force, as a ratio to the
    configured truck's) a fifth state, learnt online; the torque's quantisation (EEC1's
    whole percent) in its process noise.

See docs/reproduction.md for the analysis.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Mapping

from tirevs.estimators.base import Estimator, EstimatorResult, InitialGuess
from tirevs.estimators.ekf import EkfGains, ExtendedKalmanFilter
from tirevs.estimators.ekf_mass import EkfMassGains, MassLearningEkf
from tirevs.estimators.freeroll import FreeRollGains, FreeRollingEstimator
from tirevs.estimators.smo import CorrectedSlidingModeObserver, SlidingModeObserver, SmoGains
from tirevs.model import ModelParams

__all__ = ["ALL_ESTIMATORS", "ESTIMATORS", "EkfGains", "EkfMassGains", "Estimator",
           "EstimatorResult", "ExtendedKalmanFilter", "MassLearningEkf", "FreeRollGains",
           "FreeRollingEstimator", "InitialGuess", "SlidingModeObserver",
           "CorrectedSlidingModeObserver", "SmoGains", "make_estimator"]

ESTIMATORS: dict[str, type[Estimator]] = {
    "literal": SlidingModeObserver,
    "corrected": CorrectedSlidingModeObserver,
    "ekf": ExtendedKalmanFilter,
    "ekf-mass": MassLearningEkf,
}
#: every estimator :func:`make_estimator` builds: those a config's ``estimator.name`` may
#: choose for the driven wheels (``ESTIMATORS``, the paper's reproduction runs them all) and
#: ``freeroll``, which the engine runs on every free-rolling wheel
ALL_ESTIMATORS: dict[str, type[Estimator]] = {**ESTIMATORS, "freeroll": FreeRollingEstimator}


def make_estimator(name: str, params: ModelParams | None = None,
                   gains: Mapping[str, Any] | None = None, initial: InitialGuess | None = None,
                   t_ambient_degc: float = 25.0) -> Estimator:
    """Build an estimator by name, with gain overrides by field name."""
    try:
        cls = ALL_ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r} (known: {', '.join(ALL_ESTIMATORS)})"
                         ) from None
    g = cls.default_gains()
    if gains:
        known = {f.name for f in fields(g)}
        bad = sorted(set(gains) - known)
        if bad:
            raise ValueError(f"unknown gain {bad[0]!r} for {name} "
                             f"(known: {', '.join(sorted(known))})")
        g = type(g)(**{**{f.name: getattr(g, f.name) for f in fields(g)}, **gains})
    return cls(params, g, initial, t_ambient_degc)
