"""Admission of input frames: the bus clock, the outlier hold, one sender per input PGN.

:class:`Admission` builds the compiled path's per-frame state (:class:`KernelState`: one
slot per input PGN with its field table, the wheels' routes, the inputs) from the codec and
the configuration, runs the admission checks of the frames the engine's Python handles (the
compiled ones, :func:`tirevs.engine.kernel.admit`), and reads the state back.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Sequence

import numpy as np

from tirevs.config import DRIVEN_RADIUS, ServiceConfig
from tirevs.engine import gates, gating, kernel
from tirevs.engine.kernel import Role, Verdict
from tirevs.j1939.codec import Codec, HrwFrame
from tirevs.j1939.context import ContextTables
from tirevs.j1939.ids import (
    INPUT_NAMES,
    INPUT_PGNS,
    PGN_CCVS1,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    PGN_VDS,
)

log = logging.getLogger("tirevs.engine.engine")

#: default period [s] of an input whose DBC gives no cycle time
DEFAULT_PERIOD_S = 0.1
#: poll() before ``next_poll_s`` has nothing to do, unless the clock went back by more
POLL_CLOCK_BACK_S = 1.0
#: a frame of the same input sooner than BURST_FRACTION of its DBC period, capped at
#: BURST_MAX_INTERVAL_S, after the last one used is a burst. The cap keeps senders faster
#: than the J1939 default legal (a 10 Hz VDS, a 10 ms HRW: J1939's fastest periodic rate is
#: 10 ms, and a 10 ms sender keeps every frame through 6 ms of queueing jitter) while a
#: babbling node or a bridged duplicate (frames back to back, about 0.5 ms apart at
#: 250 kbit/s) is still dropped; see docs/architecture.md ("Input rates")
BURST_FRACTION = 0.2
BURST_MAX_INTERVAL_S = 0.004
#: a frame older than the newest by more than this is a clock step back, not reordering
TIME_BACK_TOLERANCE_S = 0.5
#: inputs that resume after a longer silence restart the estimators (no integration over it)
GAP_RESEED_S = 5.0
#: a frame off the bus clock (a step back or a jump forward) is held as an outlier until a
#: second one agrees with it to within this [s]; then the clock follows (see Admission.admit)
JUMP_AGREE_S = GAP_RESEED_S
#: an outlier no later frame agreed with is forgotten after this much bus time [s]
JUMP_FORGET_S = 1.0
#: at most one log line per this much bus time when an input's sender changes
SENDER_LOG_PERIOD_S = 60.0


def _role(pgn: int, v_pgn: int, wheel_pgns: set[int], abs_pgn: int = -1) -> Role:
    """What an input PGN feeds, given the speed reference, the wheel-speed PGNs and the
    calibration's absolute reference (-1: none)."""
    if pgn == PGN_HRW and pgn in wheel_pgns and pgn != v_pgn:
        return Role.WHEELS
    if pgn == v_pgn and pgn in (PGN_CCVS1, PGN_VDS) and pgn not in wheel_pgns:
        return Role.SPEED
    if pgn == PGN_EEC1:
        return Role.TORQUE
    if pgn == PGN_ETC2:
        return Role.GEAR
    if pgn in wheel_pgns or pgn == v_pgn or pgn == abs_pgn:
        return Role.PYTHON  # EBC2's relative speeds, the absolute reference: the record
    return Role.OTHER


