"""The gates' table from the configuration and the DBC files (:mod:`tirevs.engine.gates` runs
it): which check reads which signal, its band and hold, which wheels each gate holds, and
what the gates saw (for the replay summary and ``tirevs health``).

docs/architecture.md ("Gating") gives the signals and the reasons for the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tirevs.config import DRIVEN_RADIUS, GatingConfig, ServiceConfig
from tirevs.engine import reference
from tirevs.engine.gates import Gate, Source
from tirevs.j1939.context import PGN_EEC3, ContextTables
from tirevs.j1939.ids import PGN_EEC1

#: the gates each kind of wheel is held by. A quarter car (EKF, SMO) by all: its dynamics
#: (8) take the bus's torque as the wheel's, and its temperature comes from the torque
#: balance. The radius estimator on a driven wheel by those that make the wheel torque not
#: the bus's (its drive slip): brake, ABS/ASR, clutch, shift, retarder, gear change; a grade
#: changes the torque needed, not the torque's truth. A free wheel by those that brake it.
QUARTER_GATES = sum(1 << g for g in Gate if g != Gate.TORQUE_CHANGE)
RADIUS_GATES = sum(1 << g for g in (Gate.BRAKE, Gate.CLUTCH, Gate.SHIFT, Gate.RETARDER,
                                    Gate.ABS, Gate.GEAR_CHANGE))
FREE_GATES = (1 << Gate.BRAKE) | (1 << Gate.ABS)
#: a wheel-based speed reference (CCVS1's, EBC2's front axle) is the speed of wheels that
#: slip with what the driveline does: against it every wheel is held by every gate but the
#: quarter car's torque balance (measured on the 4x2's real drive, a_R 0.3: cruise pressure
#: error 3.6-4.7 % -> 1.6-3.0 %, pressure published 99 % -> 88 % of the time), and by the
#: torque changing fast: the reference's slip (tirevs.engine.reference) is taken every
#: 0.1 s from the torque, steady state, and lags it (the quarter car models (8) itself)
WHEEL_BASED_GATES = sum(1 << g for g in Gate if g != Gate.TORQUE_BALANCE)
WHEEL_BASED_REFERENCES = ("CCVS1.", "EBC2.")

#: a switch (2-bit code) is on at 1; "driveline engaged" is on (holding) at 0
_ON = (-math.inf, 0.5)
_OFF = (0.5, math.inf)


@dataclass(frozen=True, slots=True)
class ContextSlot:
    """A slot for a context-only PGN: its PGN, minimum length, fields, role, period."""

    pgn: int
    length: int
    fields: tuple
    role: int
    period_s: float


def wheel_gates(config: ServiceConfig) -> list[int]:
    """Per wheel, the bits of the gates that hold it (0 with gating off)."""
    if not config.gating.enabled:
        return [0] * len(config.wheels)
    radius = config.estimator.name == DRIVEN_RADIUS
    wheel_based = config.speed_reference.startswith(WHEEL_BASED_REFERENCES)
    free, driven = (WHEEL_BASED_GATES, WHEEL_BASED_GATES) if wheel_based else \
        (FREE_GATES, RADIUS_GATES)
    if wheel_based and reference.corrected(config):
        # its wheels' slip corrected (tirevs.engine.reference): a grade is no hold
        free = driven = WHEEL_BASED_GATES & ~(1 << Gate.GRADE)
    return [free if not w.driven else driven if radius else QUARTER_GATES
            for w in config.wheels]


def context_slots(config: ServiceConfig, ctx: ContextTables, gate_role: int,
                  friction_role: int) -> list[ContextSlot]:
    """The slots of the context-only PGNs the DBC defines: EEC3 (the friction, always) and,
    with gating on, EBC1, ETC1, ERC1."""
    out = []
    for name, (pgn, length, fields, period) in sorted(ctx.tables.items()):
        if pgn == PGN_EEC3:
            out.append(ContextSlot(pgn, length, tuple(fields.values()), friction_role, period))
        elif name in ("EBC1", "ETC1", "ERC1") and config.gating.enabled:
            out.append(ContextSlot(pgn, length, tuple(fields.values()), gate_role, period))
    return out


def _field_checks(g: GatingConfig) -> list[tuple[str, str, Gate, tuple[float, float]]]:
    """(message, signal, gate, band: on outside [lo, hi]) of the context's field checks."""
    brake = (-math.inf, g.brake_pedal_pct)
    retarder = (-g.retarder_pct, g.retarder_pct)
    return [("CCVS1_CONTEXT", "BrakeSwitch", Gate.BRAKE, _ON),
            ("EBC1", "BrakePedalPosition", Gate.BRAKE, brake),
            ("EBC1", "EBSBrakeSwitch", Gate.BRAKE, _ON),
            ("CCVS1_CONTEXT", "ClutchSwitch", Gate.CLUTCH, _ON),
            ("ETC1", "TransDrivelineEngaged", Gate.CLUTCH, _OFF),
            ("ETC1", "TransShiftInProcess", Gate.SHIFT, _ON),
            ("ERC1", "ActualRetarderPercentTorque", Gate.RETARDER, retarder),
            ("EBC1", "ABSActive", Gate.ABS, _ON),
            ("EBC1", "ASREngineControlActive", Gate.ABS, _ON),
            ("EBC1", "ASRBrakeControlActive", Gate.ABS, _ON)]


