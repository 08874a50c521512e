"""The engine reference torque the wheel torque is scaled by: EC1 from the bus or the config.

EEC1's percent torque is percent of the reference torque the engine broadcasts in EC1 (PGN
65251, SPN 544, over J1939-21 BAM). :class:`ReferenceTorque` reassembles EC1 from the TP.CM
and TP.DT frames the engine's Python path hands it, timed on the frames' own time stamps (a
replay reassembles what the daemon did), decodes it with the ``dbc.context`` layout and
writes the kernel clock's ``k_torque`` (wheel torque per percent and unit of gear ratio),
which the next EEC1 frame uses. docs/architecture.md ("The reference torque") has the rules.
"""

from __future__ import annotations

import logging
import math

from tirevs.config import ServiceConfig
from tirevs.engine.admission import Admission
from tirevs.errors import ConfigError
from tirevs.j1939.ec1 import PGN_EC1, Ec1Decoder
from tirevs.j1939.ids import PGN_EEC1, PGN_ID_MASK
from tirevs.j1939.records import Rejected
from tirevs.j1939.transport import PGN_TP_CM, PGN_TP_DT, BamReassembler, Drop
from tirevs.ratelimit import RateLimitedLog

log = logging.getLogger("tirevs.engine.engine")

#: SPN 544 outside this range [N m] is implausible (counted, not used): the smallest J1939
#: engines (light-duty diesels, about 250 N m) and the largest truck engines (about 3,700 N m,
#: a 16 l V8) are well inside; the upper bound leaves room for large industrial engines
MIN_PLAUSIBLE_NM = 100.0
MAX_PLAUSIBLE_NM = 10000.0
#: at most one log line of a kind per this much bus time [s]
LOG_PERIOD_S = 60.0
#: a reassembler's drops that end an EC1 session before its last packet
_ABORTS = (Drop.BAD_ANNOUNCE, Drop.INTERRUPTED, Drop.TIMEOUT, Drop.OUT_OF_SEQUENCE)
#: the bad EC1 counters, by what went wrong
BAD_KINDS = ("aborted", "short", "not_available", "error", "implausible", "foreign")


