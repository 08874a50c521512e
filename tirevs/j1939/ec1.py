"""EC1 engine configuration 1 (PGN 65251): the engine reference torque, SPN 544.

EEC1's percent torque (SPN 513) and EEC3's friction (SPN 514) are percent of the reference
torque the engine announces in EC1, a message of 39 bytes and more broadcast with J1939-21's
BAM (reassembled by :class:`tirevs.j1939.transport.BamReassembler`). :class:`Ec1Decoder`
decodes the reassembled payload with the layout of the ``dbc.context`` files, compiled and
checked like the inputs' (:mod:`tirevs.j1939.dbc`), by the same J1939 validity rules.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar, Final

from tirevs.j1939.dbc import (
    MessageNeed,
    PathLike,
    SignalNeed,
    as_paths,
    compile_input,
    find_message,
    load_dbc,
)
from tirevs.j1939.decoding import Decoder
from tirevs.j1939.ids import parameter_group_of
from tirevs.j1939.records import InputFrame, Rejected

__all__ = ["EC1_NEED", "PGN_EC1", "Ec1Decoder", "Ec1Frame"]

PGN_EC1: Final = 65251  #: 0xFEE3 engine configuration 1
#: what tirevs reads of EC1: SPN 544 (bytes 20-21, 1 N m/bit, 0-64255 N m)
EC1_NEED: Final = MessageNeed("EC1", PGN_EC1, (SignalNeed("EngineReferenceTorque", 544, "Nm"),))


@dataclass(frozen=True, slots=True)
class Ec1Frame(InputFrame):
    """EC1 engine configuration 1 (PGN 65251), reassembled.

    Attributes
    ----------
    reference_torque_nm : float
        Engine reference torque SPN 544 [N m]: 100 % of EEC1's SPN 513 and EEC3's SPN 514.
    """

    VALUE_FIELDS: ClassVar[tuple[str, ...]] = ("reference_torque_nm",)

    reference_torque_nm: float


class Ec1Decoder:
    """Decodes a reassembled EC1 payload into an :class:`Ec1Frame`.

    A payload shorter than the DBC's EC1 comes back as :class:`Rejected` (``SHORT_DLC``);
    SPN 544 not available or in error is ``nan`` with its bit in ``na_mask`` or
    ``error_mask``, as for the inputs.
    """

    __slots__ = ("_decoder", "length")

    def __init__(self, decoder: Decoder, length: int) -> None:
        self._decoder = decoder
        #: EC1's length in the DBC [bytes]: a session must bring at least this many
        self.length = length

    @classmethod
    def from_files(cls, paths: PathLike | Iterable[PathLike]) -> Ec1Decoder | None:
        """EC1's layout from DBC files (None: no file defines PGN 65251). A file that
        defines it wrongly (twice, unit, SPN, field form) raises a one-line
        :class:`~tirevs.errors.DbcError`."""
        dbs = [(path, load_dbc(path)) for path in as_paths(paths)]
        if not any(parameter_group_of(m.frame_id) == PGN_EC1 for _, db in dbs
                   for m in db.messages):
            return None
        path, message = find_message(dbs, EC1_NEED)
        layout = compile_input(path, message, EC1_NEED, Ec1Frame)
        return cls(Decoder({PGN_EC1 << 8: layout}), layout.length)

    def decode(self, data: bytes, t_s: float, source_address: int) -> Ec1Frame | Rejected:
        """The EC1 payload ``data`` its sender broadcast, reassembled at bus time ``t_s``."""
        # (never None: the decoder knows EC1's identifier)
        return self._decoder.decode(PGN_EC1 << 8 | source_address, data,  # type: ignore
                                    t_s)
