"""The engine's outputs: when estimates and TIRE1/TIRE2 are due, their encoding, the rate
limit (a token bucket) and the address claim that must hold before anything is sent."""

from __future__ import annotations

import math
from typing import Callable

from tirevs.config import ServiceConfig
from tirevs.datatypes import NAN, Estimate, new_estimate
from tirevs.engine.admission import POLL_CLOCK_BACK_S
from tirevs.engine.report import (
    ALL_OK,
    OutFrame,
    Quantities,
    Reason,
    WheelReport,
    new_frame,
    new_report,
    quality_from_sd,
)
from tirevs.engine.stats import EngineStats
from tirevs.engine.warning import NO_WARNING, NOT_AVAILABLE, UNDER
from tirevs.engine.wheels import Wheel, WheelSet
from tirevs.j1939.address import AddressClaimer, TokenBucket
from tirevs.j1939.codec import Codec
from tirevs.j1939.ids import PGN_ADDRESS_CLAIMED, PGN_REQUEST

#: answers (TPRI) kept while the address is not ours
ANSWERS_KEPT = 64
#: the TIREVS_EST status of an estimate not valid for each reason (:attr:`Reason.status`)
_STATUS_OF = {reason: int(reason.status) for reason in Reason}
#: no standard deviations (the checks of a wheel not valid only keep the twin's time)
_NO_SD = (NAN, NAN, NAN, NAN)
#: the reasons the per-report path compares with (a module's name, not the enum's lookup)
_OK = Reason.OK
_OUT_OF_BOUNDS = Reason.OUT_OF_BOUNDS
_WAITING = Reason.WAITING
#: the Quantities of a wheel not valid, by its reason
_ALL_OF = {reason: Quantities.all(reason) for reason in Reason}


def _published(e: Estimate, q: Quantities) -> Estimate:
    """``e`` with nan in place of every quantity not available."""
    ok = _OK
    return new_estimate(e.t_s, e.v_mps, e.omega_radps,
                        e.temperature_degc if q.temperature is ok else NAN,
                        e.pressure_pa if q.pressure is ok else NAN,
                        e.radius_m if q.radius is ok else NAN,
                        e.crr if q.crr is ok else NAN, e.valid)


def _frame_budget(config: ServiceConfig) -> TokenBucket:
    """The rate limit of the sent frames: ``max_frames_per_s`` or twice the schedule's."""
    out = config.output
    n = len(config.wheels)
    per_s = n * (out.estimate_rate_hz + (2 if out.send_tire2 else 1) / out.tire_period_s)
    rate = out.max_frames_per_s or 2.0 * per_s + 2.0 * n
    return TokenBucket(rate, burst=max(4.0 * n, rate * 0.5))


