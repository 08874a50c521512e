"""Decoding received input frames with the compiled layouts: J1939 rules, SI records.

The rules (not available, error, EBC2's relative speeds, EEC1's torque fraction) are
described in ``docs/architecture.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final, TypeAlias

from tirevs.j1939.ids import PGN_ID_MASK
from tirevs.j1939.records import (
    DecodeResult,
    Ebc2Frame,
    Eec1Frame,
    InputFrame,
    Rejected,
    RejectReason,
)

__all__ = ["Builder", "Decoder", "InField", "InputLayout", "builder_for", "raw_limits"]

NAN: Final = math.nan


def raw_limits(length: int) -> tuple[int, int]:
    """Return (largest valid raw value, smallest not-available raw value) of a field.

    A field of 8 bits or more is judged by its top 8 bits (``0xFB``-``0xFE`` error or
    reserved, ``0xFF`` not available); a narrower one by all ones (not available) and all
    ones minus one (error).
    """
    if length >= 8:
        shift = length - 8
        return (0xFB << shift) - 1, 0xFF << shift
    all_ones = (1 << length) - 1
    return all_ones - 2, all_ones


# One input field: (shift, mask, largest valid raw, smallest n/a raw, SI scale, SI offset,
# its bit in the record's masks).
InField: TypeAlias = tuple[int, int, int, int, float, float, int]
# Called as build(t_s, pgn, source_address, na_mask, error_mask, *values): the record class
# itself, or a function that derives the record's values from the decoded fields.
Builder: TypeAlias = Callable[..., InputFrame]


@dataclass(frozen=True, slots=True)
class InputLayout:
    """The compiled layout of one input message: its fields and how to make its record."""

    pgn: int
    length: int
    fields: tuple[InField, ...]
    build: Builder


_EBC2_WHEEL_BITS: Final = 0b111_1110
#: the magnitude [m/s] at which EBC2's relative speeds end (SPN 905-910: 1/16 km/h per bit
#: from -7.8125 km/h, raw 0-250), less a thousandth of a bit for the decoder's rounding
EBC2_RELATIVE_END_MPS: Final = (7.8125 - 0.001 / 16.0) / 3.6


def _build_ebc2(
    t_s: float,
    pgn: int,
    sa: int,
    na: int,
    err: int,
    front: float,
    front_left: float,
    front_right: float,
    rear1_left: float,
    rear1_right: float,
    rear2_left: float,
    rear2_right: float,
) -> Ebc2Frame:
    """Turn EBC2's relative speeds (SPN 905-910) into absolute ones: SPN 904 + SPN 90x.
    A relative speed at either end of its range (+-7.8125 km/h) is the sender's clamp, not
    a measurement: that wheel speed is not available."""
    # A missing front axle speed (bit 0) makes every absolute wheel speed missing.
    if err & 1:
        err |= _EBC2_WHEEL_BITS
    elif na & 1:
        na |= _EBC2_WHEEL_BITS
    rel = [front_left, front_right, rear1_left, rear1_right, rear2_left, rear2_right]
    for k, r in enumerate(rel):
        if abs(r) >= EBC2_RELATIVE_END_MPS:
            na |= 2 << k
            rel[k] = NAN
    na &= ~err
    return Ebc2Frame(t_s, pgn, sa, na, err, front, *(front + r for r in rel))


_EEC1_FRACTION_BIT: Final = 0b100


def _build_eec1(
    t_s: float,
    pgn: int,
    sa: int,
    na: int,
    err: int,
    torque: float,
    speed: float,
    fraction: float,
) -> Eec1Frame:
    """Add the high-resolution fraction SPN 4154 to SPN 513 when the sender gives it."""
    if not (na | err) & _EEC1_FRACTION_BIT:
        torque += fraction  # nan stays nan
    return Eec1Frame(t_s, pgn, sa, na & 0b11, err & 0b11, torque, speed)


def builder_for(record: type[InputFrame], n_fields: int) -> Builder:
    """How the decoded fields of a message become its ``record``.

    EBC2's relative speeds become absolute ones, and EEC1's torque fraction (when the DBC
    has SPN 4154, its third field) is added to the whole percent; every other record takes
    its fields as they are.
    """
    if record is Ebc2Frame:
        return _build_ebc2
    if record is Eec1Frame and n_fields == 3:
        return _build_eec1
    return record


class Decoder:
    """Decodes received frames of the input PGNs with their compiled layouts.

    The decoding half of :class:`tirevs.j1939.codec.Codec`, which extends it (a base class
    rather than a member, so that :meth:`decode` costs no extra call on the hot path).

    Parameters
    ----------
    inputs : mapping of int to InputLayout
        The layouts by masked identifier (``PGN << 8``).
    """

    __slots__ = ("_inputs",)

    def __init__(self, inputs: Mapping[int, InputLayout]) -> None:
        self._inputs = dict(inputs)  # masked identifier -> layout

    @property
    def input_pgns(self) -> frozenset[int]:
        """The PGNs :meth:`decode` turns into records."""
        return frozenset(key >> 8 for key in self._inputs)

    def field_table(self, pgn: int) -> tuple[int, tuple[tuple[int, int, int, int, float, float],
                                                         ...]]:
        """The compiled layout of an input PGN, for a caller's own hot loop.

        Returns ``(length, fields)``: the minimum data length, and per raw field of the
        message, in DBC order (EBC2: front axle speed, then the relative speeds; EEC1: percent
        torque, engine speed, then SPN 4154's fraction if the DBC has it), the tuple ``(shift,
        mask, valid_max, na_min, scale, offset)``: ``raw = payload >> shift & mask`` of the
        little-endian payload is valid up to ``valid_max``, "not available" from ``na_min``
        on and "error" between, and ``value = raw * scale + offset`` in SI units.
        """
        layout = self._inputs[pgn << 8]
        return layout.length, tuple(f[:6] for f in layout.fields)

    def can_filters(self) -> list[dict[str, int | bool]]:
        """Return python-can receive filters that pass the input PGNs from any sender."""
        return [{"can_id": key, "can_mask": PGN_ID_MASK, "extended": True} for key in self._inputs]

    def decode(
        self,
        arbitration_id: int,
        data: bytes | bytearray | memoryview,
        timestamp: float,
        is_extended: bool = True,
        *,
        is_remote: bool = False,
        is_error: bool = False,
        is_fd: bool = False,
    ) -> DecodeResult:
        """Decode one received frame into an SI record.

        Never raises on bad data: a frame of one of our PGNs that cannot be decoded comes
        back as :class:`~tirevs.j1939.records.Rejected`, and a field marked not available or
        error is ``nan`` with its bit set in ``na_mask`` or ``error_mask``.

        Parameters
        ----------
        arbitration_id : int
            29-bit CAN identifier; priority and source address may be anything.
        data : bytes-like
            Payload; at least the DBC message length (extra bytes are ignored).
        timestamp : float
            Receive time [s] on the bus clock, copied to ``t_s``.
        is_extended : bool
            False for an 11-bit identifier, which J1939 never uses.
        is_remote, is_error, is_fd : bool
            Flags of the received frame (as in ``can.Message``).

        Returns
        -------
        InputFrame or Rejected or None
            The record (:class:`Ebc2Frame`, :class:`HrwFrame`, ...); :class:`Rejected`
            for an error frame or a malformed frame of an input PGN; ``None`` for any other
            identifier, which is not an error.
        """
        if is_error:
            return Rejected(timestamp, arbitration_id, RejectReason.ERROR_FRAME)
        layout = self._inputs.get(arbitration_id & PGN_ID_MASK)
        if layout is None:
            return None
        if not is_extended or is_remote or is_fd or len(data) < layout.length:
            if not is_extended:
                reason = RejectReason.NOT_EXTENDED
            elif is_remote:
                reason = RejectReason.REMOTE_FRAME
            elif is_fd:
                reason = RejectReason.FD_FRAME
            else:
                reason = RejectReason.SHORT_DLC
            return Rejected(timestamp, arbitration_id, reason)
        payload = int.from_bytes(data, "little")
        values: list[float] = []
        append = values.append
        na = err = 0
        for shift, mask, valid_max, na_min, scale, offset, bit in layout.fields:
            raw = payload >> shift & mask
            if raw <= valid_max:
                append(raw * scale + offset)
            elif raw >= na_min:
                append(NAN)
                na |= bit
            else:
                append(NAN)
                err |= bit
        return layout.build(timestamp, layout.pgn, arbitration_id & 0xFF, na, err, *values)