def hold_of(g: GatingConfig, gate: Gate) -> float:
    """The configured hold after ``gate`` releases [s]."""
    return {Gate.BRAKE: g.brake_hold_s, Gate.CLUTCH: g.clutch_hold_s,
            Gate.SHIFT: g.shift_hold_s, Gate.RETARDER: g.retarder_hold_s,
            Gate.ABS: g.abs_hold_s, Gate.LOW_SPEED: g.low_speed_hold_s,
            Gate.GEAR_CHANGE: g.gear_change_hold_s, Gate.GRADE: g.grade_hold_s,
            Gate.TORQUE_BALANCE: g.balance_hold_s,
            Gate.TORQUE_CHANGE: g.torque_rate_hold_s}[gate]


def build_checks(config: ServiceConfig, ctx: ContextTables, slot_of, stale_s, pitch_field,
                 v_slot: int, v_pgn: int, gear_slot: int, quarter: bool,
                 context_only: frozenset[int] = frozenset(), torque_slot: int = -1
                 ) -> list[dict]:
    """The checks, as the :data:`~tirevs.engine.gates.CHECK` fields: ``slot_of(pgn)`` the slot
    of a PGN (-1: none), ``stale_s(pgn)`` its stale time, ``pitch_field`` VDS's pitch field
    (None: none), ``v_slot``/``gear_slot`` the slots of the speed reference and of ETC2
    (-1: not the kernel's), ``v_pgn`` the speed reference's PGN, ``quarter``: some wheel is
    a quarter car (the torque balance), ``context_only`` the PGNs whose valid frames arm the
    derived gates (EBC1, ETC1, ERC1: a paper drive's bus has CCVS1 with its switches, never
    these), ``torque_slot`` EEC1's (-1: not the kernel's; the torque's rate is checked
    against a wheel-based reference only)."""
    g = config.gating
    if not g.enabled:
        return []
    out: list[dict] = []

    def add(gate: Gate, source: Source, slot: int, pgn: int, field=None,
            band=(-math.inf, math.inf), arms: bool = True, context: bool = False) -> None:
        if slot < 0:
            return
        shift, mask, valid_max, _, scale, offset = field or (0, 0, 0, 0, 0.0, 0.0)
        out.append(dict(source=int(source), slot=slot, gate=int(gate), arms=arms,
                        shift=shift, mask=mask, valid_max=valid_max, scale=scale,
                        offset=offset, lo=band[0], hi=band[1], hold_s=hold_of(g, gate),
                        stale_s=stale_s(pgn) if pgn >= 0 else 0.0, other=-1,
                        context=context))

    for message, signal, gate, band in _field_checks(g):
        found = ctx.field(message, signal)
        if found is not None:
            add(gate, Source.FIELD, slot_of(found[0]), found[0], found[1], band,
            arms=found[0] in context_only, context=True)
    limit = math.atan(0.01 * g.grade_pct)
    pitch = -1
    if pitch_field is not None:
        pgn, field = pitch_field
        add(Gate.GRADE, Source.FIELD, slot_of(pgn), pgn, field, (-limit, limit), arms=False)
        pitch = len(out) - 1 if out and out[-1]["gate"] == Gate.GRADE else -1
    found = ctx.field("VDS_CONTEXT", "Altitude")
    if found is not None:  # the altitude's grade, while the pitch has never been valid
        add(Gate.GRADE, Source.ALTITUDE, slot_of(found[0]), found[0], found[1],
            (g.grade_distance_m, 0.01 * g.grade_pct), context=True)
        if out and out[-1]["source"] == Source.ALTITUDE:
            # a verdict per grade_distance_m: one holds until the next, which takes that
            # distance at the lowest speed the estimators use
            out[-1].update(other=pitch, stale_s=out[-1]["stale_s"]
                           + g.grade_distance_m / g.min_speed_mps)
    if not context_only:  # nothing could arm the derived gates: leave them out
        return out
    add(Gate.LOW_SPEED, Source.LOW_SPEED, v_slot, v_pgn, band=(g.min_speed_mps, math.inf))
    add(Gate.GEAR_CHANGE, Source.GEAR_CHANGE, gear_slot, -1,
        band=(-math.inf, g.gear_change_fraction))
    if config.speed_reference.startswith(WHEEL_BASED_REFERENCES):
        add(Gate.TORQUE_CHANGE, Source.TORQUE_RATE, torque_slot, PGN_EEC1,
            band=(g.torque_rate_tau_s, g.torque_rate_nm_per_s))
    if quarter:
        add(Gate.TORQUE_BALANCE, Source.BALANCE, v_slot, v_pgn,
            band=(g.balance_window_s, g.balance_mps2))
        if out and out[-1]["source"] == Source.BALANCE:  # a verdict holds until the next
            out[-1]["stale_s"] += g.balance_window_s
    return out


