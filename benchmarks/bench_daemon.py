"""What the daemon costs per frame, and what rate it sustains on the virtual bus.

Run from anywhere: ``python benchmarks/bench_daemon.py [--seconds S]``. Prints figures and
makes no assertions. ``--against TREE`` prints only (a)'s medians beside those of another
checkout (e.g. ``git worktree add --detach /tmp/old cd96b77``, the tree before the package's
restructure), the two run in turn on the same frames.

(a) Per-frame cost of the path the observer thread runs, ``Engine.on_frame`` followed by
    ``Engine.poll`` (decode, J1939 rules, estimator update for both monitored wheels,
    estimate and TIRE1/TIRE2 encoding when due), timed call by call with
    ``time.perf_counter_ns`` over a realistic input mix (HRW and EEC1 every 20 ms, CCVS1,
    ETC2 and EBC2 every 100 ms, VDS every second, seeded noise on speeds and torque). Beside
    it, in the same run and on the same frames, the naive path: cantools decoding each frame
    and cantools encoding the frames the engine sent at that instant (no estimator at all).
    Target: median <= 20 us.

(b) End-to-end on python-can's ``virtual`` interface: a sender thread offers a saturated
    1 Mbit/s J1939 bus (about 7,000 frames/s, the input PGNs at their real share of about
    131 frames/s, the rest background identifiers) to a running :class:`Service` for the
    given time, once with the service's filters (python-can applies them in user space on
    ``virtual``), once without (every frame reaches the engine), and once without filters and
    the sender flat out (the most the daemon reads with the sender competing for the same
    interpreter). Reported: frames/s offered and read, receive-queue drops (target 0), how
    long the service needed after the sender stopped to have processed everything (seen at
    the next report callback, so to within one estimate period), and the CPU time of the
    process (``time.process_time``) and of each thread (from ``/proc``, on Linux). The
    yardstick, in the same run, is the sender alone into one idle virtual bus: flat out, and
    paced at the same 7,000 frames/s with its process CPU time. All threads share one interpreter,
    so on CPython with the GIL the sender and the daemon compete for one core; the figures
    are for python-can's virtual bus in one process, not for SocketCAN, where the sender is
    another process and the kernel applies the filters.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import statistics
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import cantools

ROOT = Path(__file__).resolve().parents[1]
try:
    import tirevs  # noqa: F401
except ImportError:  # not installed: run from the source tree
    sys.path.insert(0, str(ROOT))

from tirevs.config import load_service_config
from tirevs.daemon.service import Service
from tirevs.engine.engine import Engine

CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
IN_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"),
                                    frame_id_mask=0x03FFFF00)
OUT_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"),
                                     frame_id_mask=0x03FFFF00)

#: input PGNs of the mix: message name -> period [s]
PERIODS_S = {"HRW": 0.02, "EEC1": 0.02, "CCVS1": 0.1, "ETC2": 0.1, "EBC2": 0.1, "VDS": 1.0}
#: frames/s of a saturated 1 Mbit/s bus of 29-bit, 8-byte frames (J1939.md: 6,250-7,600)
BUS_FRAMES_PER_S = 7000
SPEED_MPS = 14.0
TORQUE_PCT = 76.0  # ~152 N m on each rear wheel with the config's 2 N m per percent


def _encode(name: str, **signals: float) -> tuple[int, bytes]:
    msg = IN_DB.get_message_by_name(name)
    data = msg.encode({s.name: signals.get(s.name, 0) for s in msg.signals})
    return msg.frame_id & 0x1FFFFFFF, bytes(data)


def input_frames(duration_s: float, seed: int = 1) -> list[tuple[float, int, bytes]]:
    """(t [s], id, data) of the input mix, in time order, with seeded noise."""
    rng = random.Random(seed)
    frames = []
    for name, period in PERIODS_S.items():
        offset = rng.uniform(0, period)
        for k in range(int(duration_s / period)):
            t = offset + k * period
            kmh = SPEED_MPS * 3.6 + rng.gauss(0, 0.05)
            if name == "HRW":
                f = _encode(name, FrontLeftWheelSpeed=kmh, FrontRightWheelSpeed=kmh,
                            RearLeftWheelSpeed=kmh + rng.gauss(0, 0.02),
                            RearRightWheelSpeed=kmh + rng.gauss(0, 0.02))
            elif name == "EEC1":
                f = _encode(name, ActualEnginePercentTorque=round(TORQUE_PCT + rng.gauss(0, 1)),
                            EngineSpeed=1200 + rng.gauss(0, 5))
            elif name == "CCVS1":
                f = _encode(name, WheelBasedVehicleSpeed=kmh)
            elif name == "ETC2":
                f = _encode(name, TransActualGearRatio=1.0, TransCurrentGear=12)
            elif name == "EBC2":
                f = _encode(name, FrontAxleSpeed=kmh, RelSpeedFrontLeft=0, RelSpeedFrontRight=0,
                            RelSpeedRear1Left=0, RelSpeedRear1Right=0, RelSpeedRear2Left=0,
                            RelSpeedRear2Right=0)
            else:
                f = _encode(name, NavigationBasedVehicleSpeed=kmh, Pitch=0)
            frames.append((t, *f))
    frames.sort(key=lambda f: f[0])
    return frames


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, math.ceil(q * len(s)) - 1)]


def _summary(ns: list[int]) -> str:
    us = [v / 1000.0 for v in ns]
    return (f"median {statistics.median(us):6.2f} us  p99 {_pct(us, 0.99):7.2f} us  "
            f"mean {statistics.fmean(us):6.2f} us  max {max(us):8.1f} us")


def bench_per_frame(duration_s: float) -> None:
    cfg = load_service_config(CONFIG)
    frames = input_frames(duration_s)
    warm = Engine(cfg)  # the first run pays for imports, numba caches and allocations
    for t, arb, data in frames[: len(frames) // 4]:
        warm.on_frame(arb, data, t)
        warm.poll(t)

    engine = Engine(cfg)
    on_frame, poll, clock = engine.on_frame, engine.poll, time.perf_counter_ns
    ours: list[int] = []
    quiet: list[int] = []  # frames after which nothing was due
    sending: list[int] = []  # frames after which estimates (and TIRE1/2) went out
    outputs: list[list] = []
    for t, arb, data in frames:
        t0 = clock()
        on_frame(arb, data, t, is_extended=True, is_remote=False, is_error=False, is_fd=False)
        out = poll(t)
        dt = clock() - t0
        ours.append(dt)
        (sending if out else quiet).append(dt)
        outputs.append(out)

    # the naive path on the same frames: cantools decode, and cantools encode of the same
    # outputs (values decoded beforehand, outside the timing)
    get_in = IN_DB.get_message_by_frame_id
    to_encode = []
    for out in outputs:
        todo = []
        for f in out:
            msg = OUT_DB.get_message_by_frame_id(f.arbitration_id)
            todo.append((msg, msg.decode(f.data, decode_choices=False, scaling=False)))
        to_encode.append(todo)
    decode = engine.codec.decode
    codec_only: list[int] = []
    for t, arb, data in frames:
        t0 = clock()
        decode(arb, data, t, True)
        codec_only.append(clock() - t0)
    naive: list[int] = []
    for (t, arb, data), todo in zip(frames, to_encode):
        t0 = clock()
        get_in(arb).decode(data)
        for msg, values in todo:
            msg.encode(values, scaling=False, strict=False)
        naive.append(clock() - t0)

    st = engine.stats
    print(f"(a) per input frame, {len(frames)} frames = {duration_s:g} s of bus time, "
          f"{len(cfg.wheels)} wheels; {st.estimates_sent} estimates and {st.tire_sent} "
          f"TIRE1/TIRE2 frames sent, {st.samples} estimator samples")
    print(f"    engine.on_frame + poll   {_summary(ours)}")
    print(f"      frames with no output  {_summary(quiet)}  ({len(quiet)})")
    print(f"      frames with outputs    {_summary(sending)}  ({len(sending)})")
    print(f"    tirevs codec.decode      {_summary(codec_only)}  (the record path; the "
          "engine's compiled path decodes ordinary frames itself)")
    print(f"    cantools decode + encode {_summary(naive)}  (the naive codec, no estimator)")
    target = "met" if statistics.median(ours) <= 20_000 else "NOT met"
    print(f"    target median <= 20 us: {target}")


# ------------------------------------------------------------------------------------------


def _thread_cpu_s(thread: threading.Thread) -> float | None:
    """CPU time [s] of a thread from /proc (Linux), or None."""
    tid = getattr(thread, "native_id", None)
    try:
        with open(f"/proc/self/task/{tid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _background(rng: random.Random, n: int) -> list[can.Message]:
    """Background traffic: J1939 PGNs tirevs does not read, from various sources."""
    inputs = {IN_DB.get_message_by_name(m).frame_id & 0x03FFFF00 for m in PERIODS_S}
    out = []
    while len(out) < n:
        pgn = rng.choice([0xF003, 0xFEF2, 0xFEEE, 0xFEF5, 0xFEF6, 0xFECA, 0xFEE5, 0xF001,
                          0xFE4E, 0xFDC4, 0xFF10 + rng.randrange(32)])
        arb = (rng.choice([3, 6]) << 26) | (pgn << 8) | rng.choice([0x00, 0x03, 0x0B, 0x17, 0x21])
        if arb & 0x03FFFF00 in inputs:
            continue
        out.append(can.Message(arbitration_id=arb, is_extended_id=True,
                               data=bytes(rng.randrange(256) for _ in range(8))))
    return out


def bus_schedule(seconds: float, seed: int = 2) -> list[can.Message]:
    """One second of a saturated bus, repeated: the inputs at their rate, the rest background.

    The inputs are spread evenly over the second; messages are built once and re-sent
    (the virtual bus copies each one per receiver anyway)."""
    rng = random.Random(seed)
    inputs = []
    for t, arb, data in input_frames(1.0, seed):
        inputs.append((t, can.Message(arbitration_id=arb, is_extended_id=True, data=data)))
    n_bg = BUS_FRAMES_PER_S - len(inputs)
    bg = [(k / n_bg, m) for k, m in enumerate(_background(rng, n_bg))]
    second = [m for _, m in sorted(inputs + bg, key=lambda x: x[0])]
    return second * max(1, round(seconds))


class Sender(threading.Thread):
    """Send ``frames`` at ``rate`` frames/s (None: flat out), in batches paced by the clock."""

    def __init__(self, bus: can.BusABC, frames: list[can.Message], rate: float | None) -> None:
        super().__init__(name="bench-sender", daemon=True)
        self.bus, self.frames, self.rate = bus, frames, rate
        self.sent = 0
        self.inputs_sent = 0
        self.elapsed_s = 0.0
        self.cpu_s = 0.0

    def run(self) -> None:
        inputs = {IN_DB.get_message_by_name(m).frame_id & 0x03FFFF00 for m in PERIODS_S}
        send = self.bus.send
        batch = 70  # 10 ms of a saturated bus per wake-up
        t0 = time.perf_counter()
        c0 = time.thread_time()
        for i in range(0, len(self.frames), batch):
            if self.rate is not None:
                due = t0 + i / self.rate
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)  # pacing the offered load, not synchronisation
            for msg in self.frames[i:i + batch]:
                send(msg)
                if msg.arbitration_id & 0x03FFFF00 in inputs:
                    self.inputs_sent += 1
            self.sent += len(self.frames[i:i + batch])
        self.cpu_s = time.thread_time() - c0
        self.elapsed_s = time.perf_counter() - t0


def sender_only(seconds: float, rate: float | None) -> tuple[Sender, float]:
    """The sender alone into one idle virtual bus (where the service's bus would be): the
    finished sender and the process CPU time [s] it took."""
    channel = f"bench-{uuid.uuid4()}"
    sink = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        s = Sender(tx, bus_schedule(seconds), rate)
        p0 = time.process_time()
        s.start()
        s.join()
        return s, time.process_time() - p0
    finally:
        tx.shutdown()
        sink.shutdown()


def end_to_end(seconds: float, *, filters: bool, rate: float | None = BUS_FRAMES_PER_S) -> None:
    channel = f"bench-{uuid.uuid4()}"
    cfg = load_service_config(CONFIG).with_bus(channel=channel)
    bus = None if filters else can.Bus(interface="virtual", channel=channel)
    svc = Service(cfg, bus=bus)
    # the sender's bus also receives what the service sends (and nothing else): one
    # receiver more would cost the sender one more copy of every frame
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        svc.start()
        frames = bus_schedule(seconds)
        sender = Sender(tx, frames, rate)
        workers = [t for t in threading.enumerate() if channel in t.name]
        cpu0 = {t.name: _thread_cpu_s(t) for t in workers}
        p0, w0 = time.process_time(), time.perf_counter()
        sender.start()
        sender.join()
        t_sent = time.perf_counter()
        # every frame the sender sent is either read or still on its way: wait until the
        # service has read the inputs (all frames without filters)
        expected = sender.inputs_sent if filters else sender.sent
        done = threading.Event()

        def check(_reports) -> None:
            if svc.health()["frames"] + svc.health()["queue_drops"] >= expected:
                done.set()
        unsubscribe = svc.subscribe_reports(check)
        done.wait(60.0)
        unsubscribe()
        t_done = time.perf_counter()
        cpu_process = time.process_time() - p0
        wall = t_done - w0
        cpu1 = {t.name: _thread_cpu_s(t) for t in workers}
    finally:
        svc.stop()
        outputs = 0
        while tx.recv(0) is not None:
            outputs += 1
        for b in (tx,) + ((bus,) if bus is not None else ()):
            b.shutdown()
    h = svc.health()
    offered = sender.sent / sender.elapsed_s
    kind = "kernel-style filters (python-can applies them in user space on virtual)" \
        if filters else "no filters (every frame reaches the engine)"
    if rate is None:
        kind += f", sender flat out: the daemon's ceiling {h['frames_read'] / wall:.0f} frames/s"
    print(f"    {kind}:")
    print(f"      offered {offered:7.0f} frames/s for {sender.elapsed_s:.1f} s "
          f"({sender.sent} frames, {sender.inputs_sent} inputs)")
    print(f"      read by the Notifier {h['frames_read']} ({h['frames_read'] / wall:.0f}/s), "
          f"engine frames {h['frames']} (decoded {h['decoded']}, ignored {h['ignored']}), "
          f"queue drops {h['queue_drops']}")
    print(f"      caught up {1000 * (t_done - t_sent):.0f} ms after the sender stopped; "
          f"estimates sent {h['estimates_sent']}, frames sent {h['frames_sent']} "
          f"(received {outputs}), send errors {h['send_errors']}")
    print(f"      CPU (process_time) {cpu_process:.2f} s in {wall:.2f} s = "
          f"{100 * cpu_process / wall:.0f} % of a core; sender thread "
          f"{sender.cpu_s:.2f} s ({sender.cpu_s / sender.sent * 1e6:.1f} us/frame)")
    per_thread = []
    for name, c0 in cpu0.items():
        c1 = cpu1.get(name)
        if c0 is not None and c1 is not None:
            short = name.split(" for ")[0]
            per_thread.append(f"{short} {c1 - c0:.2f} s")
    if per_thread:
        print(f"      service threads: {', '.join(per_thread)}")


#: the per-frame run of ``--against``, in a tree of its own (the current layout's engine or
#: the one before the restructure): the medians [us] of the frames with no output and of
#: those with outputs, over the frames of the pickle file argv[1], after a warm-up run
_PER_FRAME_CHILD = r"""
import pickle, statistics, sys, time
from pathlib import Path
from tirevs.config import load_service_config
try:
    from tirevs.engine.engine import Engine
except ImportError:  # the layout before the restructure
    from tirevs.engine import Engine
cfg = load_service_config(Path("configs/paper-truck-virtual.yaml"))
with open(sys.argv[1], "rb") as f:
    frames = pickle.load(f)
warm = Engine(cfg)
for t, arb, data in frames[: len(frames) // 4]:
    warm.on_frame(arb, data, t)
    warm.poll(t)
engine = Engine(cfg)
on_frame, poll, clock = engine.on_frame, engine.poll, time.perf_counter_ns
quiet, sending = [], []
for t, arb, data in frames:
    t0 = clock()
    on_frame(arb, data, t, is_extended=True, is_remote=False, is_error=False, is_fd=False)
    out = poll(t)
    dt = clock() - t0
    (sending if out else quiet).append(dt)
print(statistics.median(quiet) / 1e3, statistics.median(sending) / 1e3)
"""


def against(tree: Path, duration_s: float, rounds: int) -> None:
    """The per-frame medians of this tree and of ``tree`` (another checkout, e.g. a
    ``git worktree`` of an older commit) on the same frames, each run in a process of its
    own with its tree first on ``sys.path``, the two in turn for ``rounds`` rounds (a load
    change on the machine hits both alike); the medians of the rounds and their ratio."""
    import pickle
    import subprocess
    import tempfile

    frames = input_frames(duration_s)
    trees = {"this": ROOT, "other": tree.resolve()}
    got: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
    with tempfile.NamedTemporaryFile(suffix=".pickle") as f:
        pickle.dump(frames, f)
        f.flush()
        for _ in range(rounds):
            for name, root in trees.items():
                run = subprocess.run([sys.executable, "-c", _PER_FRAME_CHILD, f.name],
                                     cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                                     capture_output=True, text=True, check=True)
                quiet, sending = map(float, run.stdout.split())
                got[name].append((quiet, sending))
    print(f"(a') per input frame, this tree ({ROOT}) against {trees['other']}: {len(frames)} "
          f"frames = {duration_s:g} s of bus time, medians of {rounds} rounds in turn")
    for i, kind in enumerate(("frames with no output", "frames with outputs")):
        this = statistics.median(r[i] for r in got["this"])
        other = statistics.median(r[i] for r in got["other"])
        per_round = statistics.median(a[i] / b[i] for a, b in zip(got["this"], got["other"]))
        print(f"    {kind:22s} this {this:6.2f} us, other {other:6.2f} us: "
              f"x{this / other:.3f} (per round x{per_round:.3f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="length of the end-to-end runs [s] (default: %(default)s)")
    parser.add_argument("--bus-seconds", type=float, default=120.0,
                        help="bus time of the per-frame run [s] (default: %(default)s)")
    parser.add_argument("--against", type=Path, metavar="TREE",
                        help="only the per-frame medians, of this tree and of TREE (another "
                        "checkout of tirevs) in turn")
    parser.add_argument("--rounds", type=int, default=5,
                        help="rounds of --against (default: %(default)s)")
    args = parser.parse_args(argv)
    print(f"python {sys.version.split()[0]}, python-can {can.__version__}, "
          f"cantools {cantools.__version__}")
    if args.against is not None:
        against(args.against, args.bus_seconds, args.rounds)
        return 0
    bench_per_frame(args.bus_seconds)
    print(f"(b) end to end on the virtual bus, {BUS_FRAMES_PER_S} frames/s offered for "
          f"{args.seconds:g} s")
    flat, _ = sender_only(min(args.seconds, 3.0), None)
    paced, cpu = sender_only(args.seconds, BUS_FRAMES_PER_S)
    print(f"    yardstick, the sender alone into one idle virtual bus: flat out "
          f"{flat.sent / flat.elapsed_s:.0f} frames/s ({flat.cpu_s / flat.sent * 1e6:.1f} us "
          f"CPU per frame); paced at {paced.sent / paced.elapsed_s:.0f} frames/s, process CPU "
          f"{cpu:.2f} s in {paced.elapsed_s:.2f} s = {100 * cpu / paced.elapsed_s:.0f} % of a "
          f"core")
    end_to_end(args.seconds, filters=True)
    end_to_end(args.seconds, filters=False)
    end_to_end(args.seconds, filters=False, rate=None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
