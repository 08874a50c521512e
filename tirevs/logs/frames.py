"""What every log reader hands out: the :data:`Frame` tuple and the :class:`FrameBatch` of a
chunk (ordinary frames as arrays, the rest as tuples)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, TypeAlias

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

__all__ = ["CAN_EFF_MASK", "CAN_ERR_FLAG", "CAN_SFF_MASK", "Frame", "FrameBatch"]

#: SocketCAN's identifier bits (linux/can.h): error frame flag, 29-bit and 11-bit masks
CAN_ERR_FLAG: Final = 0x20000000
CAN_EFF_MASK: Final = 0x1FFFFFFF
CAN_SFF_MASK: Final = 0x7FF

Frame: TypeAlias = tuple[float, int, bytes, bool, bool, bool, bool]
"""``(t_s, arbitration_id, data, is_extended, is_remote, is_error, is_fd)``: time stamp [s]
on the log's clock, identifier without flag bits (of an error frame: its error class bits),
payload (empty for a remote frame), the flags as in ``can.Message``. A tuple, not a
``can.Message``, because building a ``Message`` costs more than parsing the line."""


@dataclass(frozen=True, slots=True, eq=False)
class FrameBatch:
    """The frames of one chunk of a log, in file order.

    Attributes
    ----------
    t : ndarray of float64, shape (n,)
        Time stamps [s] of the ordinary frames.
    arb : ndarray of uint32, shape (n,)
        Identifiers, without flag bits.
    length : ndarray of uint8, shape (n,)
        Data lengths [bytes], 0-8.
    payload : ndarray of uint64, shape (n,)
        Data bytes as a little-endian integer, ``int.from_bytes(data, "little")``.
    ext : ndarray of bool, shape (n,)
        29-bit identifier.
    extras : list of (int, Frame)
        Every other frame (CAN FD, remote, error, and whatever the reader did not put in the
        arrays) as ``(index, frame)``: ``frame`` comes right before the ordinary frame
        ``index`` (``index == n``: after all of them). Indices never decrease.

    Ordinary frames are classical data frames with 0-8 data bytes, not remote, not error,
    not FD, with a finite time stamp: ``(t[i], arb[i], payload[i].to_bytes(length[i],
    "little"), ext[i], False, False, False)`` as a :data:`Frame`.
    """

    t: npt.NDArray[np.float64]
    arb: npt.NDArray[np.uint32]
    length: npt.NDArray[np.uint8]
    payload: npt.NDArray[np.uint64]
    ext: npt.NDArray[np.bool_]
    extras: list[tuple[int, Frame]]

    def __len__(self) -> int:
        """Number of frames, ordinary ones and extras."""
        return len(self.t) + len(self.extras)

    @classmethod
    def of_frames(cls, frames: Sequence[Frame]) -> FrameBatch:
        """The batch of ``frames`` (tuples, in order), the ordinary ones moved into arrays.

        A frame goes into the arrays only when the arrays give it back unchanged, types
        included (a python-can reader may hand out numpy scalars); the others are extras.
        """
        # numpy costs a tenth of a second to import: not when the command line starts
        import numpy as np

        t: list[float] = []
        arb: list[int] = []
        length: list[int] = []
        payload: list[int] = []
        ext: list[bool] = []
        extras: list[tuple[int, Frame]] = []
        for frame in frames:
            t_s, ident, data, is_ext, is_remote, is_error, is_fd = frame
            if (type(t_s) is float and type(ident) is int and type(data) is bytes
                    and type(is_ext) is bool and not (is_remote or is_error or is_fd)
                    and len(data) <= 8 and math.isfinite(t_s)
                    and 0 <= ident <= (CAN_EFF_MASK if is_ext else CAN_SFF_MASK)):
                t.append(t_s)
                arb.append(ident)
                length.append(len(data))
                payload.append(int.from_bytes(data, "little"))
                ext.append(is_ext)
            else:
                extras.append((len(t), frame))
        return cls(np.array(t, np.float64), np.array(arb, np.uint32),
                   np.array(length, np.uint8), np.array(payload, np.uint64),
                   np.array(ext, np.bool_), extras)

    def frames(self) -> Iterator[Frame]:
        """All frames of the batch as :data:`Frame` tuples, in file order."""
        ts, arbs, lengths = self.t.tolist(), self.arb.tolist(), self.length.tolist()
        payloads, exts = self.payload.tolist(), self.ext.tolist()
        i = 0
        for index, frame in [*self.extras, (len(ts), None)]:
            for j in range(i, index):
                yield (ts[j], arbs[j], payloads[j].to_bytes(lengths[j], "little"), exts[j],
                       False, False, False)
            i = index
            if frame is not None:
                yield frame

    def first_t(self) -> float:
        """Time stamp [s] of the first frame (the batch must have one)."""
        if self.extras and self.extras[0][0] == 0 or not len(self.t):
            return self.extras[0][1][0]
        return float(self.t[0])

    def last_t(self) -> float:
        """Time stamp [s] of the last frame (the batch must have one)."""
        if self.extras and self.extras[-1][0] == len(self.t):
            return self.extras[-1][1][0]
        return float(self.t[-1])
