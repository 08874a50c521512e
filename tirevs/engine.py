"""The per-frame path shared by the daemon and replay: frames in, estimate frames out.

:class:`Engine` has no threads and never reads a clock: every call gets the time on the bus
clock. The daemon's observer thread calls :meth:`Engine.on_frame` for each received frame
and :meth:`Engine.poll` to collect the frames due for sending; replay calls the same two
methods in log order with the log's time stamps. A live bus and a replayed log therefore
give the same estimates.

Per frame: the codec decodes it (bad frames are counted by reason, unknown identifiers
ignored); the values update the input state (wheel speed -> ``omega = speed /
brake_radius_m``, vehicle speed, wheel torque from EEC1's percent torque and ETC2's gear
ratio); each affected wheel's estimator gets a :class:`~tirevs.datatypes.Sample` with the
values the frame carried. An estimate is stale when one of its inputs is older than
``stale_multiple`` times its period; stale or invalid estimates go out as "not available".
A diverged estimator (non-finite or outside physical bounds) is reset and flagged.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

from tirevs.checkpoint import WheelCheckpoint, fingerprint
from tirevs.codec import PGN_ID_MASK, Codec, Eec1Frame, Etc2Frame, Rejected
from tirevs.config import ServiceConfig, WheelConfig
import numpy as np

from tirevs.datatypes import NAN, Estimate, Sample
from tirevs.j1939 import (PGN_ADDRESS_CLAIMED, PGN_REQUEST, AddressClaimer, TokenBucket)
from tirevs.observers import Estimator, InitialGuess, make_estimator
from tirevs.warning import NO_WARNING, NOT_AVAILABLE, UNDER, UnderInflationMonitor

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
#: at most one log line per input message and this much bus time when its sender changes
SENDER_LOG_PERIOD_S = 60.0
PGN_HRW, PGN_EBC2, PGN_CCVS1, PGN_VDS, PGN_EEC1, PGN_ETC2 = 65134, 65215, 65265, 65256, 61444, 61445
_PGN_OF = {"HRW": PGN_HRW, "EBC2": PGN_EBC2, "CCVS1": PGN_CCVS1, "VDS": PGN_VDS,
           "EEC1": PGN_EEC1, "ETC2": PGN_ETC2}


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


@dataclass
class EngineStats:
    """Counters of the per-frame path (for the health line and the replay summary)."""

    frames: int = 0
    decoded: int = 0
    ignored: int = 0
    rejected: Counter = field(default_factory=Counter)
    na_values: int = 0
    samples: int = 0
    estimates_sent: int = 0
    tire_sent: int = 0
    warnings_raised: int = 0
    warnings_cleared: int = 0
    resets: int = 0
    out_of_order: int = 0
    rate_limited: int = 0
    claim_frames: int = 0
    time_jumps: int = 0
    sender_changes: int = 0

    def as_dict(self) -> dict:
        return {"frames": self.frames, "decoded": self.decoded, "ignored": self.ignored,
                "rejected": sum(self.rejected.values()),
                "rejected_by_reason": dict(self.rejected), "na_values": self.na_values,
                "samples": self.samples, "estimates_sent": self.estimates_sent,
                "tire_sent": self.tire_sent, "warnings_raised": self.warnings_raised,
                "warnings_cleared": self.warnings_cleared, "resets": self.resets,
                "out_of_order": self.out_of_order, "rate_limited": self.rate_limited,
                "claim_frames": self.claim_frames, "time_jumps": self.time_jumps,
                "sender_changes": self.sender_changes}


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

    __slots__ = ("cfg", "est", "monitor", "omega", "t_omega", "started", "counter",
                 "diverged_at", "next_tire", "published_valid", "resume", "index")

    def __init__(self, cfg: WheelConfig, est: Estimator, monitor: UnderInflationMonitor):
        self.cfg = cfg
        self.est = est
        self.monitor = monitor
        self.omega = NAN
        self.t_omega = -math.inf
        self.started = False
        self.counter = 0
        self.diverged_at = -math.inf
        self.next_tire = -math.inf
        self.published_valid = False
        self.resume: WheelCheckpoint | None = None
        self.index = 0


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
        self.stats = EngineStats()
        self.on_warning = on_warning
        cycle = self.codec.input_cycle_time_s
        mult = config.service.stale_multiple
        self._stale_s = {pgn: mult * cycle.get(pgn, DEFAULT_PERIOD_S) for pgn in
                         (PGN_HRW, PGN_EBC2, PGN_CCVS1, PGN_VDS, PGN_EEC1, PGN_ETC2)}
        self._min_interval_s = {pgn: BURST_FRACTION * cycle.get(pgn, DEFAULT_PERIOD_S)
                                for pgn in self._stale_s}
        self._last_rx: dict[int, tuple[float, bytes]] = {}
        #: per input PGN, the identifier of the sender followed (see _admit), and the
        #: source addresses the config pins
        self._sender: dict[int, int] = {}
        self._pinned = {_PGN_OF[name]: sa for name, sa in config.input_sources.items()}
        self._sender_logged: dict[int, float] = {}
        #: a frame off the bus clock, held until another agrees: (its time, bus time then)
        self._outlier: tuple[float, float] | None = None
        ref_msg, ref_field = config.speed_reference.split(".")
        self._v_pgn = _PGN_OF[ref_msg]
        self._v_field = ref_field
        self._v = NAN
        self._t_v = -math.inf
        self._gear = config.torque.gear_ratio if config.torque.gear_ratio else NAN
        self._t_gear = math.inf if config.torque.gear_ratio else -math.inf
        self._torque_pct = NAN
        self._t_torque = -math.inf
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
        # every wheel's estimator state is a row of one array, stepped by one compiled call
        # per frame (the wheels share the truck, the estimator and its gains)
        first = self._wheels[0].est
        self._states = np.zeros((len(self._wheels), first.n_state))
        for i, wh in enumerate(self._wheels):
            wh.index = i
            wh.est.bind(self._states[i])
        self._many = first.kernel_many()
        self._prm, self._gains = first.kernel()[2:]
        self._m = np.full((3, len(self._wheels)), NAN)
        self._mv, self._mw, self._mu = self._m[0], self._m[1], self._m[2]
        self._active = np.zeros(len(self._wheels), dtype=np.bool_)
        self._waiting: list[_Wheel] = list(self._wheels)  # not started yet (or again)
        self._apply = self._make_apply()
        # routing: which wheels a wheel-speed message feeds, and from which field
        self._speed_routes: dict[int, list[tuple[_Wheel, str]]] = {}
        for wh in self._wheels:
            msg, fld = wh.cfg.speed_signal.split(".")
            self._speed_routes.setdefault(_PGN_OF[msg], []).append((wh, fld))
        self._input_keys = frozenset(pgn << 8 for pgn in self.codec.input_pgns)
        self._fast = self._fast_paths()
        self._next_est = -math.inf
        #: bus time from which :meth:`poll` may have frames to send: a poll in the second
        #: before it returns [] at once, and a caller may skip it
        self.next_poll_s = -math.inf
        self._last_reports: tuple[float, list[WheelReport]] = (-math.inf, [])
        self._est_period = 1.0 / config.output.estimate_rate_hz
        self._last_t = -math.inf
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

    # ------------------------------------------------------------------ inputs
    def on_frame(self, arbitration_id: int, data: bytes, t_s: float,
                 is_extended: bool = True, is_remote: bool = False, is_error: bool = False,
                 is_fd: bool = False) -> None:
        """Decode one received frame and update the estimators it concerns."""
        st = self.stats
        st.frames += 1
        key = arbitration_id & PGN_ID_MASK
        fast = self._fast.get(key)
        if fast is not None and is_extended and not (is_error or is_remote or is_fd
                                                     or len(data) < fast[0]):
            # the common inputs, decoded straight into the estimators' measurements
            if self._admit(arbitration_id, data, t_s, fast[1]):
                st.decoded += 1
                fast[2](int.from_bytes(data, "little"), t_s)
            return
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
            st.rejected[rec.reason.name] += 1
            return
        pgn = rec.pgn
        if not self._admit(arbitration_id, data, t_s, pgn):
            return
        st.decoded += 1
        if rec.na_mask or rec.error_mask:
            st.na_values += bin(rec.na_mask | rec.error_mask).count("1")
        if pgn == self._v_pgn:
            v = getattr(rec, self._v_field)
            if v == v:
                self._v = v
                self._t_v = t_s
                self._m.fill(NAN)
                self._mv.fill(v)
                self._apply(t_s)
        routes = self._speed_routes.get(pgn)
        if routes is not None:
            self._m.fill(NAN)
            mw = self._mw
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
                    self._mu.fill(u)
                    self._apply(t_s)
        elif type(rec) is Etc2Frame:
            if rec.gear_ratio == rec.gear_ratio and rec.gear_ratio > 0:
                self._gear = rec.gear_ratio
                self._t_gear = t_s

    def _admit(self, arbitration_id: int, data: bytes, t_s: float, pgn: int) -> bool:
        """Checks of a decoded input frame before it is used: False if it is dropped (and
        counted under ``stats.rejected``).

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
        st = self.stats
        if not t_s - t_s == 0.0:  # nan or infinite
            st.rejected["BAD_TIMESTAMP"] += 1
            return False
        sender = self._sender.get(pgn)
        if sender != arbitration_id and not self._follow(arbitration_id, t_s, pgn, sender):
            st.rejected["FOREIGN_SOURCE"] += 1
            return False
        last = self._last_t
        if t_s > last + GAP_RESEED_S and last > -math.inf or t_s < last - TIME_BACK_TOLERANCE_S:
            held = self._outlier
            if held is None or abs(t_s - held[0]) > JUMP_AGREE_S:
                self._outlier = (t_s, last)
                st.rejected["TIME_OUTLIER"] += 1
                return False
            self._time_jump(t_s)
            self._sender[pgn] = arbitration_id
        elif t_s < last:
            st.out_of_order += 1
        else:
            self._last_t = t_s
            if self._outlier is not None and t_s > self._outlier[1] + JUMP_FORGET_S:
                self._outlier = None
        prev = self._last_rx.get(arbitration_id)
        if prev is not None and 0.0 <= t_s - prev[0] < self._min_interval_s[pgn]:
            st.rejected["DUPLICATE" if t_s - prev[0] < 1e-3 and prev[1] == data
                        else "BURST"] += 1
            return False
        self._last_rx[arbitration_id] = (t_s, data)
        return True

    def _follow(self, arbitration_id: int, t_s: float, pgn: int, sender: int | None) -> bool:
        """Whether a frame of input ``pgn`` from another identifier than the sender followed
        may be used (and then its sender is followed from now on)."""
        sa = arbitration_id & 0xFF
        pinned = self._pinned.get(pgn)
        if pinned is not None and pinned != sa:
            return False
        if sender is not None:
            if sender & 0xFF != sa:
                prev = self._last_rx.get(sender)
                if prev is not None and prev[0] - TIME_BACK_TOLERANCE_S <= t_s \
                        < prev[0] + self._stale_s[pgn]:
                    return False  # the usual sender is live
                st = self.stats
                st.sender_changes += 1
                if t_s >= self._sender_logged.get(pgn, -math.inf) + SENDER_LOG_PERIOD_S \
                        or t_s < self._sender_logged[pgn]:
                    self._sender_logged[pgn] = t_s
                    log.info("PGN %d: following source address 0x%02X from %.3f s (0x%02X "
                             "silent; %d sender changes so far)", pgn, sa, t_s,
                             sender & 0xFF, st.sender_changes)
            # else: the same sender with another priority
        self._sender[pgn] = arbitration_id
        return True

    def _fast_paths(self) -> dict:
        """Decoders straight into the measurements for HRW, CCVS1, VDS, EEC1 and ETC2 (the
        layouts come from the codec, i.e. the DBC); EBC2's relative speeds take the
        codec's record path. Values are checked with the J1939 rules like the codec does."""
        from tirevs.codec import HrwFrame

        paths: dict = {}
        nan = NAN
        m, mv, mw, mu = self._m, self._mv, self._mw, self._mu
        apply = self._apply
        st = self.stats

        def reader(pgn: int, index: int):
            return self.codec.field_table(pgn)[1][index]

        routes = [(wh, reader(PGN_HRW, HrwFrame.VALUE_FIELDS.index(fld)))
                  for wh, fld in self._speed_routes.get(PGN_HRW, [])]
        if routes:
            def hrw(payload: int, t_s: float) -> None:
                m.fill(nan)
                fed = False
                for wh, (shift, mask, vmax, na_min, scale, offset) in routes:
                    raw = payload >> shift & mask
                    if raw <= vmax:
                        wh.omega = (raw * scale + offset) / wh.cfg.brake_radius_m
                        wh.t_omega = t_s
                        mw[wh.index] = wh.omega
                        fed = True
                    else:
                        st.na_values += 1
                if fed:
                    apply(t_s)
            paths[PGN_HRW << 8] = (self.codec.field_table(PGN_HRW)[0], PGN_HRW, hrw)
        v_fields = {(PGN_CCVS1, "vehicle_speed_mps"): 0, (PGN_VDS, "gnss_speed_mps"): 0}
        if (self._v_pgn, self._v_field) in v_fields:
            shift, mask, vmax, _, scale, offset = reader(self._v_pgn, 0)

            def speed(payload: int, t_s: float) -> None:
                raw = payload >> shift & mask
                if raw > vmax:
                    st.na_values += 1
                    return
                v = raw * scale + offset
                self._v = v
                self._t_v = t_s
                m.fill(nan)
                mv.fill(v)
                apply(t_s)
            paths[self._v_pgn << 8] = (self.codec.field_table(self._v_pgn)[0], self._v_pgn,
                                       speed)
        length, eec1 = self.codec.field_table(PGN_EEC1)
        pct_f = eec1[0]
        frac_f = eec1[2] if len(eec1) > 2 else None

        def torque(payload: int, t_s: float) -> None:
            shift, mask, vmax, _, scale, offset = pct_f
            raw = payload >> shift & mask
            if raw > vmax:
                st.na_values += 1
                return
            pct = raw * scale + offset
            if frac_f is not None:
                fs, fm, fv, _, fsc, foff = frac_f
                fraw = payload >> fs & fm
                if fraw <= fv:
                    pct += fraw * fsc + foff
            self._torque_pct = pct
            self._t_torque = t_s
            u = self._torque_pct * self._k_torque * self._gear
            if u == u:
                m.fill(nan)
                mu.fill(u)
                apply(t_s)
        paths[PGN_EEC1 << 8] = (length, PGN_EEC1, torque)
        length, etc2 = self.codec.field_table(PGN_ETC2)
        g_shift, g_mask, g_vmax, _, g_scale, g_off = etc2[0]

        def gear(payload: int, t_s: float) -> None:
            raw = payload >> g_shift & g_mask
            if raw > g_vmax:
                st.na_values += 1
                return
            ratio = raw * g_scale + g_off
            if ratio > 0:
                self._gear = ratio
                self._t_gear = t_s
        paths[PGN_ETC2 << 8] = (length, PGN_ETC2, gear)
        # a PGN routed otherwise as well (EBC2 carrying the speed reference and wheel
        # speeds, say) keeps the record path
        if PGN_EBC2 in (self._v_pgn,) or PGN_EBC2 in self._speed_routes:
            paths.pop(PGN_EBC2 << 8, None)
        return paths

    def _time_jump(self, t_s: float) -> None:
        """The bus clock stepped back, or the inputs resume after a long gap: restart every
        estimator at the next complete inputs, from its current slow states."""
        self.stats.time_jumps += 1
        log.warning("bus time jumped from %.3f s to %.3f s: estimators restart from their "
                    "current temperature and pressure", self._last_t, t_s)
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
        self._last_rx.clear()
        self._sender.clear()
        self._outlier = None
        if math.isfinite(self._t_gear):
            self._t_gear = -math.inf
        self._last_t = t_s

    def _wheel_torque(self) -> float:
        return self._torque_pct * self._k_torque * self._gear

    def _make_apply(self):
        """The function that applies the measurements in ``self._m`` (rows v, omega, u; nan
        = not in this frame) to every running wheel in one compiled call, and starts the
        wheels that wait for their first complete inputs. A closure: it runs for every
        input frame."""
        many, states, prm, gains = self._many, self._states, self._prm, self._gains
        m, act, waiting, st = self._m, self._active, self._waiting, self.stats

        def apply(t_s: float) -> None:
            if waiting:
                started = [wh for wh in waiting if self._start(wh, t_s)]
                for wh in started:
                    waiting.remove(wh)
                    act[wh.index] = False  # it has had this frame's measurements
                n, bad = many(states, prm, gains, t_s, m, act)
                for wh in started:
                    act[wh.index] = True
            else:
                n, bad = many(states, prm, gains, t_s, m, act)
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
                log.warning("wheel %s: estimator diverged at t=%.3f s (P=%g bar, T=%g degC); "
                            "reset", wh.cfg.name, t_s, x[3], x[2])

    def _stop_wheel(self, wh: _Wheel) -> None:
        """The wheel waits for its next complete inputs to start again."""
        wh.started = False
        self._active[wh.index] = False
        if wh not in self._waiting:
            self._waiting.append(wh)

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
        speed_pgn = _PGN_OF[wh.cfg.speed_signal.split(".")[0]]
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