class Publisher:
    """Schedules, builds and rate-limits the frames of the wheels' reports.

    Parameters
    ----------
    config : ServiceConfig
        The ``output`` section (rates, addresses, claim, rate limit).
    codec : Codec
        Encodes TIREVS_EST, TIRE1 and TIRE2.
    wheels : WheelSet
        The wheels reported.
    stats : EngineStats
        Counts the frames sent, rate-limited and the warning changes.
    on_warning : callable, optional
        Called with the report when a wheel's warning level changes.
    """

    def __init__(self, config: ServiceConfig, codec: Codec, wheels: WheelSet,
                 stats: EngineStats,
                 on_warning: Callable[[WheelReport], None] | None = None) -> None:
        self.codec = codec
        self.wheels = wheels
        self.stats = stats
        self.on_warning = on_warning
        out = config.output
        self._out_kw = {"source_address": out.source_address, "priority": out.priority}
        self._sa, self._priority = out.source_address, out.priority
        self.claimer = AddressClaimer(out.name, out.source_address) if out.address_claim \
            else None
        self._claim_started = False
        self.pending: list[OutFrame] = []  # claim answers, sent at the next poll
        self.answers: list[OutFrame] = []  # TPRI answers: at the next poll, rate-limited
        self._next_est = -math.inf
        #: bus time from which :meth:`poll` may have frames to send
        self.next_poll_s = -math.inf
        self.last_reports: tuple[float, list[WheelReport]] = (-math.inf, [])
        self.reconfigure(config)

    def reconfigure(self, config: ServiceConfig) -> None:
        """Take the output rates and the rate limit of ``config``."""
        self.config = config
        self._est_period = 1.0 / config.output.estimate_rate_hz
        self.bucket = _frame_budget(config)

    @property
    def may_send(self) -> bool:
        """False while the address is not (or no longer) ours."""
        return self.claimer is None or self.claimer.may_send

    def claim_filters(self) -> list[dict]:
        """Receive filters for address claims and requests when the node claims."""
        if self.claimer is None:
            return []
        return [{"can_id": pgn << 8, "can_mask": 0x03FF0000, "extended": True}
                for pgn in (PGN_ADDRESS_CLAIMED, PGN_REQUEST)]

    def on_claim_frame(self, arbitration_id: int, data: bytes, t_s: float) -> None:
        """An address claim or request heard: queue the answers for the next poll."""
        if self.claimer is None:
            return
        for arb, payload in self.claimer.on_frame(arbitration_id, bytes(data), t_s):
            self.pending.append(OutFrame(t_s, arb, payload, "claim"))
            self.next_poll_s = -math.inf

    def send_soon(self, frames: list[OutFrame]) -> None:
        """Frames to send at the next poll (answers), once the address is ours; the newest
        ``ANSWERS_KEPT`` wait while it is not."""
        self.answers.extend(frames)
        del self.answers[:-ANSWERS_KEPT]
        self.next_poll_s = -math.inf

    def poll(self, now_s: float) -> list[OutFrame]:
        """Frames due at bus time ``now_s`` (see ``Engine.poll``)."""
        if self.next_poll_s - POLL_CLOCK_BACK_S <= now_s < self.next_poll_s:
            return []
        claim = self.pending
        if claim:
            self.pending = []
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
        if self.answers:
            frames[:0] = self.answers
            self.answers = []
        nxt = self._next_est
        for wh in self.wheels.wheels:
            if wh.next_tire < nxt:  # (min(nxt, wh.next_tire), without the call)
                nxt = wh.next_tire
        self.next_poll_s = nxt
        if self.claimer is not None and not self.claimer.may_send:
            self.next_poll_s = -math.inf
        if frames:
            kept = [f for f in frames if self.bucket.take(now_s)]
            self.stats.rate_limited += len(frames) - len(kept)
            frames = kept
        return claim + frames if claim else frames

    def report(self, wh: Wheel, now_s: float, monitor: bool = False
               ) -> tuple[WheelReport, bool]:
        """One wheel's view; with ``monitor`` the warning monitor takes the estimate first
        (and the plausibility checks advance: the publishing path). Returns the report and
        whether the warning level changed."""
        reason = self.wheels.reason(wh, now_s)
        e = raw = wh.est.estimate()
        valid = (reason is _OK or reason.held) and e.valid
        changed = False
        if valid:
            q, sd_p_kpa = wh.checks.check_estimator(now_s, e, wh.est, monitor)
            quality = quality_from_sd(sd_p_kpa / 100.0)
            pressure_ok = q.pressure is _OK
            if monitor and pressure_ok:
                # the gas-law reference takes the estimator's temperature unless it left
                # the physical bounds (an uncertain one costs 1 % per 3 K at most)
                temp = e.temperature_degc if q.temperature is not _OUT_OF_BOUNDS else NAN
                changed = wh.monitor.update(
                    now_s, e.pressure_pa / 1000.0 - self.wheels.warning_offset_kpa[wh.index],
                    temp)
            if q is not ALL_OK:
                e = _published(e, q)
        else:
            if monitor and e.valid and wh.started:
                wh.checks.check(now_s, e, _NO_SD, update=True)  # the twin keeps time
            q = _ALL_OF[reason if reason is not _OK else _WAITING]
            quality = 7
            pressure_ok = False
        level = wh.monitor.level if pressure_ok else NOT_AVAILABLE
        cfg = wh.cfg
        return new_report(now_s, cfg.name, cfg.location, e, valid, reason, level,
                          wh.monitor.loss_fraction, quality, q,
                          None if e is raw else raw), changed

    def _due(self, now_s: float) -> list[OutFrame]:
        frames: list[OutFrame] = []
        reports: list[WheelReport] = []
        period = self._est_period
        tire_period = self.config.output.tire_period_s
        # due, or the bus clock went back (a restarted sender, an NTP step)
        send_est = now_s >= self._next_est or now_s < self._next_est - 2.0 * period
        if send_est:
            nxt = self._next_est + period  # keep the phase unless there was a gap
            self._next_est = nxt if now_s < nxt <= now_s + period else now_s + period
        for wh in self.wheels.wheels:
            if now_s < wh.next_tire - 2.0 * tire_period:
                wh.next_tire = now_s
            if not (send_est or now_s >= wh.next_tire):
                continue
            r, changed = self.report(wh, now_s, monitor=True)
            reports.append(r)
            if changed:
                self._warning_changed(r)
            if send_est:
                frames.append(self._estimate_frame(now_s, wh, r))
            # TIRE1/TIRE2 on schedule, on a warning change, and when the wheel's estimate
            # becomes valid or stops being valid
            if changed or now_s >= wh.next_tire or r.valid != wh.published_valid:
                wh.published_valid = r.valid
                wh.next_tire = now_s + tire_period
                frames.extend(self._tire_frames(now_s, wh, r))
        if send_est:  # then every wheel was due: the view is complete
            self.last_reports = (now_s, reports)
        return frames

    def _warning_changed(self, r: WheelReport) -> None:
        if r.warning >= UNDER:
            self.stats.warnings_raised += 1
        elif r.warning == NO_WARNING:
            self.stats.warnings_cleared += 1
        if self.on_warning is not None:
            self.on_warning(r)

    def _estimate_frame(self, now: float, wh: Wheel, r: WheelReport) -> OutFrame:
        wh.counter += 1
        if r.valid:  # a quantity not available is nan in a valid report
            e = r.estimate
            p = r.quantities.pressure
            # int(r.status), without its lookups
            arb, data = self.codec.encode_estimate(
                wh.cfg.location, e.pressure_pa, e.temperature_degc, e.radius_m, e.crr,
                0 if p is _OK else _STATUS_OF[p], r.quality, wh.counter,
                source_address=self._sa, priority=self._priority)
        else:
            arb, data = self.codec.encode_estimate(
                wh.cfg.location, NAN, NAN, NAN, NAN, _STATUS_OF[r.reason], r.quality,
                wh.counter, source_address=self._sa, priority=self._priority)
        self.stats.estimates_sent += 1
        return new_frame(now, arb, data, "estimate")

    def _tire_frames(self, now: float, wh: Wheel, r: WheelReport) -> list[OutFrame]:
        e = r.estimate
        p = e.pressure_pa if r.valid else NAN
        t = e.temperature_degc if r.valid else NAN
        send_tire2 = self.config.output.send_tire2
        # SPN 1698: 1 leak detected while a warning is on, 2 error while diverged
        if not r.valid:
            status = 2 if r.reason is Reason.DIVERGED else 3
        elif r.quantities.pressure is not Reason.OK:
            status = 2 if r.status == 2 else 3
        else:
            status = 1 if r.warning >= UNDER else 0
        arb, data = self.codec.encode_tire1(
            wh.cfg.location, p, t, tire_status=status, threshold=r.warning,
            extended_pressure_support=1 if send_tire2 else 0, **self._out_kw)
        out = [OutFrame(now, arb, data, "tire1")]
        if send_tire2:
            arb2, data2 = self.codec.encode_tire2(wh.cfg.location, p,
                                                  wh.monitor.reference_kpa * 1000.0,
                                                  **self._out_kw)
            out.append(OutFrame(now, arb2, data2, "tire2"))
        self.stats.tire_sent += len(out)
        return out
