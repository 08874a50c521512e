"""CAN log files: reading every format tirevs accepts (one reader class per format, chosen by
:func:`open_log`), writing candump ``-L`` (:mod:`tirevs.logs.candump`)."""

from tirevs.logs.base import LogReader
from tirevs.logs.formats import FORMATS, READERS, detect_format, open_log, read_frames
from tirevs.logs.frames import Frame, FrameBatch

__all__ = [
    "FORMATS",
    "READERS",
    "Frame",
    "FrameBatch",
    "LogReader",
    "detect_format",
    "open_log",
    "read_frames",
]
