"""``candump -L`` logs: the reader (:mod:`.reader`, with its compiled chunk parser in
:mod:`.kernel`) and the writer (:mod:`.writer`)."""

from tirevs.logs.candump.reader import CandumpReader, parse_line
from tirevs.logs.candump.writer import (
    DEFAULT_EPOCH_S,
    CandumpWriter,
    TextSink,
    format_candump_line,
    write_candump_log,
)
from tirevs.logs.frames import CAN_EFF_MASK, CAN_ERR_FLAG, CAN_SFF_MASK

__all__ = [
    "CAN_EFF_MASK",
    "CAN_ERR_FLAG",
    "CAN_SFF_MASK",
    "DEFAULT_EPOCH_S",
    "CandumpReader",
    "CandumpWriter",
    "TextSink",
    "format_candump_line",
    "parse_line",
    "write_candump_log",
]
