"""The per-frame path shared by the daemon and replay: frames in, estimate frames out.

:class:`Engine` has no threads and never reads a clock: every call gets the time on the bus
clock. The daemon's observer thread calls :meth:`Engine.on_frame` for each received frame
and :meth:`Engine.poll` to collect the frames due for sending; replay calls the same two
methods in log order with the log's time stamps. A live bus and a replayed log therefore
give the same estimates.

Per frame: the frame is checked (:meth:`Engine._admit`: time stamps, one sender per input
PGN, repeats) and decoded (bad frames are counted by reason, unknown identifiers ignored);
the values update the input state (wheel speed -> ``omega = speed / brake_radius_m``,
vehicle speed, wheel torque from EEC1's percent torque and ETC2's gear ratio); each affected
wheel's estimator is stepped with the values the frame carried. For ordinary data frames all
of this is one compiled call (:mod:`tirevs.engine.kernel`), which :meth:`Engine.ingest` also makes
for many frames at once (replay's batches, the same code); the rest (frames that are not
ordinary data frames, address claims, a wheel's first start, a clock step, a divergence)
goes through the codec's records in Python, on the same state arrays. An estimate is
stale when one of its inputs is older than ``stale_multiple`` times its period; stale or
invalid estimates go out as "not available". A diverged estimator (non-finite or outside
physical bounds) is reset and flagged.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tirevs.config import ServiceConfig, WheelConfig
from tirevs.datatypes import NAN, Estimate, Sample
from tirevs.engine import kernel as K
from tirevs.engine.checkpoint import WheelCheckpoint, fingerprint
from tirevs.engine.warning import NO_WARNING, NOT_AVAILABLE, UNDER, UnderInflationMonitor
from tirevs.estimators import Estimator, InitialGuess, make_estimator
from tirevs.j1939.address import AddressClaimer, TokenBucket
from tirevs.j1939.codec import Codec, Eec1Frame, Etc2Frame, HrwFrame, Rejected
from tirevs.j1939.ids import (
    INPUT_NAMES,
    INPUT_PGNS,
    PGN_ADDRESS_CLAIMED,
    PGN_CCVS1,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_ID_MASK,
    PGN_REQUEST,
    PGN_VDS,
)
from tirevs.ratelimit import RateLimitedLog

log = logging.getLogger(__name__)

#: estimate status values of TIREVS_EST
STATUS_OK, STATUS_STALE, STATUS_DIVERGED, STATUS_NOT_AVAILABLE = 0, 1, 2, 3
#: why an estimate is not published as valid (carried in WheelReport.reason)
REASONS = ("ok", "waiting for inputs", "wheel speed stale", "vehicle speed stale",
           "torque stale", "gear ratio stale", "diverged (reset)")
#: default period [s] of an input whose DBC gives no cycle time
DEFAULT_PERIOD_S = 0.1
#: poll() before ``next_poll_s`` has nothing to do, unless the clock went back by more
POLL_CLOCK_BACK_S = 1.0
#: a frame of the same identifier sooner than this fraction of its period is a burst
BURST_FRACTION = 0.2
#: a frame older than the newest by more than this is a clock step back, not reordering
TIME_BACK_TOLERANCE_S = 0.5
#: inputs that resume after a longer silence restart the estimators (no integration over it)
GAP_RESEED_S = 5.0
#: a frame off the bus clock (a step back or a jump forward) is held as an outlier until a
#: second one agrees with it to within this [s]; then the clock follows (see Engine._admit)
JUMP_AGREE_S = GAP_RESEED_S
#: an outlier no later frame agreed with is forgotten after this much bus time [s]
JUMP_FORGET_S = 1.0
#: at most one log line per this much bus time when an input's sender changes
SENDER_LOG_PERIOD_S = 60.0
#: at most one log line per this much bus time for clock jumps, and per wheel for resets
EVENT_LOG_PERIOD_S = 10.0


@dataclass(frozen=True, slots=True)
class OutFrame:
    """A frame to send: bus time, 29-bit identifier, payload, and what it is."""

    t_s: float
    arbitration_id: int
    data: bytes
    kind: str


@dataclass(frozen=True, slots=True)
class WheelReport:
    """The published view of one wheel (for the demo table, replay CSV and health)."""

    t_s: float
    name: str
    location: int
    estimate: Estimate
    valid: bool
    reason: str
    warning: int
    loss_fraction: float
    quality: int


class EngineStats:
    """Counters of the per-frame path (for the health line and the replay summary).

    The counters of the compiled path (frames, decoded, na_values, samples, out_of_order,
    sender_changes and the rejections it makes) live in the engine's counter array; the
    attributes read and write it."""

    _ARRAY = {"frames": K.N_FRAMES, "decoded": K.N_DECODED, "na_values": K.N_NA,
              "samples": K.N_SAMPLES, "out_of_order": K.N_OUT_OF_ORDER,
              "sender_changes": K.N_SENDER_CHANGES}
    _REJECT_INDEX = {name: i for i, name in K.REJECTED.items()}

    def __init__(self, counters: np.ndarray | None = None) -> None:
        self._cnt = counters if counters is not None else np.zeros(K.N_CNT, dtype=np.int64)
        self._rejected_other: Counter = Counter()  # reasons only Python gives (the codec's)
        self.ignored = 0
        self.estimates_sent = 0
        self.tire_sent = 0
        self.warnings_raised = 0
        self.warnings_cleared = 0
        self.resets = 0
        self.rate_limited = 0
        self.claim_frames = 0
        self.time_jumps = 0

    def reject(self, reason: str) -> None:
        """Count a frame dropped for ``reason``."""
        i = self._REJECT_INDEX.get(reason)
        if i is None:
            self._rejected_other[reason] += 1
        else:
            self._cnt[i] += 1

    @property
    def rejected(self) -> Counter:
        """Dropped frames by reason (a copy)."""
        out = Counter(self._rejected_other)
        for i, name in K.REJECTED.items():
            if self._cnt[i]:
                out[name] = int(self._cnt[i])
        return out

    def as_dict(self) -> dict:
        rejected = self.rejected
        return {"frames": self.frames, "decoded": self.decoded, "ignored": self.ignored,
                "rejected": sum(rejected.values()),
                "rejected_by_reason": dict(rejected), "na_values": self.na_values,
                "samples": self.samples, "estimates_sent": self.estimates_sent,
                "tire_sent": self.tire_sent, "warnings_raised": self.warnings_raised,
                "warnings_cleared": self.warnings_cleared, "resets": self.resets,
                "out_of_order": self.out_of_order, "rate_limited": self.rate_limited,
                "claim_frames": self.claim_frames, "time_jumps": self.time_jumps,
                "sender_changes": self.sender_changes}


def _counter(index: int) -> property:
    def get(self: EngineStats) -> int:
        return int(self._cnt[index])

    def set_(self: EngineStats, value: int) -> None:
        self._cnt[index] = value
    return property(get, set_)


for _name, _index in EngineStats._ARRAY.items():
    setattr(EngineStats, _name, _counter(_index))


def quality_from_sd(sd_bar: float) -> int:
    """TIREVS_EST quality 0-5 from the pressure standard deviation (7 if unknown)."""
    if not math.isfinite(sd_bar):
        return 7
    for q, limit in ((5, 0.005), (4, 0.01), (3, 0.02), (2, 0.05), (1, 0.1)):
        if sd_bar <= limit:
            return q
    return 0


class _Wheel:
    """Input state, estimator and warning of one monitored wheel."""

    __slots__ = ("cfg", "est", "monitor", "ws", "started", "counter", "diverged_at",
                 "next_tire", "published_valid", "resume", "index")

    def __init__(self, cfg: WheelConfig, est: Estimator, monitor: UnderInflationMonitor):
        self.cfg = cfg
        self.est = est
        self.monitor = monitor
        self.ws = np.array([NAN, -math.inf])  # omega, its time (rebound by the engine)
        self.started = False
        self.counter = 0
        self.diverged_at = -math.inf
        self.next_tire = -math.inf
        self.published_valid = False
        self.resume: WheelCheckpoint | None = None
        self.index = 0

    @property
    def omega(self) -> float:
        return float(self.ws[0])

    @omega.setter
    def omega(self, value: float) -> None:
        self.ws[0] = value

    @property
    def t_omega(self) -> float:
        return float(self.ws[1])

    @t_omega.setter
    def t_omega(self, value: float) -> None:
        self.ws[1] = value


def _state_property(index: int) -> property:
    """An engine attribute kept in the compiled path's clock array."""
    def get(self: "Engine") -> float:
        return float(self._clk[index])

    def set_(self: "Engine", value: float) -> None:
        self._clk[index] = value
    return property(get, set_)


