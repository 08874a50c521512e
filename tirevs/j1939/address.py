"""Just enough of SAE J1939-81 network management to be a well-behaved node.

tirevs claims its source address before it sends anything else: it sends an Address Claimed
message (PGN 60928) with its 64-bit NAME to the global address, and waits 250 ms for a
contending claim. A contender whose NAME has a lower value (a higher priority) takes the
address: tirevs then sends "cannot claim" from the null address 254 and stays silent. A
contender with a higher NAME gets our claim again. A request (PGN 59904) for the address
claim, to the global address or to ours, is answered with our claim (or "cannot claim").

tirevs is not "arbitrary address capable": it does not look for another address. No
maintained J1939 stack fits python-can 4.6's Notifier/Listener split and our own threads
(the ``can-j1939`` package owns the bus and its own threads), so this is implemented here,
as a pure state machine with time passed in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from tirevs.j1939.ids import (
    GLOBAL_ADDRESS,
    NULL_ADDRESS,
    PGN_ADDRESS_CLAIMED,
    PGN_REQUEST,
    j1939_id,
)

CLAIM_WAIT_S = 0.25
PRIORITY = 6


@dataclass(frozen=True, slots=True)
class J1939Name:
    """The 64-bit NAME of J1939-81 (its numeric value sets the claim priority: lower wins).

    Bit layout (LSB first): identity number 21, manufacturer code 11, ECU instance 3,
    function instance 5, function 8, reserved 1, vehicle system 7, vehicle system instance 4,
    industry group 3, arbitrary address capable 1.
    """

    identity_number: int = 0x1A7E5
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 1
    arbitrary_address_capable: bool = False

    def __post_init__(self) -> None:
        for key, bits in (("identity_number", 21), ("manufacturer_code", 11),
                          ("ecu_instance", 3), ("function_instance", 5), ("function", 8),
                          ("vehicle_system", 7), ("vehicle_system_instance", 4),
                          ("industry_group", 3)):
            value = getattr(self, key)
            if not 0 <= value < (1 << bits):
                raise ValueError(f"{key} must be 0-{(1 << bits) - 1}")

    @property
    def value(self) -> int:
        return (self.identity_number
                | self.manufacturer_code << 21
                | self.ecu_instance << 32
                | self.function_instance << 35
                | self.function << 40
                | self.vehicle_system << 49
                | self.vehicle_system_instance << 56
                | self.industry_group << 60
                | int(self.arbitrary_address_capable) << 63)

    def to_bytes(self) -> bytes:
        return self.value.to_bytes(8, "little")


class ClaimState(enum.Enum):
    CLAIMING = "claiming"
    CLAIMED = "claimed"
    LOST = "lost"


class AddressClaimer:
    """The address-claim state machine of one source address.

    :meth:`start` returns the first claim; :meth:`on_frame` handles received address claims
    and requests and returns the frames to send in answer; :meth:`poll` moves from claiming
    to claimed after 250 ms without a winning contender. Only in the ``CLAIMED`` state may
    the node send anything but these frames (:attr:`may_send`).
    """

    def __init__(self, name: J1939Name, address: int) -> None:
        if not 0 <= address <= 253:
            raise ValueError("source address must be 0-253")
        self.name = name
        self.address = address
        self.state = ClaimState.CLAIMING
        self._claimed_at = float("nan")
        self.contentions = 0
        self.lost_to: int | None = None

    @property
    def may_send(self) -> bool:
        return self.state is ClaimState.CLAIMED

    def _claim(self) -> tuple[int, bytes]:
        return j1939_id(PGN_ADDRESS_CLAIMED, self.address, PRIORITY, GLOBAL_ADDRESS), self.name.to_bytes()

    def _cannot_claim(self) -> tuple[int, bytes]:
        return j1939_id(PGN_ADDRESS_CLAIMED, NULL_ADDRESS, PRIORITY, GLOBAL_ADDRESS), self.name.to_bytes()

    def start(self, t_s: float) -> list[tuple[int, bytes]]:
        """Begin (or begin again) the claim at bus time ``t_s``."""
        self.state = ClaimState.CLAIMING
        self._claimed_at = t_s
        return [self._claim()]

    def poll(self, t_s: float) -> None:
        if self.state is ClaimState.CLAIMING and t_s - self._claimed_at >= CLAIM_WAIT_S:
            self.state = ClaimState.CLAIMED

    def on_frame(self, arbitration_id: int, data: bytes, t_s: float) -> list[tuple[int, bytes]]:
        """Handle a received frame; return the frames to send in answer."""
        pf = arbitration_id >> 16 & 0xFF
        ps = arbitration_id >> 8 & 0xFF
        sa = arbitration_id & 0xFF
        if pf == PGN_REQUEST >> 8:
            if len(data) < 3 or ps not in (GLOBAL_ADDRESS, self.address):
                return []
            requested = int.from_bytes(data[:3], "little")
            if requested != PGN_ADDRESS_CLAIMED:
                return []
            return [self._cannot_claim() if self.state is ClaimState.LOST else self._claim()]
        if pf != PGN_ADDRESS_CLAIMED >> 8 or sa != self.address or len(data) < 8:
            return []
        theirs = int.from_bytes(data[:8], "little")
        if theirs == self.name.value:
            return []  # our own claim echoed back
        self.contentions += 1
        if self.state is ClaimState.LOST:
            return []
        if theirs < self.name.value:
            self.state = ClaimState.LOST
            self.lost_to = theirs
            return [self._cannot_claim()]
        # we have the higher priority: assert the claim again
        return [self._claim()]


class TokenBucket:
    """At most ``rate_per_s`` on average and ``burst`` at once; time passed in."""

    def __init__(self, rate_per_s: float, burst: float) -> None:
        if rate_per_s <= 0 or burst < 1:
            raise ValueError("rate must be > 0 and burst >= 1")
        self.rate = float(rate_per_s)
        self.burst = float(burst)
        self._tokens = float(burst)
        self._t = float("nan")

    def take(self, t_s: float) -> bool:
        """Take one token at time ``t_s``; False if the bucket is empty."""
        if self._t == self._t and t_s > self._t:
            self._tokens = min(self.burst, self._tokens + (t_s - self._t) * self.rate)
        # a clock that went back restarts the refill from the new time (it must not wait
        # for the old time to come again)
        self._t = t_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