class Admission:
    """The input side of the engine: per-input slots, the bus clock and the inputs' values.

    Parameters
    ----------
    config : ServiceConfig
        The torque chain, the pinned input senders, the speed reference, ``stale_multiple``.
    codec : Codec
        The input PGNs, their cycle times and field tables.
    wheel_speeds : sequence of (str, float)
        Per wheel, its ``speed_signal`` and ``brake_radius_m``.
    wheel_sources : sequence of int or None, optional
        Per wheel, the source address of its speed message (None: the message's one sender).
        Each (PGN, source address) named gets a slot of its own, after the usual slots
        (``slot_of_sender``), so that two ECUs sending one PGN (a trailer gateway's EBC2 and
        the tractor's) both feed wheels.
    context : ContextTables, optional
        The context messages (EEC3's friction, the gates' signals); None: none. Their
        PGNs get slots after all others (``gate_slot_of``), not in :meth:`presence`.
    """

    def __init__(self, config: ServiceConfig, codec: Codec,
                 wheel_speeds: Sequence[tuple[str, float]],
                 wheel_sources: Sequence[int | None] | None = None,
                 context: ContextTables | None = None) -> None:
        cycle = codec.input_cycle_time_s
        mult = config.service.stale_multiple
        self.stale_s = {pgn: mult * cycle.get(pgn, DEFAULT_PERIOD_S) for pgn in codec.input_pgns}
        ref_msg, self.v_field = config.speed_reference.split(".")
        self.v_pgn = INPUT_PGNS[ref_msg]
        pgns = sorted(codec.input_pgns)
        self.slot_of = {pgn: k for k, pgn in enumerate(pgns)}
        sources = list(wheel_sources) if wheel_sources is not None else \
            [None] * len(wheel_speeds)
        wheel_msgs = [INPUT_PGNS[signal.split(".")[0]] for signal, _ in wheel_speeds]
        #: the slots of (PGN, source address) that wheels name, after the usual ones
        self.slot_of_sender = {key: len(pgns) + j for j, key in enumerate(sorted(
            {(pgn, sa) for pgn, sa in zip(wheel_msgs, sources) if sa is not None}))}
        wheel_pgns = {pgn for pgn, sa in zip(wheel_msgs, sources) if sa is None}
        self._wheel_pgns = wheel_pgns
        tables = {pgn: codec.field_table(pgn) for pgn in pgns}
        ctx = context if context is not None else ContextTables({})
        ctx_slots = gating.context_slots(config, ctx, Role.GATE, Role.FRICTION)
        n_usual = len(pgns) + len(self.slot_of_sender)
        #: the slots of the context-only PGNs (EEC3, EBC1, ETC1, ERC1), after the others
        self.gate_slot_of = {c.pgn: n_usual + j for j, c in enumerate(ctx_slots)}
        for c in ctx_slots:
            self.stale_s.setdefault(c.pgn, mult * c.period_s)
        checks = self._checks(config, ctx, codec, {
            self.gate_slot_of[c.pgn]: c.role for c in ctx_slots})
        self.state = kernel.new_state(n_usual + len(ctx_slots),
                                      max(len(f) for _, f in [*tables.values(), *(
                                          (0, c.fields) for c in ctx_slots)]),
                                      len(wheel_speeds), len(checks))
        self.clock = self.state.clock[0]
        self._bind_views()
        self._init_clock(config)
        pinned = {INPUT_PGNS[name]: sa for name, sa in config.input_sources.items()}
        abs_ref = config.calibration.absolute_reference
        abs_pgn = INPUT_PGNS[abs_ref.split(".")[0]] if abs_ref else -1
        own = [(pgn, k, sa) for (pgn, sa), k in self.slot_of_sender.items()]
        for pgn, k, sa in [(pgn, k, -1) for pgn, k in self.slot_of.items()] + own:
            length, fields = tables[pgn]
            slot = self.state.slots[k]
            # a wheels' own slot feeds its wheels only (never the speed reference)
            role = _role(pgn, self.v_pgn, wheel_pgns, abs_pgn) if sa < 0 \
                else _role(pgn, -1, {pgn}, -1)
            slot["key"] = pgn << 8
            slot["role"] = role
            slot["min_length"] = length
            slot["pinned"] = pinned.get(pgn, -1) if sa < 0 else sa
            slot["sa"] = sa
            if sa >= 0 and self.state.slots[self.slot_of[pgn]]["by_sa"] < 0:
                self.state.slots[self.slot_of[pgn]]["by_sa"] = k
            slot["n_fields"] = len(fields)
            slot["fraction_field"] = 2 if pgn == PGN_EEC1 and len(fields) > 2 else -1
            slot["stale_s"] = self.stale_s[pgn]
            slot["min_interval_s"] = min(BURST_FRACTION * cycle.get(pgn, DEFAULT_PERIOD_S),
                                         BURST_MAX_INTERVAL_S)
            for f, (shift, mask, vmax, _, scale, offset) in enumerate(fields):
                self.state.fields[k, f] = (shift, mask, vmax, scale, offset)
            # the fields whose not-available values count (na_values): those the estimators
            # use (wheel speeds: set per route below; speed, torque, gear: the first; EBC2's
            # record: all)
            slot["used_fields"] = 0 if role in (Role.OTHER, Role.WHEELS) else \
                (1 << len(fields)) - 1 if role == Role.PYTHON else 1
        for i, (signal, radius_m) in enumerate(wheel_speeds):
            wheel = self.state.wheels[i]
            wheel["radius_m"] = radius_m
            msg, fld = signal.split(".")
            if INPUT_PGNS[msg] == PGN_HRW:
                k = self.slot_of_wheel(PGN_HRW, sources[i])
                wheel["slot"] = k
                wheel["field"] = HrwFrame.VALUE_FIELDS.index(fld)
                if self.state.slots[k]["role"] == Role.WHEELS:
                    self.state.slots[k]["used_fields"] |= 1 << int(wheel["field"])
        self._init_gates(config, ctx_slots, checks)
        #: the sender changes logged (``counts.sender_changes`` ahead of it: log them)
        self.sender_changes_logged = 0
        self._sender_logged_at = -math.inf

    def _checks(self, config: ServiceConfig, ctx: ContextTables, codec: Codec,
                ctx_roles: dict[int, int]) -> list[dict]:
        """The gates' checks (:func:`tirevs.engine.gating.build_checks`)."""
        def slot_of(pgn: int) -> int:
            return self.slot_of.get(pgn, self.gate_slot_of.get(pgn, -1))

        def kernel_slot(pgn: int, role: Role) -> int:
            return self.slot_of[pgn] if pgn in self.slot_of and _role(
                pgn, self.v_pgn, self._wheel_pgns, -1) == role else -1

        pitch = (PGN_VDS, codec.field_table(PGN_VDS)[1][1]) \
            if PGN_VDS in codec.input_pgns else None
        quarter = config.estimator.name != DRIVEN_RADIUS and any(
            w.driven for w in config.wheels)
        return gating.build_checks(config, ctx, slot_of, self.stale_s.__getitem__, pitch,
                                   kernel_slot(self.v_pgn, Role.SPEED), self.v_pgn,
                                   kernel_slot(PGN_ETC2, Role.GEAR), quarter,
                                   frozenset(pgn for pgn, k in self.gate_slot_of.items()
                                             if ctx_roles[k] == Role.GATE),
                                   kernel_slot(PGN_EEC1, Role.TORQUE))

    def _init_gates(self, config: ServiceConfig, ctx_slots, checks: list[dict]) -> None:
        """The context slots, the checks, the wheels' gates and the torque balance's truck."""
        state = self.state
        for c, k in zip(ctx_slots, self.gate_slot_of.values()):
            slot = state.slots[k]
            slot["key"] = c.pgn << 8
            slot["role"] = c.role
            slot["min_length"] = c.length
            slot["n_fields"] = len(c.fields)
            slot["stale_s"] = self.stale_s[c.pgn]
            slot["min_interval_s"] = min(BURST_FRACTION * c.period_s, BURST_MAX_INTERVAL_S)
            slot["used_fields"] = 1 if c.role == Role.FRICTION else 0
            for f, (shift, mask, vmax, _, scale, offset) in enumerate(c.fields):
                state.fields[k, f] = (shift, mask, vmax, scale, offset)
            if c.role == Role.FRICTION:
                self.clock["friction_stale_s"] = self.stale_s[c.pgn]
        for j, check in enumerate(checks):
            for name, value in check.items():
                state.checks[j][name] = value
            state.slots[check["slot"]]["checks"] += 1
        state.wheels["gates"] = gating.wheel_gates(config)
        truck = config.truck_params()
        quarter = [w for w in config.wheels if w.driven]
        for j in np.flatnonzero(state.checks["source"] == gates.Source.BALANCE):
            gating.balance_record(quarter[0].params(truck).to_array(), state.checks[j])

    def gate_holding(self, index: int, t_s: float) -> int:
        """The gate (the int of a :class:`~tirevs.engine.gates.Gate`) holding wheel
        ``index`` at bus time ``t_s``, or -1."""
        if not t_s < self._held_until[0]:
            return -1
        return self._holding(self.state.checks, int(self._wheel_gates[index]), t_s)

    def slot_of_wheel(self, pgn: int, source_address: int | None) -> int:
        """The slot a wheel's speed message comes in (its sender's own, or the usual)."""
        if source_address is None:
            return self.slot_of[pgn]
        return self.slot_of_sender[(pgn, source_address)]

    def _bind_views(self) -> None:
        """What the per-report path reads, bound once: gates.holding on this table without
        the dispatcher, and fields as views (a field of a record row reads four times
        slower)."""
        self._holding = kernel.compiled_entry(gates.holding, (self.state.checks, 0, 0.0))
        self._held_until = self.state.clock["held_until"]
        self._wheel_gates = self.state.wheels["gates"]
        self._last_t = self.state.clock["last_t"]

    def _init_clock(self, config: ServiceConfig) -> None:
        clock = self.clock
        gear = config.torque.gear_ratio
        clock["gear"] = gear if gear else math.nan
        clock["t_gear"] = math.inf if gear else -math.inf
        clock["k_torque"] = config.torque.pct_to_wheel_nm_per_ratio
        clock["tolerance_back_s"] = TIME_BACK_TOLERANCE_S
        clock["gap_reseed_s"] = GAP_RESEED_S
        clock["jump_agree_s"] = JUMP_AGREE_S
        clock["jump_forget_s"] = JUMP_FORGET_S
        clock["poll_clock_back_s"] = POLL_CLOCK_BACK_S

    def input(self, name: str) -> float:
        """A field of the inputs' record (``v``, ``t_v``, ``torque_pct``, ``gear`` ...)."""
        return float(self.clock[name])

    def fresh_speed(self, t_s: float) -> float:
        """The speed reference [m/s] if it is fresh at bus time ``t_s`` (nan: none, or
        older than its stale time)."""
        c = self.clock
        v = float(c["v"])
        return v if t_s - float(c["t_v"]) <= self.stale_s[self.v_pgn] else math.nan

    def wheel_torque(self) -> float:
        """The wheel torque u [N m] from the last percent torque and gear ratio (nan: none)."""
        c = self.clock
        return float(c["torque_pct"]) * float(c["k_torque"]) * float(c["gear"])

    @property
    def bus_time_s(self) -> float:
        """The newest input time stamp used (-inf before the first): the engine's clock."""
        return float(self._last_t[0])

    def admit(self, arbitration_id: int, payload: np.uint64, length: int, t_s: float,
              slot: int, on_time_jump: Callable[[float], None]) -> bool:
        """Checks of a decoded input frame before it is used: False if it is dropped (and
        counted under ``stats.rejected``); ``on_time_jump(t_s)`` when it confirms a clock
        step (the frame is then checked again). The checks are the compiled path's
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
          would count one measurement many times. A frame sooner than ``min(BURST_FRACTION
          * period, BURST_MAX_INTERVAL_S)`` after the last one used is dropped, so that a
          legal sender faster than its default rate (10 Hz VDS, 10 ms HRW) keeps every frame.
        """
        verdict = kernel.admit(*self.state, slot, arbitration_id, t_s, payload, length)
        if verdict == Verdict.JUMP:
            on_time_jump(t_s)
            verdict = kernel.admit(*self.state, slot, arbitration_id, t_s, payload, length)
        self.log_sender_change(t_s)
        return verdict == Verdict.ADMIT

    def forget_inputs(self, t_s: float) -> None:
        """After a clock step to ``t_s``: no input value, no sender followed, no outlier."""
        c = self.clock
        wheels = self.state.wheels
        wheels["t_omega"] = -math.inf
        wheels["omega"] = math.nan
        c["t_v"] = c["t_torque"] = -math.inf
        c["v"] = c["torque_pct"] = math.nan
        self.state.slots["sender"] = -1
        self.state.slots["last_t"] = -math.inf
        c["has_outlier"] = False
        if math.isfinite(c["t_gear"]):
            c["t_gear"] = -math.inf
        c["last_t"] = t_s
        # the gates' times were on the old clock: nothing held, no window open
        checks = self.state.checks
        checks["on"] = False
        checks["until"] = -math.inf
        checks["t_prev"] = math.nan
        c["held_until"] = c["t_friction"] = -math.inf

    def log_sender_change(self, t_s: float) -> None:
        """A log line (at most one per SENDER_LOG_PERIOD_S of bus time) when an input PGN
        follows a new sender."""
        n = int(self.state.counts[0]["sender_changes"])
        if n == self.sender_changes_logged:
            return
        self.sender_changes_logged = n
        if self._sender_logged_at <= t_s < self._sender_logged_at + SENDER_LOG_PERIOD_S:
            return
        self._sender_logged_at = t_s
        slots = self.state.slots
        now = ", ".join(f"{INPUT_NAMES.get(pgn, pgn)} from 0x{slots[k]['sender'] & 0xFF:02X}"
                        for pgn, k in self.slot_of.items() if slots[k]["sender"] >= 0)
        log.info("an input's sender fell silent and another took over at %.3f s (%d sender "
                 "changes so far); inputs now: %s", t_s, n, now)

    def presence(self) -> dict[int, tuple[int, float, float, float, float, float]]:
        """Per input PGN, of the frames used so far: ``(frames, first, last, longest gap,
        where it began, time stale)``, the time stale being the sum over the gaps of what
        exceeds the input's stale time."""
        slots = self.state.slots
        return {pgn: (int(slots[k]["frames"]),) + tuple(
            float(slots[k][name]) for name in ("first", "last", "longest_gap",
                                               "longest_gap_at", "stale_sum"))
            for pgn, k in self.slot_of.items()}
