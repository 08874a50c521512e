"""The compiled ``candump -L`` chunk parser: one pass over a buffer of whole lines, the
ordinary frames (classical data frames of 0-8 bytes, the bulk of any J1939 log) into arrays,
the positions of every other line for :mod:`tirevs.logs.candump.reader` to read in Python.

The kernel takes a line only when its result is certain to be the one the Python line parser
gives; see docs/architecture.md (logs) for the exact rules (time stamps included).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numba import njit

from tirevs.logs.frames import CAN_EFF_MASK, CAN_SFF_MASK

__all__ = ["parse_chunk"]

#: distinct interface names per chunk the kernel remembers; beyond them it reports every
#: change of interface (still correct, only more Python work)
_CHANNEL_TABLE: Final = 32


# ---------------------------------------------------------------------------------------------
# Kernel
# ---------------------------------------------------------------------------------------------

# The kernel compiles the globals it reads in as constants (these, the tables and the CAN id
# masks); numba's cache would not notice a change of the masks, fixed by the standard.

#: byte classes as ``bytes.split()`` sees them (``_SPACE``: ASCII whitespace but ``\\n``)
_OTHER: Final = 0
_SPACE: Final = 1
_NEWLINE: Final = 2
_EXACT_INT: Final = 1 << 53  # integers below are exact doubles


def _byte_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Byte classes (as ``bytes.split()`` sees them), hex digit values, powers of ten."""
    kind = np.zeros(256, np.uint8)
    for c in b" \t\x0b\x0c\r":
        kind[c] = _SPACE
    kind[10] = _NEWLINE
    value = np.full(256, -1, np.int8)
    for k, c in enumerate(b"0123456789abcdef"):
        value[c] = k
    for k, c in enumerate(b"ABCDEF", 10):
        value[c] = k
    return kind, value, 10.0 ** np.arange(10)


#: byte -> class, byte -> hex digit value (-1: none), 10**k for k < 10
_KIND, _HEX, _POW10 = _byte_tables()