def balance_record(prm: np.ndarray, out: np.ndarray) -> None:
    """The torque balance's truck (its check's fields) from a quarter car's packed parameters:
    1/(M + J/R_l^2) (the wheel's inertia turns with the vehicle), 1/R_l, the drag coefficient and F_z C_rr's static and speed terms at the nominal
    pressure and the reference temperature (eq. (5) without its temperature term: 30 degC
    off moves it by about 0.004 m/s^2, a tenth of the threshold)."""
    from tirevs.model import I_CRRS, I_CV, I_DRAG, I_FZ, I_J, I_M, I_RL, I_SPEEDK

    out["inv_m"] = 1.0 / (prm[I_M] + prm[I_J] / prm[I_RL] ** 2)
    out["inv_r"] = 1.0 / prm[I_RL]
    out["drag"] = prm[I_DRAG]
    out["frr_s"] = prm[I_FZ] * prm[I_CRRS]
    out["frr_v"] = prm[I_FZ] * prm[I_CV] * prm[I_SPEEDK] * prm[I_SPEEDK]


def gate_summary(checks: np.ndarray) -> dict[str, dict[str, float]]:
    """Per gate: its checks, how many of their frames carried a valid value (``context``:
    of the context DBC's signals), how many times it held; a gate with no valid value is
    blind."""
    out = {}
    for gate in Gate:
        rows = checks[checks["gate"] == gate]
        out[gate.name.lower()] = {"checks": int(rows.shape[0]),
                                  "valid": float(rows["valid"].sum()),
                                  "context": float(rows["valid"][rows["context"]].sum()),
                                  "held": float(rows["held"].sum()),
                                  "blind": bool(rows.shape[0] == 0
                                                or rows["valid"].sum() == 0)}
    return out


def gate_text(gates: dict) -> str:
    """One line: the gates whose signals were seen (with how often they held) and the
    blind ones (their signals absent from the bus or never valid)."""
    seen = [f"{name} (held {int(g.get('held', 0))}x)" for name, g in gates.items()
            if not g.get("blind")]
    blind = [name for name, g in gates.items() if g.get("blind")]
    return (f"  gates: seen {', '.join(seen) or 'none'}; blind "
            f"{', '.join(blind) or 'none'}")
