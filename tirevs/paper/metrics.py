"""The paper's error metric (19) and convergence times.

Eq. (19) averages the relative error ``|x - x_hat| / |x|`` over the samples "from the instant
when estimated values start converging to real ones to 200 s". The paper does not define that
instant; we use the convergence time :func:`convergence_time` of the state behind each
error (temperature for ``e_T`` and ``e_rr``, pressure for ``e_P`` and ``e_R``). When an
estimate never converges, the window starts at the paper's own convergence instant
(``FALLBACK_START_S``) and the convergence time is reported as ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: relative error bands [-] inside which an estimate counts as converged
BAND = {"T": 0.05, "P": 0.01}
#: how long [s] the error must stay inside the band
HOLD_S = 5.0
#: window start [s] used when an estimate never converges: the paper's convergence times
#: (0.5 s for pressure and radius, Fig. 1; 18 s for temperature and C_rr with L3 = 1e4, Fig. 3)
FALLBACK_START_S = {"T": 18.0, "P": 0.5}


def relative_error(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """``|x - x_hat| / |x|`` sample by sample (non-finite estimates count as 100 %)."""
    err = np.abs((truth - estimate) / truth)
    return np.where(np.isfinite(err), err, 1.0)


def convergence_time(t: np.ndarray, rel_err: np.ndarray, band: float,
                     hold_s: float = HOLD_S) -> float | None:
    """First time after which the relative error stays within ``band`` for ``hold_s``.

    Returns ``None`` if that never happens before the end of the record minus ``hold_s``.
    """
    inside = rel_err <= band
    if not inside.any():
        return None
    # index of the next sample that is outside the band, for every sample
    n = len(t)
    next_out = np.full(n, n, dtype=np.int64)
    out_idx = np.flatnonzero(~inside)
    if out_idx.size:
        pos = np.searchsorted(out_idx, np.arange(n))
        valid = pos < out_idx.size
        next_out[valid] = out_idx[pos[valid]]
    t_end = np.append(t, np.inf)
    ok = inside & (t_end[next_out] - t >= hold_s) & (t[-1] - t >= hold_s)
    ok |= inside & (next_out == n) & (t[-1] - t >= hold_s)
    idx = np.flatnonzero(ok)
    return float(t[idx[0]]) if idx.size else None


@dataclass(frozen=True, slots=True)
class Errors:
    """Metric (19) in percent, and convergence times [s] (None = never)."""

    e_T: float
    e_P: float
    e_rr: float
    e_R: float
    tc_T: float | None
    tc_P: float | None

    def as_dict(self) -> dict:
        return {"e_T": self.e_T, "e_P": self.e_P, "e_rr": self.e_rr, "e_R": self.e_R,
                "tc_T": self.tc_T, "tc_P": self.tc_P}


def paper_errors(t: np.ndarray, truth: dict[str, np.ndarray], est: dict[str, np.ndarray],
                 t_end: float | None = None) -> Errors:
    """Metric (19) for temperature, pressure, C_rr and radius.

    Parameters
    ----------
    t : ndarray
        Sample times [s].
    truth, est : dict
        Arrays ``temperature``, ``pressure``, ``crr``, ``radius`` on the times ``t``.
    t_end : float, optional
        End of the averaging window (the paper's 200 s; default the last sample).
    """
    rel = {k: relative_error(truth[k], est[k]) for k in ("temperature", "pressure", "crr",
                                                         "radius")}
    tc_T = convergence_time(t, rel["temperature"], BAND["T"])
    tc_P = convergence_time(t, rel["pressure"], BAND["P"])
    start_T = tc_T if tc_T is not None else FALLBACK_START_S["T"]
    start_P = tc_P if tc_P is not None else FALLBACK_START_S["P"]
    end = t[-1] if t_end is None else t_end

    def mean(key: str, start: float) -> float:
        m = (t >= start) & (t <= end)
        if not m.any():
            return float("nan")
        return float(100.0 * rel[key][m].mean())

    return Errors(mean("temperature", start_T), mean("pressure", start_P),
                  mean("crr", start_T), mean("radius", start_P), tc_T, tc_P)
