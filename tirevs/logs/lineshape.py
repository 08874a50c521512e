"""What a line of a candump log looks like: the checks that format detection and the candump
readers share (which token is a screen line's ``[len]``, which interface a log names first)."""

from __future__ import annotations

from collections.abc import Sequence

from tirevs.logs.frames import CAN_EFF_MASK, CAN_ERR_FLAG, CAN_SFF_MASK

__all__ = ["classify_identifier", "first_interface", "screen_frame_index"]


def classify_identifier(ident: bytes, arb: int) -> tuple[int, bool, bool] | str:
    """``(arbitration_id, is_extended, is_error)`` of an identifier of 3 or 8 hex digits
    (``arb``: their value), or why it is not one. An 8-digit identifier with
    ``CAN_ERR_FLAG`` is an error frame; its error class bits are the identifier."""
    if len(ident) == 8:
        if arb & CAN_ERR_FLAG:
            return arb & CAN_EFF_MASK, True, True
        if arb > CAN_EFF_MASK:
            return f"identifier {ident.decode()} has more than 29 bits"
        return arb, True, False
    if len(ident) == 3:
        if arb > CAN_SFF_MASK:
            return f"11-bit identifier {ident.decode()} out of range"
        return arb, False, False
    return f"identifier {ident.decode('ascii', 'replace')!r} must have 3 or 8 hex digits"


def screen_frame_index(p: Sequence[bytes]) -> int | None:
    """Index of the ``[len]`` (or raw-DLC ``{X}``) token of a screen-format line split in
    tokens, or None when the line has none."""
    # [(ts) [...]] iface [RX|TX f f] id [len] ...: the length token is at most 7th
    for i in range(2, min(len(p), 8)):
        tok = p[i]
        if (tok[:1] == b"[" and tok[-1:] == b"]") or (tok[:1] == b"{" and tok[-1:] == b"}"):
            return i
    return None


def first_interface(lines: Sequence[bytes]) -> str | None:
    """The interface of the first of ``lines`` (at most 1000 of them) that looks like a frame
    of either candump format, malformed or not; None if none does."""
    for line in lines[:1000]:
        s = line.strip()
        if s.startswith(b"("):
            s = s[s.find(b")") + 1:]
        p = s.split()
        if len(p) >= 2 and (b"#" in p[1] or screen_frame_index([b"", b""] + p[1:])
                            is not None):
            return p[0].decode("ascii", "replace")
    return None
