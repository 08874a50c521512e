"""The compiled per-frame path of :class:`tirevs.engine.engine.Engine`: admission checks, decoding
of the input PGNs straight from the payload, routing to the wheels and the estimator steps,
for a run of frames in one call.

The engine keeps its whole per-frame state in the arrays this module defines (the layout
constants below), so that the daemon (one frame per call) and a replay (thousands per
call) run the same code, and the rare cases the kernel does not handle (a frame that is not
an ordinary data frame, the first start of a wheel, a clock that stepped, a divergence)
return to the engine's Python at the frame concerned, with the state as it was.

The functions are compiled once and cached on disk (``cache=True``); the estimator is chosen
by a number (:data:`KIND_EKF`, :data:`KIND_SMO`) rather than passed as a function, which
numba could not cache.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tirevs.estimators.base import P_BOUNDS_BAR, S_X, T_BOUNDS_DEGC
from tirevs.estimators.ekf import ekf_step
from tirevs.estimators.smo import smo_step
from tirevs.model import FASTMATH

#: estimator kinds (their compiled step functions)
KIND_EKF, KIND_SMO = 0, 1
KIND_OF_STEP = {ekf_step: KIND_EKF, smo_step: KIND_SMO}

# clock and signal state (float64 array ``clk``)
C_LAST_T = 0      #: newest bus time accepted
C_OUT_T = 1       #: time stamp of the outlier held (see Engine._admit)
C_OUT_LAST = 2    #: bus time when it came
C_HAS_OUT = 3     #: 1.0 while an outlier is held
C_V = 4           #: vehicle speed [m/s] and its time
C_T_V = 5
C_PCT = 6         #: engine percent torque and its time
C_T_PCT = 7
C_GEAR = 8        #: gear ratio and its time
C_T_GEAR = 9
C_K_TORQUE = 10   #: wheel torque per percent and unit of gear ratio [N m]
C_WAITING = 11    #: wheels waiting to start (the kernel leaves those frames to Python)
C_TOL_BACK = 12   #: TIME_BACK_TOLERANCE_S
C_GAP = 13        #: GAP_RESEED_S
C_AGREE = 14      #: JUMP_AGREE_S
C_FORGET = 15     #: JUMP_FORGET_S
C_POLL_BACK = 16  #: POLL_CLOCK_BACK_S
N_CLK = 17

# per input PGN ("slot"): int64 array ``si`` [slot, column]
I_KEY = 0         #: PGN << 8
I_ROLE = 1        #: ROLE_*
I_LEN = 2         #: minimum data length
I_SENDER = 3      #: identifier of the sender followed (-1: none yet)
I_PIN = 4         #: source address pinned by the config (-1: none)
I_NFIELDS = 5     #: raw fields in the field table
I_AUX = 6         #: EEC1: index of SPN 4154's fraction field (-1: none)
I_LAST_LEN = 7    #: data length of the last frame used
I_USED = 8        #: bit f set: the estimators use field f (its not-available values count)
N_SI = 9
# float64 array ``sf`` [slot, column]
F_LAST_T = 0      #: time of the last frame used (-inf: none)
F_STALE = 1       #: stale time [s]
F_MIN_INTERVAL = 2  #: sooner than this after the last is a burst [s]
F_FRAMES = 3      #: presence: frames used, first, last, longest gap and where, stale time
F_FIRST = 4
F_LAST = 5
F_LONGEST = 6
F_LONGEST_AT = 7
F_STALE_SUM = 8
N_SF = 9

ROLE_OTHER, ROLE_WHEELS, ROLE_SPEED, ROLE_TORQUE, ROLE_GEAR, ROLE_PYTHON = range(6)

# counters (int64 array ``cnt``)
N_FRAMES, N_DECODED, N_NA, N_SAMPLES, N_OUT_OF_ORDER = 0, 1, 2, 3, 4
N_BAD_TIMESTAMP, N_FOREIGN, N_OUTLIER, N_DUPLICATE, N_BURST, N_SENDER_CHANGES = range(5, 11)
N_CNT = 11
#: the counters that are rejections, by the name Engine.stats.rejected uses
REJECTED = {N_BAD_TIMESTAMP: "BAD_TIMESTAMP", N_FOREIGN: "FOREIGN_SOURCE",
            N_OUTLIER: "TIME_OUTLIER", N_DUPLICATE: "DUPLICATE", N_BURST: "BURST"}

# what ingest() stopped for
DONE = 0          #: every frame processed
PYTHON = 1        #: frame k is for the engine's Python (not processed)
TIME_JUMP = 2     #: frame k confirms a clock step (not processed)
DIVERGED = 3      #: frame k-1 made an estimator leave the physical region
POLL = 4          #: frame k-1 made a poll due
IDLE = 5          #: before frame k the inputs paused longer than the idle tick

# admission verdicts
ADMIT, REJECT, JUMP = 0, 1, 2

_P_LO, _P_HI = P_BOUNDS_BAR
_T_LO, _T_HI = T_BOUNDS_DEGC


def new_state(n_slots: int) -> tuple[np.ndarray, ...]:
    """Fresh ``(clk, si, sf, sp, cnt)`` arrays for ``n_slots`` input PGNs (``sp``: each
    slot's last payload)."""
    clk = np.full(N_CLK, np.nan)
    clk[C_LAST_T] = clk[C_T_V] = clk[C_T_PCT] = clk[C_T_GEAR] = -np.inf
    clk[C_HAS_OUT] = 0.0
    si = np.full((n_slots, N_SI), -1, dtype=np.int64)
    sf = np.zeros((n_slots, N_SF))
    sf[:, F_LAST_T] = -np.inf
    sf[:, F_FIRST] = sf[:, F_LAST] = sf[:, F_LONGEST_AT] = np.nan
    return clk, si, sf, np.zeros(n_slots, dtype=np.uint64), np.zeros(N_CNT, dtype=np.int64)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def step_rows(kind, states, prm, g, t, m, active):
    """Step the rows with ``active[i]`` that have a measurement in column ``i`` of ``m``
    (rows v, omega, u; nan = none); clear ``active[i]`` where the state left the physical
    region. Returns ``(stepped, diverged)``."""
    bad = 0
    n = 0
    for i in range(states.shape[0]):
        v = m[0, i]
        w = m[1, i]
        u = m[2, i]
        if not active[i] or (math.isnan(v) and math.isnan(w) and math.isnan(u)):
            continue
        n += 1
        s = states[i]
        if kind == KIND_EKF:
            ekf_step(s, prm, g, t, v, w, u)
        else:
            smo_step(s, prm, g, t, v, w, u)
        p = s[S_X + 3]
        temp = s[S_X + 2]
        vv = s[S_X]
        if not (_P_LO < p < _P_HI and _T_LO < temp < _T_HI and -1e3 < vv < 1e3):
            active[i] = False
            bad += 1
    return n, bad


@njit(cache=True)
def admit(clk, si, sf, sp, cnt, slot, arb, t, payload, length):
    """The admission checks of one decoded input frame (see ``Engine._admit``): ADMIT (its
    slot's last-frame and presence records updated, ``decoded`` counted), REJECT (counted)
    or JUMP (it confirms a clock step: nothing changed; the engine restarts the estimators
    and admits it again). ``sp`` holds each slot's last payload (for duplicates)."""
    if not t - t == 0.0:  # nan or infinite
        cnt[N_BAD_TIMESTAMP] += 1
        return REJECT
    sender = si[slot, I_SENDER]
    change = False
    if sender != arb:
        sa = arb & 0xFF
        pin = si[slot, I_PIN]
        if pin >= 0 and pin != sa:
            cnt[N_FOREIGN] += 1
            return REJECT
        if sender >= 0 and sender & 0xFF != sa:
            last_rx = sf[slot, F_LAST_T]
            if last_rx - clk[C_TOL_BACK] <= t < last_rx + sf[slot, F_STALE]:
                cnt[N_FOREIGN] += 1  # the usual sender is live
                return REJECT
            change = True
        # else the first sender heard, or the same one with another priority
    last = clk[C_LAST_T]
    if (t > last + clk[C_GAP] and last > -np.inf) or t < last - clk[C_TOL_BACK]:
        if clk[C_HAS_OUT] != 0.0 and abs(t - clk[C_OUT_T]) <= clk[C_AGREE]:
            return JUMP
        clk[C_OUT_T] = t
        clk[C_OUT_LAST] = last
        clk[C_HAS_OUT] = 1.0
        cnt[N_OUTLIER] += 1
        return REJECT
    d = t - sf[slot, F_LAST_T]
    if 0.0 <= d < sf[slot, F_MIN_INTERVAL]:
        if d < 1e-3 and payload == sp[slot] and length == si[slot, I_LAST_LEN]:
            cnt[N_DUPLICATE] += 1
        else:
            cnt[N_BURST] += 1
        return REJECT
    # used: the clock, the sender, the last frame and the presence move on
    if t < last:
        cnt[N_OUT_OF_ORDER] += 1
    else:
        clk[C_LAST_T] = t
        if clk[C_HAS_OUT] != 0.0 and t > clk[C_OUT_LAST] + clk[C_FORGET]:
            clk[C_HAS_OUT] = 0.0
    if change:
        cnt[N_SENDER_CHANGES] += 1
    si[slot, I_SENDER] = arb
    sf[slot, F_LAST_T] = t
    sp[slot] = payload
    si[slot, I_LAST_LEN] = length
    cnt[N_DECODED] += 1
    n = sf[slot, F_FRAMES]
    if n > 0.0:
        gap = t - sf[slot, F_LAST]
        if gap > sf[slot, F_LONGEST]:
            sf[slot, F_LONGEST] = gap
            sf[slot, F_LONGEST_AT] = sf[slot, F_LAST]
        if gap > sf[slot, F_STALE]:
            sf[slot, F_STALE_SUM] += gap - sf[slot, F_STALE]
    else:
        sf[slot, F_FIRST] = t
    sf[slot, F_FRAMES] = n + 1.0
    sf[slot, F_LAST] = t
    return ADMIT


@njit(cache=True)
def _raw(payload, fi, slot, f):
    """Raw value of field ``f`` of a slot's little-endian payload, and whether it is valid
    (False above the valid range: not available or error)."""
    raw = np.int64(payload >> np.uint64(fi[slot, f, 0])) & fi[slot, f, 1]
    return raw, raw <= fi[slot, f, 2]


@njit(cache=True)
def count_na(payload, fi, si, slot):
    """How many of the fields the estimators use are not available (or error) in a slot's
    payload (``na_values``)."""
    used = si[slot, I_USED]
    n = 0
    for f in range(si[slot, I_NFIELDS]):
        if used >> f & 1 and not _raw(payload, fi, slot, f)[1]:
            n += 1
    return n


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def ingest(kind, states, prm, g, m, active, clk, si, sf, sp, cnt, fi, ff, wr, wf, ws,
           t_in, arb_in, len_in, pay_in, k0, poll_at, idle_s):
    """Process the ordinary 29-bit data frames ``k0, k0+1, ...`` of the input arrays (time
    stamp, identifier, data length, little-endian payload) until one needs the engine's
    Python or the caller's attention. Returns ``(k, why)``: see DONE, PYTHON, TIME_JUMP,
    DIVERGED, POLL, IDLE.

    ``fi`` [slot, field, (shift, mask, valid_max)] and ``ff`` [slot, field, (scale,
    offset)] are the field tables; ``wr`` [wheel, (slot, field)] the wheel-speed routes,
    ``wf`` [wheel] the brake controller's radius, ``ws`` [wheel, (omega, its time)]. After
    a frame at ``t`` with ``t >= poll_at`` or ``t < poll_at - POLL_CLOCK_BACK_S`` the call
    returns POLL (the engine's poll has frames due); before a frame that comes more than
    ``idle_s`` after the newest time stamp used, IDLE (the daemon would have polled in
    between)."""
    n_slots = si.shape[0]
    n_wheels = states.shape[0]
    k = k0
    n = t_in.shape[0]
    while k < n:
        t = t_in[k]
        if k > k0 and t > clk[C_LAST_T] + idle_s:
            return k, IDLE
        if clk[C_WAITING] != 0.0:
            return k, PYTHON
        arb = np.int64(arb_in[k])
        key = arb & 0x03FFFF00
        slot = -1
        for j in range(n_slots):
            if si[j, I_KEY] == key:
                slot = j
                break
        length = np.int64(len_in[k])
        if slot < 0 or si[slot, I_ROLE] == ROLE_PYTHON or length < si[slot, I_LEN]:
            return k, PYTHON
        payload = pay_in[k]
        cnt[N_FRAMES] += 1
        verdict = admit(clk, si, sf, sp, cnt, slot, arb, t, payload, length)
        if verdict == JUMP:
            cnt[N_FRAMES] -= 1  # the engine takes it from here
            return k, TIME_JUMP
        k += 1
        role = -1
        if verdict == ADMIT:
            role = si[slot, I_ROLE]
            cnt[N_NA] += count_na(payload, fi, si, slot)
        step = False
        if role == ROLE_WHEELS:
            m[:, :] = np.nan
            for i in range(n_wheels):
                if wr[i, 0] != slot:
                    continue
                f = wr[i, 1]
                raw, ok = _raw(payload, fi, slot, f)
                if ok:
                    w = (raw * ff[slot, f, 0] + ff[slot, f, 1]) / wf[i]
                    ws[i, 0] = w
                    ws[i, 1] = t
                    m[1, i] = w
                    step = True
        elif role > ROLE_WHEELS:  # a single value: speed, torque or gear
            raw, ok = _raw(payload, fi, slot, 0)
            if ok:
                x = raw * ff[slot, 0, 0] + ff[slot, 0, 1]
                if role == ROLE_SPEED:
                    clk[C_V] = x
                    clk[C_T_V] = t
                    m[:, :] = np.nan
                    m[0, :] = x
                    step = True
                elif role == ROLE_TORQUE:
                    f = si[slot, I_AUX]
                    if f >= 0:
                        fr, fr_ok = _raw(payload, fi, slot, f)
                        if fr_ok:
                            x += fr * ff[slot, f, 0] + ff[slot, f, 1]
                    clk[C_PCT] = x
                    clk[C_T_PCT] = t
                    u = x * clk[C_K_TORQUE] * clk[C_GEAR]
                    if u == u:
                        m[:, :] = np.nan
                        m[2, :] = u
                        step = True
                elif x > 0:  # ROLE_GEAR
                    clk[C_GEAR] = x
                    clk[C_T_GEAR] = t
        if step:
            stepped, bad = step_rows(kind, states, prm, g, t, m, active)
            cnt[N_SAMPLES] += stepped
            if bad:
                return k, DIVERGED
        if t >= poll_at or t < poll_at - clk[C_POLL_BACK]:
            return k, POLL
    return k, DONE