class Engine:
    """The per-frame estimation path for all monitored wheels.

    Parameters
    ----------
    config : ServiceConfig
        Wheels, torque chain, estimator, outputs, warnings.
    codec : Codec, optional
        Built from the config's DBC files if not given.
    on_warning : callable, optional
        Called with ``(WheelReport)`` when a wheel's warning level changes.
    """

    def __init__(self, config: ServiceConfig, codec: Codec | None = None,
                 on_warning: Callable[[WheelReport], None] | None = None) -> None:
        self.config = config
        self.codec = codec or Codec.from_files([config.resolve(p) for p in config.dbc.inputs],
                                               [config.resolve(p) for p in config.dbc.outputs])
        self.params = config.truck_params()
        self.on_warning = on_warning
        cycle = self.codec.input_cycle_time_s
        mult = config.service.stale_multiple
        self._stale_s = {pgn: mult * cycle.get(pgn, DEFAULT_PERIOD_S)
                         for pgn in self.codec.input_pgns}
        ref_msg, ref_field = config.speed_reference.split(".")
        self._v_pgn = INPUT_PGNS[ref_msg]
        self._v_field = ref_field
        self._k_torque = config.torque.pct_to_wheel_nm_per_ratio
        self._wheels: list[_Wheel] = []
        p_nom_kpa = self.params.nominal_pressure_bar * 100.0
        for w in config.wheels:
            est = make_estimator(config.estimator.name, self.params, config.estimator.gains,
                                 t_ambient_degc=config.estimator.ambient_temperature_degc)
            ref = w.reference_pressure_kpa or p_nom_kpa
            mon = UnderInflationMonitor(config.warning, ref,
                                        config.estimator.ambient_temperature_degc)
            self._wheels.append(_Wheel(w, est, mon))
        # routing: which wheels a wheel-speed message feeds, and from which field
        self._speed_routes: dict[int, list[tuple[_Wheel, str]]] = {}
        for wh in self._wheels:
            msg, fld = wh.cfg.speed_signal.split(".")
            self._speed_routes.setdefault(INPUT_PGNS[msg], []).append((wh, fld))
        self._input_keys = frozenset(pgn << 8 for pgn in self.codec.input_pgns)
        self._init_compiled(config, cycle)
        self.stats = EngineStats(self._cnt)
        self._sender_changes_logged = 0
        self._sender_logged_at = -math.inf
        self._log_jump = RateLimitedLog(log, logging.WARNING, EVENT_LOG_PERIOD_S)
        self._log_reset = [RateLimitedLog(log, logging.WARNING, EVENT_LOG_PERIOD_S)
                           for _ in self._wheels]
        self._waiting: list[_Wheel] = list(self._wheels)  # not started yet (or again)
        self._clk[K.C_WAITING] = len(self._waiting)
        self._apply = self._make_apply()
        self._next_est = -math.inf
        #: bus time from which :meth:`poll` may have frames to send: a poll in the second
        #: before it returns [] at once, and a caller may skip it
        self.next_poll_s = -math.inf
        self._last_reports: tuple[float, list[WheelReport]] = (-math.inf, [])
        self._est_period = 1.0 / config.output.estimate_rate_hz
        out = config.output
        self._out_kw = {"source_address": out.source_address, "priority": out.priority}
        self.claimer = AddressClaimer(out.name, out.source_address) if out.address_claim \
            else None
        self._claim_started = False
        self._pending: list[OutFrame] = []
        n = len(self._wheels)
        per_s = n * (out.estimate_rate_hz + (2 if out.send_tire2 else 1) / out.tire_period_s)
        rate = out.max_frames_per_s or 2.0 * per_s + 2.0 * n
        self._bucket = TokenBucket(rate, burst=max(4.0 * n, rate * 0.5))

    def _init_compiled(self, config: ServiceConfig, cycle: dict[int, float]) -> None:
        """The arrays of the compiled per-frame path (tirevs.engine.kernel): estimator states, input
        state, one slot per input PGN with its field table, the wheel-speed routes."""
        first = self._wheels[0].est
        n = len(self._wheels)
        # every wheel's estimator state is a row of one array, stepped by one compiled call
        # per frame (the wheels share the truck, the estimator and its gains)
        self._states = np.zeros((n, first.n_state))
        self._ws = np.zeros((n, 2))
        for i, wh in enumerate(self._wheels):
            wh.index = i
            wh.est.bind(self._states[i])
            wh.ws = self._ws[i]
            wh.ws[:] = (NAN, -math.inf)
        step, _, self._prm, self._gains = first.kernel()
        if step not in K.KIND_OF_STEP:
            raise ValueError(f"estimator {config.estimator.name!r} has no compiled path")
        self._kind = K.KIND_OF_STEP[step]
        self._m = np.full((3, n), NAN)
        self._active = np.zeros(n, dtype=np.bool_)
        pgns = sorted(self.codec.input_pgns)
        self._slot = {pgn: k for k, pgn in enumerate(pgns)}
        self._clk, self._si, self._sf, self._sp, self._cnt = K.new_state(len(pgns))
        clk = self._clk
        gear = config.torque.gear_ratio
        clk[K.C_GEAR] = gear if gear else NAN
        clk[K.C_T_GEAR] = math.inf if gear else -math.inf
        clk[K.C_K_TORQUE] = self._k_torque
        clk[K.C_TOL_BACK] = TIME_BACK_TOLERANCE_S
        clk[K.C_GAP] = GAP_RESEED_S
        clk[K.C_AGREE] = JUMP_AGREE_S
        clk[K.C_FORGET] = JUMP_FORGET_S
        clk[K.C_POLL_BACK] = POLL_CLOCK_BACK_S
        tables = {pgn: self.codec.field_table(pgn) for pgn in pgns}
        n_f = max(len(f) for _, f in tables.values())
        self._fi = np.zeros((len(pgns), n_f, 3), dtype=np.int64)
        self._ff = np.zeros((len(pgns), n_f, 2))
        pinned = {INPUT_PGNS[name]: sa for name, sa in config.input_sources.items()}
        routed = set(self._speed_routes) | {self._v_pgn}
        for pgn, k in self._slot.items():
            length, fields = tables[pgn]
            si, sf = self._si[k], self._sf[k]
            si[K.I_KEY] = pgn << 8
            si[K.I_LEN] = length
            si[K.I_PIN] = pinned.get(pgn, -1)
            si[K.I_NFIELDS] = len(fields)
            si[K.I_AUX] = 2 if pgn == PGN_EEC1 and len(fields) > 2 else -1
            sf[K.F_STALE] = self._stale_s[pgn]
            sf[K.F_MIN_INTERVAL] = BURST_FRACTION * cycle.get(pgn, DEFAULT_PERIOD_S)
            for f, (shift, mask, vmax, _, scale, offset) in enumerate(fields):
                self._fi[k, f] = (shift, mask, vmax)
                self._ff[k, f] = (scale, offset)
            if pgn == PGN_HRW and pgn in self._speed_routes and pgn != self._v_pgn:
                role = K.ROLE_WHEELS
            elif pgn == self._v_pgn and pgn in (PGN_CCVS1, PGN_VDS) \
                    and pgn not in self._speed_routes:
                role = K.ROLE_SPEED
            elif pgn == PGN_EEC1:
                role = K.ROLE_TORQUE
            elif pgn == PGN_ETC2:
                role = K.ROLE_GEAR
            elif pgn in routed:
                role = K.ROLE_PYTHON  # EBC2's relative speeds: the codec's record
            else:
                role = K.ROLE_OTHER
            si[K.I_ROLE] = role
            # the fields whose not-available values count (na_values): those the estimators
            # use (wheel speeds: set per route below; speed, torque, gear: the first; EBC2's
            # record: all)
            si[K.I_USED] = 0 if role in (K.ROLE_OTHER, K.ROLE_WHEELS) else \
                (1 << len(fields)) - 1 if role == K.ROLE_PYTHON else 1
        self._wr = np.full((n, 2), -1, dtype=np.int64)
        self._wf = np.array([wh.cfg.brake_radius_m for wh in self._wheels])
        for wh, fld in self._speed_routes.get(PGN_HRW, []):
            self._wr[wh.index] = (self._slot[PGN_HRW], HrwFrame.VALUE_FIELDS.index(fld))
            if self._si[self._slot[PGN_HRW], K.I_ROLE] == K.ROLE_WHEELS:
                self._si[self._slot[PGN_HRW], K.I_USED] |= 1 << int(self._wr[wh.index, 1])
        # one frame for the daemon's calls
        self._one_t = np.zeros(1)
        self._one_arb = np.zeros(1, dtype=np.uint32)
        self._one_len = np.zeros(1, dtype=np.uint8)
        self._one_pay = np.zeros(1, dtype=np.uint64)
        self._load_compiled()

    def _load_compiled(self) -> None:
        """Load (or compile) the compiled path's functions now, on copies of the state, so
        that the first frame does not wait for them (seconds on a slow gateway)."""
        clk, si, sf, sp, cnt = (a.copy() for a in (self._clk, self._si, self._sf, self._sp,
                                                   self._cnt))
        K.admit(clk, si, sf, sp, cnt, 0, 0x18FEF100, 0.0, np.uint64(0), 8)
        K.step_rows(self._kind, self._states.copy(), self._prm, self._gains, 0.0,
                    self._m.copy(), np.zeros_like(self._active))
        K.ingest(self._kind, self._states.copy(), self._prm, self._gains, self._m.copy(),
                 np.zeros_like(self._active), clk, si, sf, sp, cnt, self._fi, self._ff,
                 self._wr, self._wf, self._ws.copy(), self._one_t[:0], self._one_arb[:0],
                 self._one_len[:0], self._one_pay[:0], 0, math.inf, math.inf)

    _v = _state_property(K.C_V)
    _t_v = _state_property(K.C_T_V)
    _torque_pct = _state_property(K.C_PCT)
    _t_torque = _state_property(K.C_T_PCT)
    _gear = _state_property(K.C_GEAR)
    _t_gear = _state_property(K.C_T_GEAR)
    _last_t = _state_property(K.C_LAST_T)

    # ------------------------------------------------------------------ inputs
    def on_frame(self, arbitration_id: int, data: bytes, t_s: float,
                 is_extended: bool = True, is_remote: bool = False, is_error: bool = False,
                 is_fd: bool = False) -> None:
        """Decode one received frame and update the estimators it concerns."""
        if is_extended and not (is_error or is_remote or is_fd) and len(data) <= 8:
            self._one_t[0] = t_s
            self._one_arb[0] = arbitration_id
            self._one_len[0] = len(data)
            self._one_pay[0] = int.from_bytes(data, "little")
            self.ingest(self._one_t, self._one_arb, self._one_len, self._one_pay)
        else:
            self._python_frame(arbitration_id, data, t_s, is_extended, is_remote, is_error,
                               is_fd)

    def ingest(self, t: np.ndarray, arb: np.ndarray, length: np.ndarray,
               payload: np.ndarray, k: int = 0, *, polls: bool = False,
               idle_s: float = math.inf) -> tuple[int, int]:
        """Process ordinary 29-bit data frames ``k, k+1, ...`` (arrays of time stamps,
        identifiers, data lengths and little-endian payloads, as ``on_frame`` would one by
        one) until all are done or, with ``polls``, the caller has to poll.

        Returns ``(k, why)``: ``why`` is ``ingest.DONE`` (``k`` = the number of frames),
        ``ingest.POLL`` (with ``polls``: after frame ``k - 1`` :meth:`poll` has frames due,
        see ``next_poll_s``) or ``ingest.IDLE`` (frame ``k`` comes more than ``idle_s``
        after :attr:`bus_time_s`; it is not processed yet, and the next call starting at
        ``k`` processes it)."""
        n = t.shape[0]
        check_idle = False
        while k < n:
            if check_idle and t[k] > self._clk[K.C_LAST_T] + idle_s:
                return k, K.IDLE
            k, why = K.ingest(self._kind, self._states, self._prm, self._gains, self._m,
                              self._active, self._clk, self._si, self._sf, self._sp,
                              self._cnt, self._fi, self._ff, self._wr, self._wf, self._ws,
                              t, arb, length, payload, k,
                              self.next_poll_s if polls else math.inf, idle_s)
            if self._cnt[K.N_SENDER_CHANGES] != self._sender_changes_logged:
                self._log_sender_change(float(t[k - 1]))
            if why == K.DONE or why == K.POLL or why == K.IDLE:
                return k, why
            if why == K.DIVERGED:
                tk = float(t[k - 1])
                self._diverged(tk)
                if polls and not self.next_poll_s - POLL_CLOCK_BACK_S <= tk < self.next_poll_s:
                    return k, K.POLL  # as after any frame
                check_idle = True
                continue
            # the frame k is the engine's Python's (a clock step, a wheel to start, EBC2)
            tk = float(t[k])
            if why == K.TIME_JUMP:
                self._time_jump(tk)
            ln = int(length[k])
            self._python_frame(int(arb[k]), int(payload[k]).to_bytes(ln, "little"), tk,
                               True, False, False, False)
            k += 1
            if polls and not self.next_poll_s - POLL_CLOCK_BACK_S <= tk < self.next_poll_s:
                return k, K.POLL
            check_idle = True
        return k, K.DONE

    @property
    def bus_time_s(self) -> float:
        """The newest input time stamp used (-inf before the first): the engine's clock."""
        return float(self._clk[K.C_LAST_T])

    def presence(self) -> dict[int, tuple[int, float, float, float, float, float]]:
        """Per input PGN, of the frames used so far: ``(frames, first, last, longest gap,
        where it began, time stale)``, the time stale being the sum over the gaps of what
        exceeds the input's stale time."""
        return {pgn: (int(self._sf[k, K.F_FRAMES]),) + tuple(
            float(x) for x in self._sf[k, [K.F_FIRST, K.F_LAST, K.F_LONGEST, K.F_LONGEST_AT,
                                           K.F_STALE_SUM]])
            for pgn, k in self._slot.items()}

    def stale_time_s(self, pgn: int) -> float:
        """The stale time of input ``pgn`` [s]."""
        return float(self._sf[self._slot[pgn], K.F_STALE])

    def _log_sender_change(self, t_s: float) -> None:
        """A log line (at most one per SENDER_LOG_PERIOD_S of bus time) when an input PGN
        follows a new sender."""
        n = int(self._cnt[K.N_SENDER_CHANGES])
        self._sender_changes_logged = n
        if self._sender_logged_at <= t_s < self._sender_logged_at + SENDER_LOG_PERIOD_S:
            return
        self._sender_logged_at = t_s
        now = ", ".join(f"{INPUT_NAMES.get(pgn, pgn)} from 0x{self._si[k, K.I_SENDER] & 0xFF:02X}"
                        for pgn, k in self._slot.items() if self._si[k, K.I_SENDER] >= 0)
        log.info("an input's sender fell silent and another took over at %.3f s (%d sender "
                 "changes so far); inputs now: %s", t_s, n, now)

    def _python_frame(self, arbitration_id: int, data: bytes, t_s: float, is_extended: bool,
                      is_remote: bool, is_error: bool, is_fd: bool) -> None:
        """The frames the compiled path leaves to Python: not ordinary data frames, address
        claims and requests, EBC2's relative speeds, and inputs while a wheel waits to
        start. The same checks as the compiled path, through the codec's records."""
        st = self.stats
        st.frames += 1
        key = arbitration_id & PGN_ID_MASK
        if key not in self._input_keys and not is_error:
            pf = arbitration_id >> 16 & 0xFF
            if self.claimer is not None and (pf == 0xEE or pf == 0xEA) and not is_remote:
                for arb, payload in self.claimer.on_frame(arbitration_id, bytes(data), t_s):
                    self._pending.append(OutFrame(t_s, arb, payload, "claim"))
                    self.next_poll_s = -math.inf
            st.ignored += 1
            return
        rec = self.codec.decode(arbitration_id, data, t_s, is_extended, is_remote=is_remote,
                                is_error=is_error, is_fd=is_fd)
        if rec is None:
            st.ignored += 1
            return
        if isinstance(rec, Rejected):
            st.reject(rec.reason.name)
            return
        slot = self._slot[rec.pgn]
        payload = np.uint64(int.from_bytes(data[:8], "little"))
        if not self._admit(arbitration_id, payload, min(len(data), 8), t_s, slot):
            return
        st.na_values += K.count_na(payload, self._fi, self._si, slot)
        pgn = rec.pgn
        if pgn == self._v_pgn:
            v = getattr(rec, self._v_field)
            if v == v:
                self._v = v
                self._t_v = t_s
                self._m.fill(NAN)
                self._m[0].fill(v)
                self._apply(t_s)
        routes = self._speed_routes.get(pgn)
        if routes is not None:
            self._m.fill(NAN)
            mw = self._m[1]
            fed = False
            for wh, fld in routes:
                speed = getattr(rec, fld)
                if speed == speed:
                    wh.omega = speed / wh.cfg.brake_radius_m
                    wh.t_omega = t_s
                    mw[wh.index] = wh.omega
                    fed = True
            if fed:
                self._apply(t_s)
        if type(rec) is Eec1Frame:
            pct = rec.engine_torque_pct
            if pct == pct:
                self._torque_pct = pct
                self._t_torque = t_s
                u = self._wheel_torque()
                if u == u:
                    self._m.fill(NAN)
                    self._m[2].fill(u)
                    self._apply(t_s)
        elif type(rec) is Etc2Frame:
            if rec.gear_ratio == rec.gear_ratio and rec.gear_ratio > 0:
                self._gear = rec.gear_ratio
                self._t_gear = t_s

    def _admit(self, arbitration_id: int, payload: np.uint64, length: int, t_s: float,
               slot: int) -> bool:
        """Checks of a decoded input frame before it is used: False if it is dropped (and
        counted under ``stats.rejected``). The checks are the compiled path's
        (:func:`tirevs.engine.kernel.admit`), the same for every frame:

        * BAD_TIMESTAMP: a time stamp that is not finite.
        * FOREIGN_SOURCE: J1939 lets several ECUs send one PGN (and a faulty or hostile node
          can send any), so each input PGN follows one sender: the first heard, or the one
          ``input_sources`` pins. Another sender's frames are dropped while that one is live;
          once it has been silent for the message's stale time, the next sender is followed
          (counted in ``sender_changes``, logged).
        * TIME_OUTLIER: a frame more than TIME_BACK_TOLERANCE_S before the bus clock or
          GAP_RESEED_S after it. One such frame alone is a stray stamp and is dropped; when a
          second agrees with it (within JUMP_AGREE_S), the clock stepped or the inputs
          resumed after a gap: the estimators restart there (``time_jumps``) and that frame
          is used. Frames stamped slightly back are used as ``out_of_order`` (the estimators
          skip samples older than their time).
        * DUPLICATE / BURST: a sender repeats a message far faster than its period only when
          something is wrong (a bridged duplicate, a babbling node, a fuzzer): such frames
          would count one measurement many times.
        """
        args = (self._clk, self._si, self._sf, self._sp, self._cnt, slot, arbitration_id,
                t_s, payload, length)
        verdict = K.admit(*args)
        if verdict == K.JUMP:
            self._time_jump(t_s)
            verdict = K.admit(*args)
        if self._cnt[K.N_SENDER_CHANGES] != self._sender_changes_logged:
            self._log_sender_change(t_s)
        return verdict == K.ADMIT

    def _time_jump(self, t_s: float) -> None:
        """The bus clock stepped, or the inputs resume after a long gap: restart every
        estimator at the next complete inputs, from its current slow states."""
        self.stats.time_jumps += 1
        self._log_jump(t_s, "bus time jumped from %.3f s to %.3f s: estimators restart from "
                       "their current temperature and pressure", self._last_t, t_s)
        resume = {ck.location: ck for ck in self.checkpoint()}
        for wh in self._wheels:
            ck = resume.get(wh.cfg.location)
            if ck is not None:
                wh.resume = ck
            self._stop_wheel(wh)
            wh.t_omega = -math.inf
            wh.omega = NAN
        self._t_v = self._t_torque = -math.inf
        self._v = self._torque_pct = NAN
        self._si[:, K.I_SENDER] = -1
        self._sf[:, K.F_LAST_T] = -math.inf
        self._clk[K.C_HAS_OUT] = 0.0
        if math.isfinite(self._t_gear):
            self._t_gear = -math.inf
        self._last_t = t_s

    def _wheel_torque(self) -> float:
        return self._torque_pct * self._k_torque * self._gear

    def _make_apply(self):
        """The function that applies the measurements in ``self._m`` (rows v, omega, u; nan
        = not in this frame) to every running wheel in one compiled call, and starts the
        wheels that wait for their first complete inputs (the Python path's; the compiled
        path steps the wheels itself)."""
        step_rows, kind = K.step_rows, self._kind
        states, prm, gains = self._states, self._prm, self._gains
        m, act, waiting, st, clk = self._m, self._active, self._waiting, self.stats, self._clk

        def apply(t_s: float) -> None:
            if waiting:
                started = [wh for wh in waiting if self._start(wh, t_s)]
                for wh in started:
                    waiting.remove(wh)
                    act[wh.index] = False  # it has had this frame's measurements
                clk[K.C_WAITING] = len(waiting)
                n, bad = step_rows(kind, states, prm, gains, t_s, m, act)
                for wh in started:
                    act[wh.index] = True
            else:
                n, bad = step_rows(kind, states, prm, gains, t_s, m, act)
            st.samples += n
            if bad:
                self._diverged(t_s)
        return apply

    def _diverged(self, t_s: float) -> None:
        for wh in self._wheels:
            if wh.started and not self._active[wh.index]:
                self._stop_wheel(wh)
                self.stats.resets += 1
                wh.diverged_at = t_s
                x = wh.est.state
                self._log_reset[wh.index](
                    t_s, "wheel %s: estimator diverged at t=%.3f s (P=%g bar, T=%g degC); "
                    "reset", wh.cfg.name, t_s, x[3], x[2])

    def _stop_wheel(self, wh: _Wheel) -> None:
        """The wheel waits for its next complete inputs to start again."""
        wh.started = False
        self._active[wh.index] = False
        if wh not in self._waiting:
            self._waiting.append(wh)
        self._clk[K.C_WAITING] = len(self._waiting)

    def _start(self, wh: _Wheel, t_s: float) -> bool:
        """Start a wheel's estimator from the first complete set of inputs: the measured
        speeds, and a checkpoint's temperature and pressure or else the ambient temperature
        and the reference pressure."""
        u = self._wheel_torque()
        if not (self._v == self._v and wh.omega == wh.omega and u == u):
            return False
        ck = wh.resume
        wh.resume = None  # a checkpoint seeds one start only, not a reset after divergence
        if ck is not None:
            wh.est.reset(InitialGuess(self._v, wh.omega, ck.temperature_degc, ck.pressure_bar),
                         sd_temperature_degc=ck.sd_temperature_degc or None,
                         sd_pressure_bar=ck.sd_pressure_bar or None)
        else:
            wh.est.reset(InitialGuess(self._v, wh.omega,
                                      self.config.estimator.ambient_temperature_degc,
                                      wh.monitor.reference_kpa / 100.0))
        wh.est.update(Sample(t_s, self._v, wh.omega, u))
        wh.started = True
        self._active[wh.index] = True
        self.stats.samples += 1
        return True

    # ------------------------------------------------------------------ checkpoints
    @property
    def fingerprint(self) -> str:
        """What a checkpoint of this engine is valid for: estimator, gains, truck, wheels."""
        c = self.config
        return fingerprint([c.estimator.name, sorted(c.estimator.gains.items()),
                            self.params.to_dict(),
                            [(w.location, w.speed_signal, w.brake_radius_m) for w in c.wheels]])

    def checkpoint(self) -> list[WheelCheckpoint]:
        """The slow states of the wheels whose estimator is running and sane."""
        out = []
        for wh in self._wheels:
            if not wh.started:
                continue
            x = wh.est.state
            if not (math.isfinite(x[2]) and math.isfinite(x[3])):
                continue
            sd_t, sd_p = wh.est.temperature_sd_degc(), wh.est.pressure_sd_bar()
            out.append(WheelCheckpoint(wh.cfg.location, float(x[2]), float(x[3]),
                                       sd_t if math.isfinite(sd_t) else 0.0,
                                       sd_p if math.isfinite(sd_p) else 0.0,
                                       wh.monitor.level))
        return out

    def resume(self, wheels: list[WheelCheckpoint]) -> int:
        """Seed the next start of each wheel from a checkpoint; returns how many matched."""
        by_loc = {w.location: w for w in wheels}
        n = 0
        for wh in self._wheels:
            ck = by_loc.get(wh.cfg.location)
            if ck is not None:
                wh.resume = ck
                wh.monitor.restore_level(ck.warning)
                n += 1
        return n

    # ------------------------------------------------------------------ outputs
    def _reason(self, wh: _Wheel, now: float) -> str:
        if now - wh.diverged_at < 1.0:
            return REASONS[6]
        if not wh.started:
            return REASONS[1]
        speed_pgn = INPUT_PGNS[wh.cfg.speed_signal.split(".")[0]]
        if now - wh.t_omega > self._stale_s[speed_pgn]:
            return REASONS[2]
        if now - self._t_v > self._stale_s[self._v_pgn]:
            return REASONS[3]
        if now - self._t_torque > self._stale_s[PGN_EEC1]:
            return REASONS[4]
        if now - self._t_gear > self._stale_s[PGN_ETC2]:
            return REASONS[5]
        return REASONS[0]

    def report(self, now_s: float) -> list[WheelReport]:
        """The current published view of every wheel at bus time ``now_s``."""
        return [self._report_one(wh, now_s)[0] for wh in self._wheels]

    def _report_one(self, wh: _Wheel, now_s: float, monitor: bool = False
                    ) -> tuple[WheelReport, bool]:
        """One wheel's view; with ``monitor`` the warning monitor takes the estimate first.
        Returns the report and whether the warning level changed."""
        reason = self._reason(wh, now_s)
        e = wh.est.estimate()
        valid = reason == "ok" and e.valid
        changed = False
        if monitor and valid:
            changed = wh.monitor.update(now_s, e.pressure_pa / 1000.0, e.temperature_degc)
        level = wh.monitor.level if valid else NOT_AVAILABLE
        return WheelReport(now_s, wh.cfg.name, wh.cfg.location, e, valid, reason, level,
                           wh.monitor.loss_fraction,
                           quality_from_sd(wh.est.pressure_sd_bar()) if valid else 7), changed

    @property
    def may_send(self) -> bool:
        """False while the address is not (or no longer) ours."""
        return self.claimer is None or self.claimer.may_send

    def can_filters(self) -> list[dict]:
        """Kernel receive filters: the input PGNs from any sender, plus address claims and
        requests when the node claims its address."""
        filters = list(self.codec.can_filters())
        if self.claimer is not None:
            for pgn in (PGN_ADDRESS_CLAIMED, PGN_REQUEST):
                filters.append({"can_id": pgn << 8, "can_mask": 0x03FF0000, "extended": True})
        return filters

    def poll(self, now_s: float) -> list[OutFrame]:
        """Frames due at bus time ``now_s``: the address claim first; then estimates at
        their rate, TIRE1/TIRE2 every ``tire_period_s`` per wheel and at once when a warning
        changes or a wheel turns valid or stale, all through the rate limit."""
        if self.next_poll_s - POLL_CLOCK_BACK_S <= now_s < self.next_poll_s:
            return []
        claim = self._pending
        if claim:
            self._pending = []
        if self.claimer is not None:
            if not self._claim_started:
                self._claim_started = True
                claim = claim + [OutFrame(now_s, a, d, "claim")
                                 for a, d in self.claimer.start(now_s)]
            self.claimer.poll(now_s)
        if claim:
            self.stats.claim_frames += len(claim)
        if not self.may_send:
            self.next_poll_s = -math.inf  # claiming: poll again at once
            return claim
        frames = self._due(now_s)
        self.next_poll_s = min(self._next_est, min(wh.next_tire for wh in self._wheels))
        if self.claimer is not None and not self.claimer.may_send:
            self.next_poll_s = -math.inf
        if frames:
            kept = [f for f in frames if self._bucket.take(now_s)]
            self.stats.rate_limited += len(frames) - len(kept)
            frames = kept
        return claim + frames if claim else frames

    @property
    def last_reports(self) -> tuple[float, list[WheelReport]]:
        """``(bus time, reports)`` of the last :meth:`poll` that built reports (the view the
        frames it returned were made from), so that a caller need not build them again."""
        return self._last_reports

    def _due(self, now_s: float) -> list[OutFrame]:
        frames: list[OutFrame] = []
        reports: list[WheelReport] = []
        period = self._est_period
        # due, or the bus clock went back (a restarted sender, an NTP step)
        send_est = now_s >= self._next_est or now_s < self._next_est - 2.0 * period
        if send_est:
            nxt = self._next_est + period  # keep the phase unless there was a gap
            self._next_est = nxt if now_s < nxt <= now_s + period else now_s + period
        for wh in self._wheels:
            if now_s < wh.next_tire - 2.0 * self.config.output.tire_period_s:
                wh.next_tire = now_s
            if not (send_est or now_s >= wh.next_tire):
                continue
            r, changed = self._report_one(wh, now_s, monitor=True)
            reports.append(r)
            if changed:
                if r.warning >= UNDER:
                    self.stats.warnings_raised += 1
                elif r.warning == NO_WARNING:
                    self.stats.warnings_cleared += 1
                if self.on_warning is not None:
                    self.on_warning(r)
            if send_est:
                frames.append(self._estimate_frame(now_s, wh, r))
            # TIRE1/TIRE2 on schedule, on a warning change, and when the wheel's estimate
            # becomes valid or stops being valid
            if changed or now_s >= wh.next_tire or r.valid != wh.published_valid:
                wh.published_valid = r.valid
                wh.next_tire = now_s + self.config.output.tire_period_s
                frames.extend(self._tire_frames(now_s, wh, r))
        if send_est:  # then every wheel was due: the view is complete
            self._last_reports = (now_s, reports)
        return frames

    def _estimate_frame(self, now: float, wh: _Wheel, r: WheelReport) -> OutFrame:
        e = r.estimate
        if r.valid:
            status = STATUS_OK
            vals = (e.pressure_pa, e.temperature_degc, e.radius_m, e.crr)
        else:
            status = STATUS_DIVERGED if r.reason.startswith("diverged") else \
                STATUS_NOT_AVAILABLE if r.reason == REASONS[1] else STATUS_STALE
            vals = (NAN, NAN, NAN, NAN)
        wh.counter += 1
        arb, data = self.codec.encode_estimate(wh.cfg.location, *vals, status, r.quality,
                                               wh.counter, **self._out_kw)
        self.stats.estimates_sent += 1
        return OutFrame(now, arb, data, "estimate")

    def _tire_frames(self, now: float, wh: _Wheel, r: WheelReport) -> list[OutFrame]:
        e = r.estimate
        p = e.pressure_pa if r.valid else NAN
        t = e.temperature_degc if r.valid else NAN
        # SPN 1698: 1 leak detected while a warning is on, 2 error while diverged
        if not r.valid:
            status = 2 if r.reason.startswith("diverged") else 3
        else:
            status = 1 if r.warning >= UNDER else 0
        arb, data = self.codec.encode_tire1(
            wh.cfg.location, p, t, tire_status=status, threshold=r.warning,
            extended_pressure_support=1 if self.config.output.send_tire2 else 0,
            **self._out_kw)
        out = [OutFrame(now, arb, data, "tire1")]
        if self.config.output.send_tire2:
            arb2, data2 = self.codec.encode_tire2(wh.cfg.location, p,
                                                  wh.monitor.reference_kpa * 1000.0,
                                                  **self._out_kw)
            out.append(OutFrame(now, arb2, data2, "tire2"))
        self.stats.tire_sent += len(out)
        return out