@njit(cache=True, nogil=True, error_model="numpy")
def _grown(rows):  # 2-d int64 -> 2-d int64
    """``rows`` (2-d int64) with twice the rows, the first ones copied."""
    out = np.empty((2 * rows.shape[0], rows.shape[1]), np.int64)
    for r in range(rows.shape[0]):  # loops: a slice assignment takes seconds to compile
        for c in range(rows.shape[1]):
            out[r, c] = rows[r, c]
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def parse_chunk(buf):  # numba infers the types
    """Parse the lines of one chunk in a single pass.

    Parameters
    ----------
    buf : ndarray of uint8
        Whole lines, each ending with ``\\n``.

    Returns
    -------
    t, arb, length, payload, ext : ndarray
        The ordinary frames, see :class:`FrameBatch` (longer than ``n``: rows ``[:n]``).
    slow : ndarray of int64, shape (m, 4)
        Rows ``[:n_slow]``: the lines Python must read, ``(line index, start, end, ordinary
        frames before it)``; ``buf[start:end]`` is the line without its ``\\n``.
    chan : ndarray of int64, shape (m, 2)
        Rows ``[:n_chan]``: ``(start, end)`` of interface tokens of ordinary lines, at least
        one per distinct name among them.
    n, n_slow, n_chan, lines : int
        Rows used, and the number of lines in ``buf``.

    Notes
    -----
    A line is an ordinary frame when it has three tokens, split on ASCII whitespace as
    ``bytes.split()`` does: ``(DIGITS[.DIGITS])`` with fewer than 2**53 as the integer of
    all digits and at most 9 after the point, any interface name, and 3 (<= 0x7FF) or 8 (<=
    0x1FFFFFFF) hex digits, ``#``, an even number (<= 16) of hex digits. Blank lines are
    skipped; every other line goes to ``slow``.
    """
    # buf[np.uint64(i)]: numba does not wrap an unsigned index around (negative indices),
    # a fifth faster here
    size = buf.shape[0]
    if size and buf[size - 1] != 10:
        # every scan below stops at a line end: no bounds checks in the loops
        raise ValueError("parse_chunk: the buffer must end with a line end")
    # an ordinary line has at least 11 bytes, "(0) c 123#\\n"
    most = size // 11 + 1
    t = np.empty(most, np.float64)
    arb = np.empty(most, np.uint32)
    length = np.empty(most, np.uint8)
    payload = np.empty(most, np.uint64)
    ext = np.empty(most, np.bool_)
    slow = np.empty((64, 4), np.int64)
    chan = np.empty((16, 2), np.int64)
    tab_start = np.empty(_CHANNEL_TABLE, np.int64)
    tab_len = np.empty(_CHANNEL_TABLE, np.int64)
    n_tab = 0
    prev_start = -1
    prev_len = 0
    n = n_slow = n_chan = 0
    line = 0
    pos = 0
    while pos < size:
        i = pos
        ok = blank = False
        mant = frac = ident = id_len = a1 = b1 = n_bytes = 0
        data = np.uint64(0)
        while True:  # one pass over the line; break: not an ordinary frame (or blank)
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            if buf[np.uint64(i)] == 10:
                blank = True
                break
            if buf[np.uint64(i)] != 40:  # (
                break
            i += 1
            digits = 0
            frac = -1
            while mant < _EXACT_INT:
                c = buf[np.uint64(i)]
                if 48 <= c <= 57:
                    mant = mant * 10 + (c - 48)
                    digits += 1
                    if frac >= 0:
                        frac += 1
                elif c == 46 and frac < 0:  # .
                    frac = 0
                else:
                    break
                i += 1
            if buf[np.uint64(i)] != 41 or digits == 0 or frac > 9 or mant >= _EXACT_INT:
                break
            i += 1
            if _KIND[buf[np.uint64(i)]] != _SPACE:  # ")x...", or the line ends
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            a1 = i
            while _KIND[buf[np.uint64(i)]] == _OTHER:
                i += 1
            b1 = i
            if a1 == b1 or buf[np.uint64(i)] == 10:  # fewer than three tokens
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            a2 = i
            while _HEX[buf[np.uint64(i)]] >= 0:
                ident = ident * 16 + _HEX[buf[np.uint64(i)]]
                i += 1
            id_len = i - a2
            if buf[np.uint64(i)] != 35 or not (  # #
                    (id_len == 3 and ident <= CAN_SFF_MASK)
                    or (id_len == 8 and ident <= CAN_EFF_MASK)):
                break
            i += 1
            bad = False
            while _KIND[buf[np.uint64(i)]] == _OTHER:  # then buf[i + 1] exists
                if n_bytes == 8:
                    bad = True
                    break
                hi = _HEX[buf[np.uint64(i)]]
                lo = _HEX[buf[np.uint64(i + 1)]]
                if hi < 0 or lo < 0:
                    bad = True
                    break
                data |= np.uint64(hi * 16 + lo) << np.uint64(8 * n_bytes)
                n_bytes += 1
                i += 2
            if bad:
                break
            while _KIND[buf[np.uint64(i)]] == _SPACE:
                i += 1
            ok = buf[np.uint64(i)] == 10  # else a fourth token
            break
        if not ok:
            while buf[np.uint64(i)] != 10:
                i += 1
            if not blank:
                if n_slow == slow.shape[0]:
                    slow = _grown(slow)
                slow[n_slow, 0] = line
                slow[n_slow, 1] = pos
                slow[n_slow, 2] = i
                slow[n_slow, 3] = n
                n_slow += 1
            pos = i + 1
            line += 1
            continue
        pos = i + 1
        line += 1
        t[n] = np.float64(mant) / _POW10[max(frac, 0)]
        arb[n] = ident
        length[n] = n_bytes
        payload[n] = data
        ext[n] = id_len == 8
        n += 1
        # interface: report a name not seen yet in this chunk (the usual case: the same as
        # the line before)
        ch_len = b1 - a1
        same = ch_len == prev_len and prev_start >= 0
        if same:
            for q in range(ch_len):
                if buf[a1 + q] != buf[prev_start + q]:
                    same = False
                    break
        if same:
            continue
        prev_start = a1
        prev_len = ch_len
        known = False
        for e in range(n_tab):
            if tab_len[e] == ch_len:
                known = True
                for q in range(ch_len):
                    if buf[a1 + q] != buf[tab_start[e] + q]:
                        known = False
                        break
                if known:
                    break
        if not known:
            if n_tab < _CHANNEL_TABLE:
                tab_start[n_tab] = a1
                tab_len[n_tab] = ch_len
                n_tab += 1
            if n_chan == chan.shape[0]:
                chan = _grown(chan)
            chan[n_chan, 0] = a1
            chan[n_chan, 1] = b1
            n_chan += 1
    return t, arb, length, payload, ext, slow, chan, n, n_slow, n_chan, line
