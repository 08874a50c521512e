"""The per-frame path shared by the daemon and replay: frames in, estimate frames out.

:class:`Engine` has no threads and never reads a clock: every call gets the time on the bus
clock. The daemon calls :meth:`Engine.on_frame` for each received frame and
:meth:`Engine.poll` to collect the frames due; replay calls the same methods (and
:meth:`Engine.ingest` for runs of frames) in log order, so a live bus and a replayed log
give the same estimates. The engine composes the admission of the inputs
(:mod:`~tirevs.engine.admission`), the wheels' lifecycle (:mod:`~tirevs.engine.wheels`) and
the publisher (:mod:`~tirevs.engine.publisher`); docs/architecture.md has the design.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Mapping

import numpy as np

from tirevs.config import ServiceConfig
from tirevs.datatypes import NAN
from tirevs.engine import kernel
from tirevs.engine.admission import GAP_RESEED_S, POLL_CLOCK_BACK_S, Admission
from tirevs.engine.calibration import Calibration
from tirevs.engine.checkpoint import WheelCheckpoint, capture, fingerprint, seed
from tirevs.engine.gating import gate_summary
from tirevs.engine.kernel import Role, Stop
from tirevs.engine.publisher import Publisher
from tirevs.engine.reftorque import ReferenceTorque
from tirevs.engine.report import OutFrame, Reason, Status, WheelReport, quality_from_sd
from tirevs.engine.resets import TPRS_PF, Origin, Refusal, ResetRequests
from tirevs.engine.stats import EngineStats
from tirevs.engine.wheels import EVENT_LOG_PERIOD_S, WheelSet
from tirevs.j1939.codec import Codec, InputFrame, Rejected
from tirevs.j1939.context import ContextTables
from tirevs.j1939.ids import INPUT_PGNS, PGN_ID_MASK
from tirevs.ratelimit import RateLimitedLog

__all__ = ["EVENT_LOG_PERIOD_S", "GAP_RESEED_S", "POLL_CLOCK_BACK_S", "Engine", "EngineStats",
           "OutFrame", "Reason", "Status", "WheelReport", "quality_from_sd"]

log = logging.getLogger(__name__)

#: the kernel's stops the caller of :meth:`Engine.ingest` handles (plain ints: the check is
#: on the per-frame path)
_TO_CALLER = frozenset(int(s) for s in (Stop.DONE, Stop.POLL, Stop.IDLE))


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
        self.inputs = Admission(config, self.codec,
                                [(w.speed_signal, w.brake_radius_m) for w in config.wheels],
                                [w.source_address for w in config.wheels],
                                ContextTables.from_files(config.context_paths()))
        self.stats = EngineStats(self.inputs.state.counts[0])
        #: the reference torque the wheel torque is scaled by (EC1 over BAM, or the config)
        self.reference = ReferenceTorque(config, self.inputs)
        # the compiled path's sender-change counter, read after every frame: a view bound
        # once (a field of the record row costs four times as much to read)
        self._sender_changes = self.inputs.state.counts["sender_changes"]
        #: :attr:`bus_time_s` as a one-element view, for a caller that reads it per poll
        self.bus_clock: np.ndarray = self.inputs.state.clock["last_t"]
        self.wheels = WheelSet(config, self.inputs, self.stats)
        #: learning and tracking of the wheels' speed-reference scales, reset requests
        self.calibration = Calibration(config, self.inputs, self.wheels)
        abs_ref = config.calibration.absolute_reference
        self._abs_pgn = INPUT_PGNS[abs_ref.split(".")[0]] if abs_ref else -1
        self._abs_field = abs_ref.split(".")[-1]
        self.publisher = Publisher(config, self.codec, self.wheels, self.stats, on_warning)
        self._input_keys = frozenset(pgn << 8 for pgn in self.codec.input_pgns)
        #: the context-only PGNs' keys (EEC3, EBC1, ETC1, ERC1: no record, the kernel's slots)
        self._context_keys = frozenset(pgn << 8 for pgn in self.inputs.gate_slot_of)
        #: calibration resets from the bus (TPRS, answered with TPRI) and the command line
        self.resets = ResetRequests(
            self.codec, config.output.source_address, self.calibration, self.wheels,
            self.publisher, {"source_address": config.output.source_address,
                             "priority": config.output.priority})
        # the wheel speeds the codec's records carry (EBC2's relative speeds), by slot
        self._record_routes: dict[int, list[tuple]] = {}
        for wh in self.wheels.wheels:
            msg, fld = wh.cfg.speed_signal.split(".")
            k = self.inputs.slot_of_wheel(INPUT_PGNS[msg], wh.cfg.source_address)
            if self.inputs.state.slots[k]["role"] == Role.PYTHON:
                self._record_routes.setdefault(k, []).append((wh, fld))
        self._log_jump = RateLimitedLog(log, logging.WARNING, EVENT_LOG_PERIOD_S)
        # the compiled loop's first arguments (*bank, *state): the arrays never change
        self._kernel_args = (*self.wheels.bank, *self.inputs.state)
        # one frame for the daemon's calls
        self._one = kernel.Frames(np.zeros(1), np.zeros(1, dtype=np.uint32),
                                  np.zeros(1, dtype=np.uint8), np.zeros(1, dtype=np.uint64))
        self._one_call = (*self._kernel_args, *self._one, 0, math.inf, math.inf)
        self._load_compiled()
        # the one-frame call and the last run's (_run_entry), their argument types resolved
        self._ingest_one = kernel.compiled_entry(kernel.ingest, self._one_call)
        self._run: tuple | None = None

    def reconfigure(self, config: ServiceConfig) -> None:
        """Take the reloadable parts of ``config`` (the daemon's ``RELOADABLE``): the output
        rates and rate limit, the TIRE period, the warning thresholds. The next
        :meth:`poll` sees the new rates."""
        self.config = config
        self.wheels.config = config
        self.publisher.reconfigure(config)
        for wh in self.wheels.wheels:
            wh.monitor.config = config.warning
        self.next_poll_s = -math.inf

    def _load_compiled(self) -> None:
        """Load (or compile) the compiled path's functions now, on copies of the state, so
        that the first frame does not wait for them (seconds on a slow gateway)."""
        state = kernel.KernelState(*(a.copy() for a in self.inputs.state))
        bank = self.wheels.bank
        bank = kernel.Bank(bank.kinds, bank.states.copy(), bank.params, bank.gains,
                           bank.meas.copy(), np.zeros_like(bank.active))
        kernel.admit(*state, 0, 0x18FEF100, 0.0, np.uint64(0), 8)
        kernel.step_rows(*bank, 0.0)
        kernel.route(*state, bank.meas, 0, 0.0, np.uint64(0))
        kernel.count_na(*state, 0, np.uint64(0))
        empty = kernel.Frames(*(a[:0] for a in self._one))
        kernel.ingest(*bank, *state, *empty, 0, math.inf, math.inf)

    # ------------------------------------------------------------------ inputs
    def on_frame(self, arbitration_id: int, data: bytes, t_s: float,
                 is_extended: bool = True, is_remote: bool = False, is_error: bool = False,
                 is_fd: bool = False) -> None:
        """Decode one received frame and update the estimators it concerns."""
        if is_extended and not (is_error or is_remote or is_fd) and len(data) <= 8:
            one = self._one
            one.t[0] = t_s
            one.arbitration_id[0] = arbitration_id
            one.length[0] = len(data)
            one.payload[0] = int.from_bytes(data, "little")
            k, why = self._ingest_one(*self._one_call)
            # the sender-change check and, for a frame the kernel leaves to Python, _after_kernel's
            # work inline, from the values at hand: this runs for every frame
            unchanged = self._sender_changes[0] == self.inputs.sender_changes_logged
            if why in _TO_CALLER:
                if not unchanged:
                    self._after_kernel(*one, k, why, False)
            elif why == kernel.PYTHON and unchanged:
                self._python_frame(int(arbitration_id), bytes(data), float(t_s), True, False,
                                   False, False)
            else:
                self._after_kernel(*one, k, why, False)
        else:
            self._python_frame(arbitration_id, data, t_s, is_extended, is_remote, is_error,
                               is_fd)

    def ingest(self, t: np.ndarray, arb: np.ndarray, length: np.ndarray,
               payload: np.ndarray, k: int = 0, *, polls: bool = False,
               idle_s: float = math.inf) -> tuple[int, int]:
        """Process ordinary 29-bit data frames ``k, k+1, ...`` (arrays of time stamps,
        identifiers, data lengths and little-endian payloads, as ``on_frame`` would one by
        one) until all are done or, with ``polls``, the caller has to poll.

        Returns ``(k, why)``, ``why`` a :class:`Stop` code: ``Stop.DONE`` (``k`` = the
        number of frames), ``Stop.POLL`` (with ``polls``: after frame ``k - 1``
        :meth:`poll` has frames due, see ``next_poll_s``) or ``Stop.IDLE`` (frame ``k``
        comes more than ``idle_s`` after :attr:`bus_time_s`; it is not processed yet, and
        the next call starting at ``k`` processes it)."""
        clock = self.inputs.clock
        n = t.shape[0]
        check_idle = False
        self._run = run = _run_entry(self._run, self._kernel_args, t, arb, length, payload)
        ingest = run[0]
        while k < n:
            if check_idle and t[k] > clock["last_t"] + idle_s:
                return k, Stop.IDLE
            k, why = ingest(*self._kernel_args, t, arb, length, payload, k,
                            self.publisher.next_poll_s if polls else math.inf, idle_s)
            if why in _TO_CALLER and self._sender_changes[0] == self.inputs.sender_changes_logged:
                return k, why  # (_after_kernel's first steps: once per poll in a replay)
            k, why = self._after_kernel(t, arb, length, payload, k, why, polls)
            if why is not None:
                return k, why
            check_idle = True
        return k, Stop.DONE

    def _after_kernel(self, t: np.ndarray, arb: np.ndarray, length: np.ndarray,
                      payload: np.ndarray, k: int, why: int, polls: bool
                      ) -> tuple[int, int | None]:
        """Where the compiled loop stopped at frame ``k`` for ``why``: what is Python's.
        Returns ``(k, why)`` for :meth:`ingest` to return, or ``(k, None)`` to go on."""
        if self._sender_changes[0] != self.inputs.sender_changes_logged:
            self.inputs.log_sender_change(float(t[k - 1]))
        if why in _TO_CALLER:
            return k, why
        if why == Stop.DIVERGED:
            tk = float(t[k - 1])
            self.wheels.diverged(tk)
        else:  # frame k is the engine's Python's (a clock step, a wheel to start, EBC2)
            tk = float(t[k])
            if why == Stop.TIME_JUMP:
                self._time_jump(tk)
            ln = int(length[k])
            self._python_frame(int(arb[k]), int(payload[k]).to_bytes(ln, "little"), tk,
                               True, False, False, False)
            k += 1
        nxt = self.publisher.next_poll_s
        if polls and not nxt - POLL_CLOCK_BACK_S <= tk < nxt:
            return k, Stop.POLL  # as after any frame
        return k, None

    def _python_frame(self, arbitration_id: int, data: bytes, t_s: float, is_extended: bool,
                      is_remote: bool, is_error: bool, is_fd: bool) -> None:
        """The frames the compiled loop leaves to Python: not ordinary data frames, address
        claims and requests, BAM transport (EC1), EBC2's relative speeds, and inputs while a
        wheel waits to start. Decoded by the codec, admitted and routed by the compiled functions.
        A context-only frame (EEC3, EBC1, ETC1, ERC1) has no record: the kernel's slot, as in
        the compiled loop (dropped here before: the friction was missing from the torque,
        8-10 % of the engine's, and the gates were blind until every wheel had started)."""
        st = self.stats
        st.count("frames")
        key = arbitration_id & PGN_ID_MASK
        context = key in self._context_keys and is_extended and not (is_remote or is_error
                                                                      or is_fd)
        if key not in self._input_keys and not is_error and not context:
            pf = arbitration_id >> 16 & 0xFF
            if (pf == 0xEE or pf == 0xEA) and not is_remote:
                self.publisher.on_claim_frame(arbitration_id, data, t_s)
            elif pf == TPRS_PF and is_extended and not (is_remote or is_fd) \
                    and self.resets.on_frame(arbitration_id, data, t_s):
                return
            elif (pf == 0xEC or pf == 0xEB) and is_extended and not (is_remote or is_fd):
                self.reference.on_frame(arbitration_id, data, t_s)  # EC1 over BAM
            st.ignored += 1
            return
        rec = None if context else self.codec.decode(
            arbitration_id, data, t_s, is_extended, is_remote=is_remote, is_error=is_error,
            is_fd=is_fd)
        inputs = self.inputs
        slot = kernel.find_slot(inputs.state.slots, arbitration_id)
        if rec is None and not (context and len(data) >= inputs.state.slots[slot]["min_length"]):
            st.ignored += 1  # no record, or a context frame too short for its slot
            return
        if isinstance(rec, Rejected):
            st.reject(rec.reason.name)
            return
        payload = np.uint64(int.from_bytes(data[:8], "little"))
        if not inputs.admit(arbitration_id, payload, min(len(data), 8), t_s, slot,
                            self._time_jump):
            return
        st.count("na_values", kernel.count_na(*inputs.state, slot, payload))
        if inputs.state.slots[slot]["role"] == Role.PYTHON:
            self._route_record(rec, t_s, slot)
        elif kernel.route(*inputs.state, self.wheels.bank.meas, slot, t_s, payload):
            self.wheels.apply(t_s)

    def _route_record(self, rec: InputFrame, t_s: float, slot: int) -> None:
        """Route the values of a record the kernel cannot decode (EBC2's relative speeds:
        the speed reference and the wheel speeds) that came in ``slot``."""
        meas = self.wheels.bank.meas
        if rec.pgn == self.inputs.v_pgn and self.inputs.state.slots[slot]["sa"] < 0:
            v = getattr(rec, self.inputs.v_field)
            if v == v:
                self.inputs.clock["v"] = v
                self.inputs.clock["t_v"] = t_s
                meas.fill(NAN)
                meas[0] = v * self.inputs.state.wheels["v_scale"]
                self.wheels.apply(t_s)
        if rec.pgn == self._abs_pgn:
            self.calibration.on_absolute(t_s, getattr(rec, self._abs_field))
        routes = self._record_routes.get(slot)
        if routes is not None:
            meas.fill(NAN)
            fed = False
            for wh, fld in routes:
                speed = getattr(rec, fld)
                if speed == speed:
                    wh.route["omega"] = speed / wh.cfg.brake_radius_m
                    wh.route["t_omega"] = t_s
                    meas[1, wh.index] = wh.route["omega"]
                    fed = True
            if fed:
                self.wheels.apply(t_s)

    def _time_jump(self, t_s: float) -> None:
        """The bus clock stepped, or the inputs resume after a long gap: restart every
        estimator at the next complete inputs, from its current slow states."""
        self.stats.time_jumps += 1
        self._log_jump(t_s, "bus time jumped from %.3f s to %.3f s: estimators restart from "
                       "their current temperature and pressure", self.bus_time_s, t_s)
        resume = {ck.location: ck for ck in self.checkpoint()}
        for wh in self.wheels.wheels:
            ck = resume.get(wh.cfg.location)
            if ck is not None:
                wh.resume = ck
            self.wheels.stop(wh)
        self.inputs.forget_inputs(t_s)

    # ------------------------------------------------------------------ the input side
    @property
    def bus_time_s(self) -> float:
        """The newest input time stamp used (-inf before the first): the engine's clock."""
        return self.inputs.bus_time_s

    def presence(self) -> dict[int, tuple[int, float, float, float, float, float]]:
        """Per input PGN: ``(frames, first, last, longest gap, where it began, time
        stale)`` (see :meth:`Admission.presence`)."""
        return self.inputs.presence()

    def gate_summary(self) -> dict[str, dict[str, float]]:
        """Per gate: its checks, valid values, holds, and whether it is blind
        (:func:`tirevs.engine.gating.gate_summary`); empty with gating off."""
        if not self.config.gating.enabled:
            return {}
        return gate_summary(self.inputs.state.checks)

    def stale_time_s(self, pgn: int) -> float:
        """The stale time of input ``pgn`` [s]."""
        return self.inputs.stale_s[pgn]

    def can_filters(self) -> list[dict]:
        """Kernel receive filters: the input PGNs from any sender, the context-only PGNs the
        engine has slots for (EEC3, EBC1, ETC1, ERC1), address claims and requests when the
        node claims its address, TPRS to our address or to global, the BAM frames (EC1) when
        a ``dbc.context`` file defines EC1."""
        return list(self.codec.can_filters()) + [
            {"can_id": pgn << 8, "can_mask": PGN_ID_MASK, "extended": True}
            for pgn in self.inputs.gate_slot_of] + self.publisher.claim_filters() \
            + self.resets.filters() + self.reference.filters()

    # ------------------------------------------------------------------ checkpoints
    @property
    def fingerprint(self) -> str:
        """What a checkpoint of this engine is valid for: estimator, gains, truck, wheels."""
        return _fingerprint(self.config, self.params)

    def checkpoint(self) -> list[WheelCheckpoint]:
        """The slow states of the wheels whose estimator is running and sane."""
        return capture(self.wheels.wheels, self.calibration.checkpoint_fields)

    def resume(self, wheels: list[WheelCheckpoint]) -> int:
        """Seed the next start of each wheel from a checkpoint, and its calibration; returns
        how many matched."""
        self.calibration.restore(wheels)
        return seed(self.wheels.wheels, wheels)

    # ------------------------------------------------------------------ outputs
    @property
    def claimer(self):
        """The address claimer (None without ``address_claim``)."""
        return self.publisher.claimer

    @property
    def may_send(self) -> bool:
        """False while the address is not (or no longer) ours."""
        return self.publisher.may_send

    @property
    def next_poll_s(self) -> float:
        """Bus time from which :meth:`poll` may have frames to send: a poll in the second
        before it returns [] at once, and a caller may skip it."""
        return self.publisher.next_poll_s

    @next_poll_s.setter
    def next_poll_s(self, value: float) -> None:
        self.publisher.next_poll_s = value

    @property
    def last_reports(self) -> tuple[float, list[WheelReport]]:
        """``(bus time, reports)`` of the last :meth:`poll` that built reports (the view the
        frames it returned were made from), so that a caller need not build them again."""
        return self.publisher.last_reports

    def report(self, now_s: float) -> list[WheelReport]:
        """The current published view of every wheel at bus time ``now_s``."""
        return [self.publisher.report(wh, now_s)[0] for wh in self.wheels.wheels]

    def request_reset(self, t_s: float, origin: Origin, source_address: int | None = None,
                      force: bool = False, reference_kpa: Mapping[int, float] | None = None
                      ) -> Refusal | None:
        """A calibration reset at bus time ``t_s`` (``Calibration.request_reset``); when
        accepted, every wheel's TPRI announces its reference at the next poll."""
        return self.resets.request(t_s, origin, source_address, force, reference_kpa)

    def poll(self, now_s: float) -> list[OutFrame]:
        """Frames due at bus time ``now_s``: the address claim first; then estimates at
        their rate, TIRE1/TIRE2 every ``tire_period_s`` per wheel and at once when a warning
        changes or a wheel turns valid or stale, all through the rate limit; the TPRI
        answers of the TPRS requests whose gathering time is over."""
        if self.calibration.enabled:
            self.calibration.update(now_s)
        pub = self.publisher
        nxt = pub.next_poll_s
        resets = self.resets
        if nxt - POLL_CLOCK_BACK_S <= now_s < nxt and not resets.batches:
            return []  # nothing due (the daemon polls per frame)
        if resets.batches:
            resets.poll(now_s)
        frames = pub.poll(now_s)
        if resets.batches:
            pub.next_poll_s = min(pub.next_poll_s, resets.deadline_s)
        return frames


def _run_entry(run: tuple | None, kernel_args: tuple, t: np.ndarray, arb: np.ndarray,
               length: np.ndarray, payload: np.ndarray) -> tuple:
    """``(compiled ingest, t, arb, length, payload)`` for a run of frames: ``run`` if it is
    the same arrays' (replay calls again with them between its polls), else resolved anew
    for these arrays' types (:func:`kernel.compiled_entry`)."""
    if run is not None and run[1] is t and run[2] is arb and run[3] is length \
            and run[4] is payload:
        return run
    return (kernel.compiled_entry(kernel.ingest, (*kernel_args, t, arb, length, payload, 0,
                                                  0.0, 0.0)), t, arb, length, payload)


def _fingerprint(c: ServiceConfig, params) -> str:
    """:attr:`Engine.fingerprint` of configuration ``c`` with truck parameters ``params``."""
    parts = [c.estimator.name, sorted(c.estimator.gains.items()), params.to_dict(),
             [(w.location, w.speed_signal, w.brake_radius_m) for w in c.wheels]]
    if any(not w.driven or w.truck_overrides or w.source_address is not None
           for w in c.wheels):  # (added only then: older checkpoints stay valid)
        parts.append([(w.driven, sorted(w.truck_overrides.items()), w.source_address)
                      for w in c.wheels] + sorted(c.estimator.freeroll_gains.items()))
    return fingerprint(parts)
