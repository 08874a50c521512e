"""J1939-21 transport protocol, broadcast side: reassembly of BAM-announced messages.

A parameter group longer than 8 bytes (EC1, PGN 65251, 39 bytes and more) is broadcast as a
TP.CM BAM frame announcing its size, packet count and PGN, then TP.DT packets of 7 bytes, each
with its sequence number. :class:`BamReassembler` follows one session per sender and gives
the whole payload when the last packet arrives; timing uses the frames' own time stamps, so a
replay reassembles exactly what the daemon did. docs/architecture.md has the rules followed.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Final

from tirevs.j1939.ids import GLOBAL_ADDRESS, pgn_of, source_address_of

PGN_TP_CM: Final = 60416  #: 0xEC00 transport protocol, connection management
PGN_TP_DT: Final = 60160  #: 0xEB00 transport protocol, data transfer
#: TP.CM control byte of a broadcast announce message
CONTROL_BAM: Final = 32
#: data bytes per TP.DT packet
PACKET_BYTES: Final = 7
#: J1939-21: a BAM message is 9-1785 bytes (255 packets of 7)
MIN_SIZE: Final = 9
MAX_SIZE: Final = 255 * PACKET_BYTES
#: J1939-21 T1: a receiver gives a session up 750 ms after its last frame
T1_S: Final = 0.75


class Drop(enum.Enum):
    """Why a transport frame or a session was dropped (counted by the reassembler)."""

    BAD_ANNOUNCE = "bad_announce"        #: a BAM whose size and packet count disagree
    INTERRUPTED = "interrupted"          #: a new BAM from the sender before the last ended
    TIMEOUT = "timeout"                  #: more than T1 between two frames of a session
    OUT_OF_SEQUENCE = "out_of_sequence"  #: a packet other than the next one
    NO_SESSION = "no_session"            #: a TP.DT with no BAM announced before it
    SHORT_FRAME = "short_frame"          #: a TP.CM or TP.DT of fewer than 8 bytes


@dataclasses.dataclass(frozen=True, slots=True)
class Reassembled:
    """A whole message received over BAM: its PGN, sender, payload and the time stamp of
    its last packet."""

    pgn: int
    source_address: int
    data: bytes
    t_s: float


@dataclasses.dataclass(slots=True)
class _Session:
    pgn: int
    size: int
    packets: int
    last_t: float
    received: int = 0
    data: bytearray = dataclasses.field(default_factory=bytearray)


class BamReassembler:
    """Reassemble the BAM sessions of the PGNs in ``pgns`` (every PGN if None).

    Feed every frame's identifier, data and time stamp to :meth:`on_frame`; it returns a
    :class:`Reassembled` when a session completes, else None. Frames that are not TP.CM
    BAM or TP.DT to the global address are ignored. ``drops`` counts what was dropped, by
    :class:`Drop`.
    """

    def __init__(self, pgns: frozenset[int] | set[int] | None = None) -> None:
        self.pgns = frozenset(pgns) if pgns is not None else None
        self._sessions: dict[int, _Session] = {}
        self.drops: dict[Drop, int] = {d: 0 for d in Drop}
        self.completed = 0

    @staticmethod
    def is_transport(arbitration_id: int) -> bool:
        """Whether an identifier is a TP.CM or TP.DT frame (of any destination)."""
        pf = arbitration_id >> 16 & 0xFF
        return pf in (PGN_TP_CM >> 8 & 0xFF, PGN_TP_DT >> 8 & 0xFF) \
            and not arbitration_id >> 24 & 0x3

    def on_frame(self, arbitration_id: int, data: bytes, t_s: float) -> Reassembled | None:
        """One frame of the bus; the reassembled message when it is a session's last."""
        if not self.is_transport(arbitration_id):
            return None
        if arbitration_id >> 8 & 0xFF != GLOBAL_ADDRESS:
            return None  # a destination-specific (RTS/CTS) session: not ours to follow
        if len(data) < 8:
            self.drops[Drop.SHORT_FRAME] += 1
            return None
        sa = source_address_of(arbitration_id)
        if pgn_of(arbitration_id) & 0xFF00 == PGN_TP_CM:
            self._announce(sa, data, t_s)
            return None
        return self._packet(sa, data, t_s)

    def _announce(self, sa: int, data: bytes, t_s: float) -> None:
        if data[0] != CONTROL_BAM:
            return
        # a sender has one BAM session at a time (J1939-21): any new BAM of it, of a PGN
        # followed or not, ends the one before, whose packets would otherwise take the new
        # session's
        if self._sessions.pop(sa, None) is not None:
            self.drops[Drop.INTERRUPTED] += 1
        pgn = data[5] | data[6] << 8 | data[7] << 16
        if self.pgns is not None and pgn not in self.pgns:
            return
        size = data[1] | data[2] << 8
        packets = data[3]
        if not MIN_SIZE <= size <= MAX_SIZE or packets != -(-size // PACKET_BYTES):
            self.drops[Drop.BAD_ANNOUNCE] += 1
            return
        self._sessions[sa] = _Session(pgn, size, packets, t_s)

    def _packet(self, sa: int, data: bytes, t_s: float) -> Reassembled | None:
        s = self._sessions.get(sa)
        if s is None:
            self.drops[Drop.NO_SESSION] += 1
            return None
        if not 0.0 <= t_s - s.last_t <= T1_S:
            del self._sessions[sa]
            self.drops[Drop.TIMEOUT] += 1
            return None
        if data[0] != s.received + 1:
            del self._sessions[sa]
            self.drops[Drop.OUT_OF_SEQUENCE] += 1
            return None
        s.received += 1
        s.last_t = t_s
        s.data += data[1:8]
        if s.received < s.packets:
            return None
        del self._sessions[sa]
        self.completed += 1
        return Reassembled(s.pgn, sa, bytes(s.data[:s.size]), t_s)

    def expire(self, now_s: float) -> None:
        """Drop the sessions whose last frame is more than T1 before ``now_s``."""
        for sa in [sa for sa, s in self._sessions.items() if now_s - s.last_t > T1_S]:
            del self._sessions[sa]
            self.drops[Drop.TIMEOUT] += 1
