"""The fault classes, each a function that runs the real daemon and returns its outcome.

The tests (``test_*.py`` here) assert on these outcomes; ``print_table.py`` prints them.
Every function is deterministic in what it injects (seeded), not in thread timing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import redirect_stderr
from pathlib import Path

import can

from tirevs.daemon.run import run_service
from tirevs.engine.checkpoint import (
    CheckpointError,
    WheelCheckpoint,
    read_checkpoint,
    write_checkpoint,
)
from tirevs.engine.engine import Engine

from . import faultbus
from .harness import (
    HRW_BYTES,
    INPUTS,
    OUR_SA,
    PGN_CCVS1,
    PGN_EEC1,
    PGN_ETC2,
    PGN_HRW,
    FaultRun,
    Outcome,
    Tx,
    Window,
    make_config,
    new_channel,
    pgn_of,
)

#: the daemon's input PGNs (HRW, EBC2, CCVS1, VDS, EEC1, ETC2)
INPUT_PGNS = (0xFE6E, 0xFEBF, 0xFEF1, 0xFEE8, 0xF004, 0xF005)
FOREIGN_SA = 0x99  #: a node that is not on the simulated truck
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
_CK = [WheelCheckpoint(0x10, 40.0, 8.0, 0.5, 0.01, 2),
       WheelCheckpoint(0x11, 40.0, 8.0, 0.5, 0.01, 2)]


class Lines(list):
    """Captured log lines; ``arrived`` is set at each new one (any thread may wait on it)."""

    def __init__(self) -> None:
        super().__init__()
        self.arrived = threading.Event()


@contextlib.contextmanager
def captured(level: int = logging.WARNING, logger: str = "tirevs",
             contains: str = "") -> Iterator[Lines]:
    """The messages ``logger`` logs at ``level`` or above within the block (the logger's
    level lowered to ``level`` meanwhile, so that INFO lines can be seen too)."""
    lines = Lines()

    class Capture(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if contains in record.getMessage():
                lines.append(record.getMessage())
                lines.arrived.set()

    log_ = logging.getLogger(logger)
    handler, old = Capture(level), log_.level
    log_.addHandler(handler)
    if old == logging.NOTSET or old > level:
        log_.setLevel(level)
    try:
        yield lines
    finally:
        log_.removeHandler(handler)
        log_.setLevel(old)


def _msg(t: float, arb: int, data: bytes, **flags) -> can.Message:
    flags.setdefault("is_extended_id", True)
    return can.Message(timestamp=t, arbitration_id=arb, data=data, **flags)


def _with_sa(arb: int, sa: int) -> int:
    return arb & ~0xFF | sa


# ---------------------------------------------------------------------------------- frames
#: bad variants of an HRW frame: name -> (make(t, id, data), replaces the clean frame)
BAD_KINDS: dict[str, tuple[Callable[[float, int, bytes], can.Message], bool]] = {
    "short DLC (4 bytes)": (lambda t, a, d: _msg(t, a, d[:4]), False),
    "DLC 0": (lambda t, a, d: _msg(t, a, b""), False),
    "remote frame": (lambda t, a, d: _msg(t, a, b"", is_remote_frame=True, dlc=8), False),
    "CAN FD frame": (lambda t, a, d: _msg(t, a, d, is_fd=True), False),
    "CAN FD frame, 64 bytes": (lambda t, a, d: _msg(t, a, d * 8, is_fd=True), False),
    "error frame": (lambda t, a, d: _msg(t, a, d, is_error_frame=True), False),
    "11-bit identifier": (lambda t, a, d: _msg(t, 0x6E, d, is_extended_id=False), False),
    "duplicate": (lambda t, a, d: _msg(t, a, d), False),
    # these take the place of a clean frame (sent beside it, they would be a burst)
    "not-available bytes": (lambda t, a, d: _msg(t, a, b"\xff" * 8), True),
    "error bytes": (lambda t, a, d: _msg(t, a, b"\x00\xfe" * 4), True),
    "long DLC (12 bytes, classic CAN)": (lambda t, a, d: _msg(t, a, d + b"\x00" * 4), True),
}
#: what the daemon should count for each kind that reaches it (its bus filters pass only
#: 29-bit identifiers of its inputs, so the 11-bit frame is never received)
EXPECTED_REJECTS = {"SHORT_DLC": ("short DLC (4 bytes)", "DLC 0"),
                    "REMOTE_FRAME": ("remote frame",),
                    "FD_FRAME": ("CAN FD frame", "CAN FD frame, 64 bytes"),
                    "ERROR_FRAME": ("error frame",), "DUPLICATE": ("duplicate",)}


def bad_frames(period_s: float = 0.2, start_s: float = 8.0, end_s: float = 18.0,
               duration_s: float = 32.0) -> Outcome:
    """Every ``period_s`` of ``[start_s, end_s)``, at an HRW frame of the drive, each kind of
    :data:`BAD_KINDS` in turn (those that replace the clean frame one per instant, the
    others beside it); and from 22 s to 24 s, out-of-range but well-formed values: HRW
    rear-left at 250 km/h (the largest valid raw value) and CCVS1 at 0 while the truck
    drives at 50 km/h."""
    counts = {k: 0 for k in BAD_KINDS}
    replacing = [k for k, (_, r) in BAD_KINDS.items() if r]
    nxt = [start_s, 0]
    oor = (22.0, 24.0)

    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        out = [run.clean(t, arb, data)]
        pgn = pgn_of(arb)
        if pgn == PGN_HRW and start_s <= t < end_s and t >= nxt[0]:
            nxt[0] += period_s
            name = replacing[nxt[1] % len(replacing)]
            nxt[1] += 1
            out[0] = Tx(BAD_KINDS[name][0](t, arb, data))
            counts[name] += 1
            first = bytes(out[0].msg.data)  # a duplicate repeats what was sent
            for name, (make, replaces) in BAD_KINDS.items():
                if not replaces:
                    out.append(Tx(make(t, arb, first if name == "duplicate" else data)))
                    counts[name] += 1
        if oor[0] <= t < oor[1] and pgn == PGN_HRW:
            d = bytearray(data)
            d[HRW_BYTES["HRW.rear_left"]] = (0xFAFF).to_bytes(2, "little")
            out = [Tx(_msg(t, arb, bytes(d)), ("HRW.rear_right",))]
        if oor[0] <= t < oor[1] and pgn == PGN_CCVS1:
            d = bytearray(data)
            d[1:3] = b"\x00\x00"  # SPN 84 wheel-based vehicle speed 0 km/h
            out = [Tx(_msg(t, arb, bytes(d)))]
        return out

    run = FaultRun("bad frames", "", duration_s=duration_s, transform=transform,
                   windows=[Window("malformed frames", start_s, end_s),
                            Window("out-of-range values", *oor, settle_s=3.0)])
    out = run.run()
    out.injected = (f"{sum(counts.values())} bad frames of {len(counts)} kinds in "
                    f"{end_s - start_s:g} s; {oor[1] - oor[0]:g} s of out-of-range values")
    out.counts = counts
    return out


# ------------------------------------------------------------------------------ time stamps
def stray_time_stamps(duration_s: float = 30.0) -> Outcome:
    """Single frames with bad time stamps among clean ones: nan, +inf, -inf (20 of each,
    6-8 s); adjacent HRW frames swapped (10-12 s, 20 ms back); one HRW frame stamped a
    million seconds ahead (15 s) and one a thousand seconds back (20 s)."""
    bad = {"nan": math.nan, "+inf": math.inf, "-inf": -math.inf}
    sent = {k: 0 for k in bad}
    held: list[Tx] = []
    jumps = {15.0: 1.0e6, 20.0: -1000.0}
    done: set[float] = set()

    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        out = [run.clean(t, arb, data)]
        pgn = pgn_of(arb)
        if pgn == PGN_HRW and 6.0 <= t < 8.0:
            for name, value in bad.items():
                if sent[name] < 20:
                    out.append(Tx(_msg(value, arb, data)))
                    sent[name] += 1
        if pgn == PGN_HRW and 10.0 <= t < 12.0:
            if held:  # send this one first, then the one held back from before
                out.append(held.pop())
            else:
                held.append(out.pop())
        for at, jump in jumps.items():
            if pgn == PGN_HRW and t >= at and at not in done:
                done.add(at)
                out.append(Tx(_msg(t + jump, arb, data)))
        return out

    run = FaultRun("time stamps: stray", "", duration_s=duration_s, transform=transform,
                   windows=[Window("nan/inf stamps", 6.0, 8.0),
                            Window("reordered HRW", 10.0, 12.0),
                            Window("one frame +1e6 s", 15.0, 15.1, settle_s=3.0),
                            Window("one frame -1000 s", 20.0, 20.1, settle_s=3.0)])
    out = run.run()
    out.injected = (f"{sum(sent.values())} frames stamped nan/+inf/-inf, 2 s of swapped HRW "
                    "frames, one frame +1e6 s, one -1000 s")
    return out


def clock_step(step_s: float, at_s: float = 12.0, duration_s: float = 30.0) -> Outcome:
    """Every sender's clock steps by ``step_s`` at ``at_s`` and stays there (a gateway
    restarted, NTP or GNSS setting the clock)."""
    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        if t < at_s:
            return None
        tx = run.clean(t, arb, data)
        tx.msg.timestamp = t + step_s
        return [tx]

    label = f"clock steps {'back' if step_s < 0 else 'forward'} {abs(step_s):g} s"
    run = FaultRun(f"time stamps: {label}", f"all frames from {at_s:g} s on "
                   f"{step_s:+g} s", duration_s=duration_s, transform=transform,
                   windows=[Window(label, at_s, at_s + 0.1, settle_s=3.0)],
                   time_offsets=(0.0, step_s))
    return run.run()


# ------------------------------------------------------------------------------------ fuzz
def random_frame(rng: random.Random, t: float, *, input_ids: bool) -> can.Message:
    """A random frame: any 29-bit or 11-bit identifier (or an input PGN from any sender),
    any length, sometimes remote, error or CAN FD. Never from our source address: another
    node sending as 0x33 is an address conflict, which address claiming handles
    (tests/test_j1939.py)."""
    if input_ids:
        sa = rng.choice([s for s in range(256) if s != OUR_SA])
        arb = rng.randrange(8) << 26 | rng.choice(INPUT_PGNS) << 8 | sa
        extended = True
    elif rng.random() < 0.1:
        arb, extended = rng.randrange(0x800), False
    else:
        arb, extended = rng.randrange(1 << 29), True
        if arb & 0xFF == OUR_SA:
            arb ^= 0x01
    kind = rng.random()
    if kind < 0.05:
        return _msg(t, arb, b"", is_extended_id=extended, is_remote_frame=True,
                    dlc=rng.randrange(9))
    if kind < 0.07:
        return _msg(t, arb, rng.randbytes(8), is_extended_id=extended, is_error_frame=True)
    if kind < 0.10:
        return _msg(t, arb, rng.randbytes(rng.choice((12, 16, 20, 24, 32, 48, 64))),
                    is_extended_id=extended, is_fd=True)
    return _msg(t, arb, rng.randbytes(rng.randrange(9)), is_extended_id=extended)


def fuzz(seed: int = 1, rate_hz: float = 200.0, input_rate_hz: float = 20.0,
         duration_s: float = 40.0, input_window: tuple[float, float] = (15.0, 25.0)) -> Outcome:
    """Random frames at ``rate_hz`` (simulated time) for the whole drive, and random
    payloads under the identifiers of our inputs at ``input_rate_hz`` over
    ``input_window``: decoded as real data, they are the worst the bus can do."""
    rng = random.Random(seed)
    stats = {"random": 0, "input ids": 0}
    acc = [0.0, 0.0]
    last = [0.0]

    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        out = [run.clean(t, arb, data)]
        dt, last[0] = t - last[0], t
        acc[0] += dt * rate_hz
        while acc[0] >= 1.0:
            acc[0] -= 1.0
            out.append(Tx(random_frame(rng, t, input_ids=False)))
            stats["random"] += 1
        if input_window[0] <= t < input_window[1]:
            acc[1] += dt * input_rate_hz
            while acc[1] >= 1.0:
                acc[1] -= 1.0
                out.append(Tx(random_frame(rng, t, input_ids=True)))
                stats["input ids"] += 1
        return out

    run = FaultRun("random fuzz", "", duration_s=duration_s, transform=transform,
                   windows=[Window("fuzz on input ids", *input_window, settle_s=3.0)])
    out = run.run()
    out.injected = (f"{stats['random']} random frames ({rate_hz:g}/s, {duration_s:g} s) + "
                    f"{stats['input ids']} with input ids ({input_window[1] - input_window[0]:g}"
                    f" s), seed {seed}")
    return out


def burst(frames_per_burst: int = 20000, burst_s: float = 1.0,
          starts: tuple[float, ...] = (8.0, 15.0), duration_s: float = 26.0) -> Outcome:
    """Bursts of ``frames_per_burst`` frames within ``burst_s`` of real time (20,000/s is
    about three times what a 1 Mbit/s bus carries): a babbling node repeating our input
    PGNs under its own address (half of them) and other identifiers (the other half).
    ``out.counts["sent_per_s"]``: the rate the sender reached (all in one interpreter)."""
    rng = random.Random(2)
    windows = [Window(f"burst at {s:g} s", s, s + burst_s, realtime=True) for s in starts]
    sent = {w.label: 0 for w in windows}
    span = {w.label: [math.inf, -math.inf] for w in windows}  # wall time of first, last
    last_t = [0.0]
    latest: dict[int, bytes] = {}

    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        out = [run.clean(t, arb, data)]
        if pgn_of(arb) in INPUT_PGNS:
            latest[arb] = data
        dt, last_t[0] = t - last_t[0], t
        w = next((w for w in windows if w.start_s <= t < w.end_s), None)
        if w is None or not latest:
            return out
        k = int(round(frames_per_burst / burst_s * dt))
        ids = list(latest)
        for i in range(k):
            if i % 2 == 0:
                a = ids[i // 2 % len(ids)]
                out.append(Tx(_msg(t, _with_sa(a, FOREIGN_SA), latest[a])))
            else:
                out.append(Tx(_msg(t, rng.randrange(1 << 29) & ~0xFF | 0x42, rng.randbytes(8))))
        sent[w.label] += k
        now = time.monotonic()
        span[w.label][0] = min(span[w.label][0], now)
        span[w.label][1] = max(span[w.label][1], now)
        return out

    run = FaultRun("burst", "", duration_s=duration_s, transform=transform, windows=windows)
    out = run.run()
    rates = [sent[k] / max(b - a, 1e-3) for k, (a, b) in span.items()]
    total = sum(sent.values())
    out.counts = {"sent": total, "sent_per_s": min(rates)}
    out.injected = (f"{total} frames in {len(starts)} bursts of {burst_s:g} s "
                    f"({frames_per_burst / burst_s:,.0f}/s offered, {min(rates):,.0f}/s sent)")
    return out


# --------------------------------------------------------------------------- missing inputs
#: (label, inputs taken away, wheels affected)
MISSING = (("HRW rear-left field not available", ("HRW.rear_left",), (0x10,)),
           ("CCVS1 stops", ("CCVS1",), None),
           ("EEC1 stops", ("EEC1",), None),
           ("ETC2 stops", ("ETC2",), None))


def missing_inputs(gap_s: float = 3.0, every_s: float = 7.0, first_s: float = 6.0,
                   silence_s: float = 2.0) -> list[Outcome]:
    """Each input of :data:`MISSING` stops for ``gap_s`` in turn, then every input at once
    for ``silence_s`` of real time (the bus falls silent)."""
    windows = []
    for i, (label, keys, wheels) in enumerate(MISSING):
        a = first_s + i * every_s
        windows.append(Window(label, a, a + gap_s, wheels=wheels, inputs=keys))
    a = first_s + len(MISSING) * every_s
    windows.append(Window("all inputs silent", a, a + silence_s, realtime=True,
                          inputs=tuple(INPUTS)))
    duration = a + silence_s + 6.0

    def transform(run: FaultRun, t: float, arb: int, data: bytes):
        pgn = pgn_of(arb)
        for w in windows:
            if not w.start_s <= t < w.end_s:
                continue
            if w.label == "all inputs silent":
                return []
            if "HRW.rear_left" in w.inputs and pgn == PGN_HRW:
                d = bytearray(data)
                d[HRW_BYTES["HRW.rear_left"]] = b"\xff\xff"
                return [Tx(_msg(t, arb, bytes(d)), ("HRW.rear_right",))]
            for key, p in (("CCVS1", PGN_CCVS1), ("EEC1", PGN_EEC1), ("ETC2", PGN_ETC2)):
                if key in w.inputs and pgn == p:
                    return []
        return None

    run = FaultRun("missing inputs", "", duration_s=duration, transform=transform,
                   windows=windows)
    out = run.run()
    rows = []
    for w, res in zip(windows, out.windows):
        row = dataclasses.replace(out, fault=f"missing input: {w.label}",
                                  injected=f"{w.end_s - w.start_s:g} s at {w.start_s:g} s",
                                  windows=[res])
        rows.append(row)
    return rows


def stale_bound_s(keys: tuple[str, ...]) -> float:
    """How long after its last valid frame an input must show as stale: its stale bound,
    one estimate period, and the observer's tick (``test_service``'s bound)."""
    return max(INPUTS[k][1] for k in keys) + 0.1 + 0.05


# ------------------------------------------------------------------------------ bus faults
def bus_faults() -> Outcome:
    """On a bus the daemon opens itself (:mod:`faults.faultbus`): send fails with ENOBUFS
    for 1.5 s of real time (8-9.5 s); one receive error (13 s); the interface is gone for
    2 s (16-18 s: receive fails with ENETDOWN, send with ENOBUFS, the channel cannot be
    opened). ``out.counts``: buses opened, opens refused, reports while send failed."""
    channel = new_channel()
    with faultbus.installed(channel) as faults:
        def arm(**changes):
            def action(run: FaultRun) -> None:
                for k, v in changes.items():
                    setattr(faults, k, v)
            return action

        run = FaultRun(
            "bus faults", "", duration_s=30.0, config=make_config(channel),
            # from 7.5 s: estimates made just before the fault may be sent just after it
            windows=[Window("send ENOBUFS", 7.5, 9.5, realtime=True, realtime_after_s=1.0),
                     Window("one receive error", 13.0, 13.05, settle_s=1.0),
                     Window("interface gone", 15.5, 18.0, realtime=True, settle_s=4.0,
                            realtime_after_s=2.0)],
            actions=[(8.0, arm(send_fails=True)), (9.5, arm(send_fails=False)),
                     (13.0, arm(recv_exception=can.CanOperationError("Error receiving: "
                                                                     "[Errno 5] I/O error"))),
                     (16.0, arm(down=True)), (18.0, arm(down=False))])
        out = run.run()
        out.notes.append(f"bus opened {faults.opened} times, {faults.open_refused} opens "
                         "refused while down")
        # the observer was not blocked: it went on reporting through the send failures
        during = [t for t, loc, *_ in run.reports if 8.0 <= t < 9.5 and loc == 0x10]
        out.notes.append(f"reports while send failed: {len(during)} in 1.5 s")
        out.counts = {"opened": faults.opened, "open_refused": faults.open_refused,
                      "reports_while_send_failed": len(during)}
    out.injected = "1.5 s ENOBUFS on send, 1 receive error, 2 s interface gone"
    return out


def notifier_exception(timeout_s: float = 20.0) -> tuple[int, float, list[str]]:
    """``run_service`` on a bus whose ``recv`` raises a RuntimeError (not a bus error) after
    the first frames: (exit code, seconds until it returned, its error log lines)."""
    channel = new_channel()
    stop = threading.Event()
    try:
        with captured(logging.ERROR) as lines, faultbus.installed(channel) as faults:
            truck = can.interfaces.virtual.VirtualBus(channel=channel)
            armed: list[float] = []

            def drive() -> None:
                t0 = time.monotonic()
                while not stop.is_set():
                    truck.send(_msg(time.time(), 0xCFE6E0B, bytes(8)))
                    if not armed and time.monotonic() - t0 > 0.5:
                        armed.append(time.monotonic())
                        faults.recv_exception = RuntimeError("bug in the CAN driver")
                    stop.wait(0.02)

            th = threading.Thread(target=drive, daemon=True)
            th.start()
            rc = run_service(make_config(channel), duration_s=timeout_s)
            took = time.monotonic() - armed[0] if armed else math.inf
            stop.set()
            th.join(5.0)
            truck.shutdown()
    finally:
        stop.set()
    return rc, took, lines


# ---------------------------------------------------------------------------------- restart
@dataclasses.dataclass
class RestartResult:
    before: Outcome
    resumed: Outcome
    fresh: Outcome
    checkpoint_temp_degc: dict[int, float]
    resumed_temp_degc: dict[int, float]
    fresh_temp_degc: dict[int, float]
    log: list[str]


def _first_valid_temps(run: FaultRun) -> dict[int, float]:
    out: dict[int, float] = {}
    for _, loc, valid, _, x in run.reports:
        if valid and loc not in out:
            out[loc] = x[2]
    return out


def restart(folder: Path, split_s: float = 25.0, down_s: float = 2.0,
            after_s: float = 12.0) -> RestartResult:
    """A drive of ``split_s`` with checkpoints, a stop (what SIGTERM does), ``down_s``
    without a daemon, then the same drive on with a new daemon that resumes from the
    checkpoint, and for comparison one that starts without."""
    ck = folder / "checkpoint.json"
    with captured(logging.INFO, "tirevs.daemon.service") as lines:
        before = FaultRun("restart: before", "", duration_s=split_s,
                          service={"checkpoint_file": str(ck),
                                   "checkpoint_period_s": 0.2}).run()
        wheels = read_checkpoint(ck, fp=_fingerprint(), now_wall_s=time.time(),
                                 max_age_s=3600.0)
        ck_temp = {w.location: w.temperature_degc for w in wheels}
        resumed_run = FaultRun("restart with checkpoint", "", duration_s=after_s,
                               scenario_start_s=split_s + down_s,
                               service={"checkpoint_file": str(ck),
                                        "checkpoint_period_s": 0.2})
        resumed = resumed_run.run()
        fresh_run = FaultRun("restart without checkpoint", "", duration_s=after_s,
                             scenario_start_s=split_s + down_s)
        fresh = fresh_run.run()
    return RestartResult(before, resumed, fresh, ck_temp, _first_valid_temps(resumed_run),
                         _first_valid_temps(fresh_run), lines)


def _fingerprint() -> str:
    return Engine(make_config("fp")).fingerprint


def bad_checkpoints(folder: Path) -> dict[str, list[str]]:
    """Start a daemon on each kind of unusable checkpoint; the warning lines of each."""
    fp = _fingerprint()
    now = time.time()
    cases: dict[str, Callable[[Path], None]] = {
        "corrupt": lambda p: p.write_bytes(b'{"version": 1, "fingerprint": '),
        "empty": lambda p: p.write_bytes(b""),
        "not JSON": lambda p: p.write_bytes(bytes(range(256))),
        "another estimator": lambda p: write_checkpoint(p, _CK, wall_time_s=now, fp="0" * 16),
        "too old": lambda p: write_checkpoint(p, _CK, wall_time_s=now - 7200.0, fp=fp),
        "from the future": lambda p: write_checkpoint(p, _CK, wall_time_s=now + 7200.0, fp=fp),
        "other version": lambda p: p.write_text('{"version": 99}'),
    }
    out: dict[str, list[str]] = {}
    for name, make in cases.items():
        path = folder / f"{name.replace(' ', '-')}.json"
        make(path)
        with captured(logging.WARNING) as lines:
            o = FaultRun(f"checkpoint {name}", "", duration_s=4.0, startup_s=2.0,
                         service={"checkpoint_file": str(path),
                                  "checkpoint_period_s": 0.2}).run()
        out[name] = lines
        out[name + ": outcome"] = [o.summary()]
        out[name + ": rewritten"] = [str(_readable(path, fp))]
    return out


def _readable(path: Path, fp: str) -> bool:
    try:
        read_checkpoint(path, fp=fp, now_wall_s=time.time(), max_age_s=3600.0)
    except CheckpointError:
        return False
    return True




# ---------------------------------------------------------------------------------- signals
@dataclasses.dataclass
class SignalResult:
    sigterm_rc: int
    sigterm_exit_s: float  #: from SIGTERM to the process' exit
    sigterm_checkpoint_fresh: bool  #: the checkpoint was rewritten at shutdown
    sigterm_log: str
    kills: int
    kills_intact: int  #: kills after which the checkpoint was still readable and valid
    leftover_temp_files: int
    resumed_after_kill: bool


def _child(checkpoint: Path, period_s: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HERE / "daemon_child.py"), str(checkpoint),
                             str(period_s)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_ready(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    line = proc.stdout.readline()  # the child prints "ready" or exits
    if line.strip() != "ready":
        proc.kill()
        _, err = proc.communicate(timeout=timeout_s)
        raise RuntimeError(f"daemon child did not start: {err[-2000:]}")


def signals(folder: Path, kills: int = 3, seed: int = 3) -> SignalResult:
    """The daemon as a process: SIGTERM (exit 0, the last checkpoint written), then
    ``kills`` times SIGKILL at a random moment while it checkpoints every 10 ms (the
    previous checkpoint must survive each; each restart resumes from it)."""
    rng = random.Random(seed)
    ck = folder / "checkpoint.json"
    fp = _fingerprint()
    proc = _child(ck, 0.5)
    try:
        _wait_ready(proc)
        before = ck.stat().st_mtime_ns
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20.0)
        exit_s = time.monotonic() - t0
        term_rc = proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    fresh = ck.stat().st_mtime_ns > before and _readable(ck, fp)
    term_log = next((line for line in err.splitlines() if "checkpoint of" in line), "")
    intact = 0
    resumed = True
    for _ in range(kills):
        proc = _child(ck, 0.01)
        try:
            _wait_ready(proc)
            time.sleep(rng.uniform(0.0, 0.3))  # a random moment, not a synchronisation
            proc.send_signal(signal.SIGKILL)
            _, err = proc.communicate(timeout=20.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        resumed = resumed and "resumed 2 wheel(s)" in err
        intact += _readable(ck, fp)
    leftovers = len([f for f in folder.iterdir() if f.name.endswith(".tmp")])
    return SignalResult(term_rc, exit_s, fresh, term_log, kills, intact, leftovers, resumed)


# ----------------------------------------------------------------------------------- reload
@dataclasses.dataclass
class ReloadResult:
    outcome: Outcome
    rate_before_hz: float  #: TIREVS_EST per wheel per second before the reload
    rate_after_hz: float
    rate_after_bad_hz: float  #: after a reload of an invalid file (the running one kept)
    under_fraction: float  #: the running warning threshold at the end
    channel_kept: bool
    log: list[str]


def _config_file(path: Path, channel: str, **changes) -> Path:
    """A service configuration for ``channel`` with absolute paths, and ``changes`` as
    ``{"section": {key: value}}``."""
    import yaml

    doc = yaml.safe_load((ROOT / "configs" / "paper-truck-virtual.yaml").read_text())
    doc["dbc"] = {"inputs": [str(ROOT / "dbc" / "tirevs-inputs.dbc")],
                  "outputs": [str(ROOT / "dbc" / "tirevs-outputs.dbc")],
                  "context": [str(ROOT / "dbc" / "tirevs-context.dbc")]}
    doc["truck"] = str(ROOT / "configs" / "paper-truck.yaml")
    doc["bus"] = {"interface": "virtual", "channel": channel,
                  "kwargs": {"preserve_timestamps": True}}
    doc["output"]["tire_period_s"] = 2.0
    for section, values in changes.items():
        if isinstance(values, dict):
            doc[section] = {**doc.get(section, {}), **values}
        else:
            doc[section] = values
    path.write_text(yaml.safe_dump(doc))
    return path


def reload(folder: Path) -> ReloadResult:
    """SIGHUP twice while driving: at 10 s with a file that halves the estimate rate,
    raises the warning threshold, and also changes the bus channel and a wheel's brake
    radius (not reloadable); at 16 s with a file that is not valid YAML."""
    from tirevs.config import load_service_config
    from tirevs.daemon.run import install_signal_handlers

    channel = new_channel()
    path = _config_file(folder / "tirevs.yaml", channel)
    cfg = load_service_config(path)
    previous: dict = {}

    def on_service(svc) -> None:
        previous.update(install_signal_handlers(svc))

    def sighup(done: str) -> None:
        """Send SIGHUP, then hold the drive until the daemon has logged ``done`` (so that the
        next change of the file cannot overtake a reload that a busy machine delays)."""
        n = sum(done in line for line in lines)
        lines.arrived.clear()
        os.kill(os.getpid(), signal.SIGHUP)
        deadline = time.monotonic() + 10.0
        while sum(done in line for line in lines) == n and time.monotonic() < deadline:
            lines.arrived.wait(0.5)
            lines.arrived.clear()

    def change(run: FaultRun) -> None:
        wheels = [dict(w) for w in __import__("yaml").safe_load(path.read_text())["wheels"]]
        wheels[0]["brake_radius_m"] = 0.47
        _config_file(path, channel, output={"estimate_rate_hz": 5.0},
                     warning={"under_fraction": 0.25}, wheels=wheels,
                     bus={"interface": "virtual", "channel": "elsewhere",
                          "kwargs": {"preserve_timestamps": True}})
        sighup("not reloaded")

    def break_it(run: FaultRun) -> None:
        path.write_text("output: {estimate_rate_hz: [\n")
        sighup("is kept")

    run = FaultRun("SIGHUP reload", "", duration_s=22.0, config=cfg, on_service=on_service,
                   actions=[(10.0, change), (16.0, break_it)],
                   periods=[(0.0, 0.1), (10.0, 0.2)],
                   windows=[Window("reload", 10.0, 10.5, settle_s=0.5),
                            Window("bad reload", 16.0, 16.5, settle_s=0.5)])
    try:
        with captured(logging.INFO, contains="reload") as lines:
            out = run.run()
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
    svc = run.service
    times = [t for t, arb, data, _ in run.output_frames if pgn_of(arb) == 0xFF42
             and data[0] == 0x10]

    def rate(a: float, b: float) -> float:
        return sum(a <= t < b for t in times) / (b - a)

    out.injected = "SIGHUP: rate 10 -> 5 Hz, threshold 20 -> 25 %, bus and wheel changed; " \
                   "then SIGHUP with invalid YAML"
    return ReloadResult(out, rate(5.0, 10.0), rate(11.0, 16.0), rate(17.0, 21.5),
                        svc.config.warning.under_fraction, svc.config.bus.channel == channel,
                        lines)


# --------------------------------------------------------------------------- configuration
def bad_configs(folder: Path) -> list[tuple[str, int, str]]:
    """``tirevs run`` (in-process, ``tirevs.cli.main``) on invalid configurations and
    files: (case, exit code, what it printed on stderr)."""
    import re

    from tirevs.cli import main

    dbc = (ROOT / "dbc" / "tirevs-inputs.dbc").read_text()
    (folder / "no-hrw.dbc").write_text(re.sub(r"BO_ 2298375691 HRW:.*?\n\n", "", dbc,
                                              flags=re.S))
    (folder / "no-signal.dbc").write_text(re.sub(r" SG_ RearLeftWheelSpeed .*?\n", "", dbc))
    (folder / "garbage.dbc").write_text("BO_ this is not a DBC file\n")
    ch = "unused"
    cases: dict[str, dict] = {
        "service.queue_size 0": {"service": {"queue_size": 0}},
        "service.stale_multiple 1": {"service": {"stale_multiple": 1}},
        "service.health_period_s -1": {"service": {"health_period_s": -1}},
        "service.checkpoint_file relative": {"service": {"checkpoint_file": "ck.json"}},
        "service.checkpoint_period_s 0": {"service": {"checkpoint_period_s": 0}},
        "service.checkpoint_max_age_s -5": {"service": {"checkpoint_max_age_s": -5}},
        "service.checkpoint_file in no folder": {
            "service": {"checkpoint_file": str(folder / "none" / "ck.json")}},
        "service unknown key": {"service": {"queue_sise": 10}},
        "output.estimate_rate_hz text": {"output": {"estimate_rate_hz": "fast"}},
        "output.source_address 300": {"output": {"source_address": 300}},
        "warning.under_fraction 1.5": {"warning": {"under_fraction": 1.5}},
        "wheels[0].location 300": {"wheels": [{"name": "x", "location": 300,
                                               "speed_signal": "HRW.rear_left_mps"}]},
        "wheels[0].speed_signal unknown": {"wheels": [{"name": "x", "location": 16,
                                                       "speed_signal": "HRW.nowhere"}]},
        "estimator.name unknown": {"estimator": {"name": "kalman"}},
        "estimator.gains unknown": {"estimator": {"gains": {"no_such_gain": 1.0}}},
        "torque.axle_ratio 0": {"torque": {"axle_ratio": 0}},
        "dbc.inputs missing file": {"dbc": {"inputs": [str(folder / "none.dbc")]}},
        "DBC without HRW": {"dbc": {"inputs": [str(folder / "no-hrw.dbc")]}},
        "DBC without a signal": {"dbc": {"inputs": [str(folder / "no-signal.dbc")]}},
        "DBC unparsable": {"dbc": {"inputs": [str(folder / "garbage.dbc")]}},
        "truck missing file": {"truck": str(folder / "none.yaml")},
        "bus interface unknown": {"bus": {"interface": "no-such-interface", "channel": "x"}},
    }
    out: list[tuple[str, int, str]] = []
    for i, (name, changes) in enumerate(cases.items()):
        path = _config_file(folder / f"bad-{i}.yaml", ch, **changes)
        if name == "dbc.inputs missing file" or name.startswith("DBC"):
            pass
        out.append((name, *_cli(main, ["run", str(path), "--duration", "0.1"])))
    (folder / "not-yaml.yaml").write_text("service: [1, 2\n")
    out.append(("YAML syntax error", *_cli(main, ["run", str(folder / "not-yaml.yaml")])))
    out.append(("config file missing", *_cli(main, ["run", str(folder / "none.yaml")])))
    out.append(("log line unreadable (replay --strict)",
                *_cli(main, ["replay", str(ROOT / "tests" / "fixtures" / "malformed.log"),
                             "--strict", "-o", str(folder / "replay")])))
    return out


def _cli(main, argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with redirect_stderr(err):
        rc = main(argv)
    return rc, err.getvalue()