class ReferenceTorque:
    """The reference torque in use: the config's until EC1 arrives, then EC1's (with
    ``reference_torque_source: bus``), or the config's always (``config``: EC1 decoded and
    compared only).

    Parameters
    ----------
    config : ServiceConfig
        ``torque`` (the chain, the fallback or override, the source) and ``dbc.context``.
    admission : Admission
        The kernel clock whose ``k_torque`` this sets; EEC1's slot (EC1 is used only from
        the engine whose EEC1 is followed).
    """

    def __init__(self, config: ServiceConfig, admission: Admission) -> None:
        self._torque = config.torque
        self.override = config.torque.reference_torque_source == "config"
        #: the configured value [N m] (nan: none)
        self.config_nm = config.torque.engine_reference_torque_nm or math.nan
        paths = config.context_paths()
        self.decoder = Ec1Decoder.from_files(paths) if paths else None
        if self.decoder is None and self.config_nm != self.config_nm:
            raise ConfigError(f"{config.source or 'config'}: torque.engine_reference_torque_nm: "
                              "null needs EC1 from the bus, and no dbc.context file defines "
                              "EC1 (PGN 65251): set the engine's reference torque [N m]")
        self._clock = admission.clock
        self._slots = admission.state.slots
        self._eec1_slot = admission.slot_of[PGN_EEC1]
        self.bam = BamReassembler({PGN_EC1})
        #: the reference torque in use [N m] (nan: unknown) and where it is from
        self.nm = self.config_nm
        self.origin = "config" if self.nm == self.nm else "none"
        #: EC1 sessions that decoded to a usable value, changes of the value taken
        self.received = 0
        self.changes = 0
        #: bad EC1 by kind (:data:`BAD_KINDS`): the previous value is kept
        self.bad = dict.fromkeys(BAD_KINDS, 0)
        #: bus time of the first EC1 used (nan: none), its sender, EC1's last value
        self.first_s = math.nan
        self.sender = -1
        self.last_ec1_nm = math.nan
        self._aborts_seen = 0
        self._log_bad = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        self._log_change = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        self._log_override = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        self._overridden: set[float] = set()

    @property
    def enabled(self) -> bool:
        """Whether EC1 is decoded (a ``dbc.context`` file defines it)."""
        return self.decoder is not None

    @property
    def known(self) -> bool:
        """Whether the wheel torque has a reference torque."""
        return self.nm == self.nm

    def filters(self) -> list[dict]:
        """Receive filters for the BAM frames (TP.CM and TP.DT to the global address)."""
        if self.decoder is None:
            return []
        return [{"can_id": (pgn | 0xFF) << 8, "can_mask": PGN_ID_MASK, "extended": True}
                for pgn in (PGN_TP_CM, PGN_TP_DT)]

    def on_frame(self, arbitration_id: int, data: bytes, t_s: float) -> None:
        """A TP.CM or TP.DT frame at bus time ``t_s``: a session's last packet brings EC1."""
        if self.decoder is None:
            return
        bam = self.bam
        m = bam.on_frame(arbitration_id, data, t_s)
        aborts = sum(bam.drops[d] for d in _ABORTS)
        if aborts != self._aborts_seen:
            self._bad("aborted", t_s, aborts - self._aborts_seen, "EC1 session dropped "
                      f"({', '.join(d.value for d in _ABORTS if bam.drops[d])} so far)")
            self._aborts_seen = aborts
        if m is not None:
            self._on_ec1(m.data, m.t_s, m.source_address)

    def _on_ec1(self, data: bytes, t_s: float, sa: int) -> None:
        """A whole EC1 from ``sa``: checked, then used (or, overridden, compared)."""
        eec1 = self._slots[self._eec1_slot]
        pinned, followed = int(eec1["pinned"]), int(eec1["sender"])
        engine = pinned if pinned >= 0 else followed & 0xFF if followed >= 0 else sa
        if sa != engine:
            self._bad("foreign", t_s, 1, f"EC1 from 0x{sa:02X}, not from the engine whose "
                      f"EEC1 is followed (0x{engine:02X})")
            return
        rec = self.decoder.decode(data, t_s, sa)  # type: ignore[union-attr]
        if isinstance(rec, Rejected):
            self._bad("short", t_s, 1, f"EC1 of {len(data)} bytes (at least "
                      f"{self.decoder.length} expected)")  # type: ignore[union-attr]
            return
        nm = rec.reference_torque_nm
        if nm != nm:
            kind = "not_available" if rec.na_mask else "error"
            self._bad(kind, t_s, 1, f"EC1's reference torque SPN 544 {kind.replace('_', ' ')}")
            return
        if not MIN_PLAUSIBLE_NM <= nm <= MAX_PLAUSIBLE_NM:
            self._bad("implausible", t_s, 1, f"EC1's reference torque {nm:g} N m outside "
                      f"{MIN_PLAUSIBLE_NM:g}-{MAX_PLAUSIBLE_NM:g} N m")
            return
        self.received += 1
        self.last_ec1_nm = nm
        if self.override:
            if nm != self.config_nm and nm not in self._overridden:
                self._overridden.add(nm)
                self._log_override(t_s, "EC1 from 0x%02X gives a reference torque of %g N m; "
                                   "the config's %g N m is used (reference_torque_source: "
                                   "config)", sa, nm, self.config_nm)
            return
        if nm == self.nm and self.origin == "ec1":
            return  # the periodic repeat
        self._take(nm, t_s, sa)

    def _take(self, nm: float, t_s: float, sa: int) -> None:
        """Use EC1's ``nm`` from the next EEC1 frame on."""
        if self.origin == "ec1":
            self.changes += 1
            self._log_change(t_s, "EC1 from 0x%02X: the engine reference torque changed from "
                             "%g to %g N m at %.3f s; used from the next EEC1 frame", sa,
                             self.nm, nm, t_s)
        elif self.origin == "config" and nm != self.config_nm:
            log.warning("EC1 from 0x%02X gives a reference torque of %g N m at %.3f s, the "
                        "config's fallback is %g N m: EC1's is used from now", sa, nm, t_s,
                        self.config_nm)
        elif self.origin == "none":
            log.info("EC1 from 0x%02X at %.3f s: reference torque %g N m; the driven wheels' "
                     "torque is known from now", sa, t_s, nm)
        if self.first_s != self.first_s:
            self.first_s = t_s
        self.nm = nm
        self.origin = "ec1"
        self.sender = sa
        self._clock["k_torque"] = self._torque.wheel_nm_per_pct_ratio(nm)

    def _bad(self, kind: str, t_s: float, n: int, what: str) -> None:
        self.bad[kind] += n
        self._log_bad(t_s, "bad EC1 at %.3f s: %s; the reference torque stays %s (%d bad EC1 "
                      "so far)", t_s, what, self._in_use(), sum(self.bad.values()))

    def _in_use(self) -> str:
        return f"{self.nm:g} N m" if self.nm == self.nm else "unknown"

    def state(self) -> dict:
        """The reference torque for the status file (JSON: None for unknown): its value
        [N m], where it is from (``ec1``, ``config``, ``none``), EC1's sender and count, the
        bad EC1 sessions, and EC1's last value where the config overrides it."""
        def num(x: float) -> float | None:
            return x if x == x else None
        return {"nm": num(self.nm), "origin": self.origin, "override": self.override,
                "sender": self.sender if self.sender >= 0 else None,
                "ec1_received": self.received, "ec1_bad": sum(self.bad.values()),
                "ec1_last_nm": num(self.last_ec1_nm) if self.override else None,
                "decoded": self.enabled}

    def describe(self, t0_s: float) -> str:
        """One line on the reference torque over a replay starting at ``t0_s`` ("": nothing
        to say: no EC1 seen and the config's value used throughout)."""
        bad = sum(self.bad.values())
        seen = self.received or bad
        if not seen and self.origin == "config":
            return ""
        parts = []
        if self.origin == "ec1":
            was = f"the config's {self.config_nm:g} N m" if self.config_nm == self.config_nm \
                else "unknown (the driven wheels waited for it)"
            parts.append(f"{self.nm:g} N m from EC1 (from 0x{self.sender:02X}) since "
                         f"+{self.first_s - t0_s:.3f} s, before it {was}")
            if self.changes:
                parts.append(f"{self.changes} changes")
        elif self.origin == "config":
            parts.append(f"{self.nm:g} N m from the config"
                         + (" (reference_torque_source: config)" if self.override else ""))
            if self.override and self.last_ec1_nm == self.last_ec1_nm:
                parts.append(f"EC1 gave {self.last_ec1_nm:g} N m, not used")
        else:
            parts.append("unknown for the whole log (no usable EC1, no "
                         "torque.engine_reference_torque_nm): the driven wheels' estimates "
                         "waited for it")
        parts.append(f"{self.received} EC1 received")
        if bad:
            parts.append(f"{bad} bad EC1 (" + ", ".join(
                f"{k.replace('_', ' ')} {v}" for k, v in self.bad.items() if v)
                + "; the previous value kept)")
        return "; ".join(parts)
