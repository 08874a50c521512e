"""Helpers of the SocketCAN tests: can-utils on the other side of the bus, and the analysis.

Everything here drives programs that tirevs did not write (``candump``, ``canplayer``,
``cangen``, ``cansend`` from can-utils; ``ip`` and ``tc`` from iproute2) or reads what they
wrote, and compares the daemon's output with an offline replay of the same frames and with
the simulator's ground truth.

Time stamps: ``candump -L`` prints the kernel's receive time stamp of each frame (SO_TIMESTAMP,
microseconds); python-can's socketcan interface gives the daemon the same kernel time stamp
in nanoseconds (SO_TIMESTAMPNS). Every socket on the interface gets the same time stamp for a
frame, so the daemon's inputs and outputs can be timed on one clock from one recording.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
SCENARIO = ROOT / "configs" / "scenarios" / "paper-bus.yaml"
OUT_DBC = ROOT / "dbc" / "tirevs-outputs.dbc"

#: environment: the interface to test on (a vcan); unset: vcan0 if it is up
CHANNEL_ENV = "TIREVS_TEST_CHANNEL"
#: environment: a folder holding ``drive.log`` and ``truth.csv`` made by ``prepare.py``
#: beforehand (CI makes them on the host, where Python is 30 times faster than in the VM)
DRIVE_ENV = "TIREVS_TEST_DRIVE_DIR"
#: simulated drive [s] (the paper's bus scenario, constant 14 m/s at nominal pressure);
#: ``prepare.py --duration`` makes a longer one where the daemon needs long to start
DRIVE_S = 20.0
#: the interface name written in the drive log; canplayer maps it onto the test channel
LOG_IFACE = "can0"
#: the daemon's source address (the config's output.source_address)
DAEMON_SA = 0x33
#: time of the simulator's t = 0 in its candump logs (tirevs.logs.candump.DEFAULT_EPOCH_S)
EPOCH_S = 1_700_000_000.0
#: 11-bit identifier of the recorder's sync frames: outside every J1939 (29-bit) filter
SYNC_ID = 0x7E5
#: the estimator's settling time [s] from the start of the drive: "steady state" after it
STEADY_AFTER_S = 5.0
PGN_MASK = 0x03FFFF00
PGN_TIREVS_EST = 0xFF42
CAN_EFF_FLAG = 0x80000000
CAN_EFF_MASK = 0x1FFFFFFF

#: figures the tests print at the end of the session (conftest's terminal summary)
REPORT: list[str] = []


#: environment: a folder where the tests leave their recordings and the daemon's log
KEEP_ENV = "TIREVS_TEST_KEEP_DIR"


def keep(name: str, what: str | Sequence[Frame]) -> None:
    """Save a recording (frames) or a text under ``TIREVS_TEST_KEEP_DIR``, if set."""
    where = os.environ.get(KEEP_ENV)
    if not where:
        return
    Path(where).mkdir(parents=True, exist_ok=True)
    if isinstance(what, str):
        (Path(where) / name).write_text(what)
    else:
        write_log(Path(where) / name, what, precise=True)


def report(line: str) -> None:
    """Print ``line`` now (seen with -s) and in the session's terminal summary."""
    print(line, flush=True)
    REPORT.append(line)


# ---------------------------------------------------------------------------------------------
# Is there a SocketCAN interface to test on?
# ---------------------------------------------------------------------------------------------

def _link_info(channel: str) -> dict | None:
    """``ip -details -json link show dev CHANNEL`` as a dict; None if there is no such link."""
    ip = shutil.which("ip")
    if ip is None:
        raise LookupError("iproute2 (ip) is not installed")
    res = subprocess.run([ip, "-d", "-j", "link", "show", "dev", channel],
                         capture_output=True, text=True, timeout=10, check=False)
    if res.returncode != 0:
        return None
    info = json.loads(res.stdout or "[]")
    return info[0] if info else None


def probe(channel: str) -> str | None:
    """Why ``channel`` cannot host these tests, or None if it can.

    It must be a vcan interface that is up and that a raw CAN socket can bind to, and
    can-utils must be installed. Only vcan: the tests flood the bus and take the link down.
    """
    if not sys.platform.startswith("linux"):
        return f"SocketCAN exists only on Linux (this is {sys.platform})"
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no SocketCAN (socket(AF_CAN, SOCK_RAW, CAN_RAW): {exc})"
    try:
        try:
            info = _link_info(channel)
        except LookupError as exc:
            return str(exc)
        if info is None:
            return f"there is no interface {channel!r}"
        kind = info.get("linkinfo", {}).get("info_kind")
        if kind != "vcan":
            return (f"{channel!r} is a {kind or info.get('link_type', '?')} interface, not "
                    "vcan: these tests flood the bus and take the link down, so they use a "
                    "vcan only")
        if "UP" not in info.get("flags", ()):
            return f"{channel!r} is down (ip link set {channel} up)"
        try:
            s.bind((channel,))
        except OSError as exc:
            return f"cannot bind a CAN socket to {channel!r}: {exc}"
    finally:
        s.close()
    missing = [p for p in ("candump", "canplayer", "cangen", "cansend") if not shutil.which(p)]
    if missing:
        return f"can-utils missing ({', '.join(missing)} not found): apt install can-utils"
    if not shutil.which("timeout"):
        return "coreutils' timeout not found"
    return None


def find_channel() -> tuple[str | None, str, bool]:
    """The channel to test on: ``(channel or None, reason or source, explicitly asked)``."""
    asked = os.environ.get(CHANNEL_ENV, "").strip()
    channel = asked or "vcan0"
    why = probe(channel)
    if why is None:
        return channel, (f"{CHANNEL_ENV}={asked}" if asked else "detected"), bool(asked)
    hint = ("" if asked else
            f"; to run them: sudo modprobe vcan; sudo ip link add dev vcan0 type vcan; "
            f"sudo ip link set vcan0 up (or set {CHANNEL_ENV}); see README.md, "
            "'SocketCAN tests (vcan0)'")
    return None, f"no usable SocketCAN interface: {why}{hint}", bool(asked)


# ---------------------------------------------------------------------------------------------
# Frames and candump -L lines
# ---------------------------------------------------------------------------------------------

class Frame(NamedTuple):
    """One classic CAN frame as candump -L writes it."""

    t: float  #: time stamp [s]
    arbitration_id: int
    data: bytes
    is_extended: bool

    @property
    def pgn(self) -> int:
        """J1939 PGN of a 29-bit identifier (PDU1: destination byte cleared)."""
        pf = (self.arbitration_id >> 16) & 0xFF
        pgn = (self.arbitration_id >> 8) & 0x3FFFF
        return pgn & 0x3FF00 if pf < 0xF0 else pgn

    @property
    def source(self) -> int:
        return self.arbitration_id & 0xFF


def parse_line(line: str) -> Frame | None:
    """A frame from a ``candump -L`` line ``(ts) iface ID#DATA``; None for anything else
    (other lines, remote and CAN FD frames, which none of these tests sends)."""
    p = line.split()
    if len(p) < 3 or not p[0].startswith("(") or "#" not in p[2]:
        return None
    ident, _, data = p[2].partition("#")
    if data.startswith(("#", "R")):
        return None
    try:
        return Frame(float(p[0][1:-1]), int(ident, 16), bytes.fromhex(data), len(ident) == 8)
    except ValueError:
        return None


def read_log(path: str | os.PathLike) -> list[Frame]:
    with open(path, encoding="ascii") as f:
        return [fr for fr in map(parse_line, f) if fr is not None]


def write_log(path: str | os.PathLike, frames: Iterable[Frame], iface: str = LOG_IFACE,
              precise: bool = False) -> Path:
    with open(path, "w", encoding="ascii") as f:
        for fr in frames:
            ident = f"{fr.arbitration_id:08X}" if fr.is_extended else f"{fr.arbitration_id:03X}"
            t = repr(fr.t) if precise else f"{fr.t:.6f}"  # canplayer reads 6 decimals
            f.write(f"({t}) {iface} {ident}#{fr.data.hex().upper()}\n")
    return Path(path)


def filter_matcher(filters: Sequence[dict]) -> Callable[[Frame], bool]:
    """SocketCAN's raw filter rule for python-can filter dicts: a frame passes if
    ``id & mask == can_id & mask`` for one filter; with ``extended`` the EFF flag is part of
    both (as python-can passes them to the kernel)."""
    rules = []
    for f in filters:
        can_id, mask = f["can_id"], f["can_mask"]
        if "extended" in f:
            mask |= CAN_EFF_FLAG
            if f["extended"]:
                can_id |= CAN_EFF_FLAG
        rules.append((can_id & mask, mask))

    def match(fr: Frame) -> bool:
        k = fr.arbitration_id | (CAN_EFF_FLAG if fr.is_extended else 0)
        return any(k & mask == want for want, mask in rules)
    return match


def daemon_filters(config) -> list[dict]:
    """The kernel filters the daemon opens its bus with (as tirevs.daemon.service does)."""
    from tirevs.engine.engine import Engine
    engine = Engine(config)
    f = getattr(engine, "can_filters", None)
    return list(f() if f is not None else engine.codec.can_filters())


def daemon_candump_filter(config) -> str:
    """A candump filter passing the daemon's frames: its priority and source address (the
    flood's 29-bit frames have priority 0)."""
    prio = config.output.priority
    return f"{prio << 26 | config.output.source_address:08X}:{CAN_EFF_FLAG | 0x1C0000FF:08X}"


def candump_filters(filters: Sequence[dict]) -> list[str]:
    """python-can filter dicts (29-bit) as candump ``id:mask`` filters: candump sets the
    EFF flag of an 8-digit identifier, the mask gets it here, as python-can does."""
    assert all(f.get("extended", True) for f in filters), filters
    return [f"{f['can_id']:08X}:{CAN_EFF_FLAG | f['can_mask']:08X}" for f in filters]


# ---------------------------------------------------------------------------------------------
# can-utils
# ---------------------------------------------------------------------------------------------

class Recorder:
    """``candump -L`` on one interface, read by a thread: the frames with kernel time stamps.

    :meth:`sync` returns once candump demonstrably receives (a frame sent with ``cansend``
    came back), so nothing sent afterwards is missed; :meth:`wait_for` blocks until a frame
    matching a predicate arrives. candump exits by itself when the interface goes down
    ("read: Network is down"): :meth:`stop` then returns what it had.
    """

    def __init__(self, channel: str, filters: Sequence[str] = (), timeout_s: float = 900):
        self.channel = channel
        # (a mask with the EFF flag: an 11-bit filter passes no 29-bit frame)
        spec = ",".join([channel, *filters, f"{SYNC_ID:03X}:{CAN_EFF_FLAG | 0x7FF:08X}"]) \
            if filters else channel
        self.frames: list[Frame] = []
        self._cond = threading.Condition()
        self._sync_n = 0
        self.proc = subprocess.Popen(
            ["timeout", "-s", "INT", "-k", "5", str(timeout_s), "candump", "-L", spec],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        self._thread = threading.Thread(target=self._read, daemon=True,
                                        name=f"candump {channel}")
        self._thread.start()
        self.stderr = ""

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            fr = parse_line(line)
            if fr is not None:
                with self._cond:
                    self.frames.append(fr)
                    self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait_for(self, pred: Callable[[Frame], bool], timeout: float,
                 start: int = 0) -> Frame | None:
        """The first frame from index ``start`` on that satisfies ``pred``, waiting up to
        ``timeout`` [s] for it; None if none came (or candump ended)."""
        deadline = time.monotonic() + timeout
        i = start
        with self._cond:
            while True:
                while i < len(self.frames):
                    if pred(self.frames[i]):
                        return self.frames[i]
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return None
                self._cond.wait(left)

    def sync(self, timeout: float = 30.0) -> None:
        """Block until candump receives: send sync frames until one comes back."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._sync_n += 1
            data = self._sync_n.to_bytes(4, "big")
            subprocess.run(["cansend", self.channel, f"{SYNC_ID:03X}#{data.hex()}"],
                           check=True, timeout=10)
            if self.wait_for(lambda f, data=data: f.arbitration_id == SYNC_ID
                             and not f.is_extended and f.data == data, 1.0) is not None:
                return
            if not self.alive:
                break
        raise AssertionError(f"candump on {self.channel} never received its sync frame: "
                             f"{self.proc.stderr.read() if not self.alive else 'timeout'}")

    def stop(self) -> list[Frame]:
        """Stop candump (SIGINT, which it handles like SIGTERM) once it has printed every
        frame sent so far (a last sync frame came back); the frames received."""
        if self.alive:
            try:
                self.sync(10)
            except AssertionError:
                pass  # candump just ended (the link went down): take what it printed
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self._thread.join(15)
        assert self.proc.stderr is not None
        self.stderr = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return [f for f in self.frames if f.arbitration_id != SYNC_ID or f.is_extended]


def wait_played(rec: Recorder, played: Sequence[Frame], t_from: float) -> Frame:
    """Once canplayer is done: the recorded last frame of ``played`` (kernel time after
    ``t_from``), after waiting until the daemon's estimate that follows it (10 Hz) is out."""
    n = len(rec.frames)
    last = rec.wait_for(lambda f: f.t > t_from and (f.arbitration_id, f.data) ==
                        (played[-1].arbitration_id, played[-1].data), 30)
    assert last is not None, "candump did not see the last frame played"
    rec.wait_for(lambda f: f.t > last.t + 0.15, 5, start=n)
    return last


def wait_played_out(rec: Recorder, t_end: float) -> None:
    """Wait until the recorder has a frame stamped after ``t_end`` + 0.15 s (the daemon
    publishes at 10 Hz, also once the inputs have stopped)."""
    rec.wait_for(lambda f: f.t > t_end + 0.15, 10)


def player(log: str | os.PathLike, channel: str, *, timeout_s: float) -> subprocess.Popen:
    """``canplayer`` playing ``log`` onto ``channel`` with the log's timing (started)."""
    return subprocess.Popen(
        ["timeout", "-k", "5", str(timeout_s), "canplayer", "-I", str(log),
         f"{channel}={LOG_IFACE}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int, str]:
    """Wait for a started can-utils process; its exit code and standard error."""
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=10)
    return proc.returncode, (err or "").strip()


def stop(proc: subprocess.Popen) -> tuple[int, str]:
    """Stop a started can-utils process with SIGINT (through ``timeout``)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    return finish(proc, 15)


def cangen(channel: str, *args: str, timeout_s: float = 300) -> subprocess.Popen:
    """``cangen channel ARGS`` (started), ENOBUFS ignored (``-i``) so it keeps going, at
    the lowest CPU priority: the flood stands for other nodes on the bus, which take no CPU
    from the daemon's machine (in an emulated VM, cangen alone can take both CPUs)."""
    return subprocess.Popen(["timeout", "-s", "INT", "-k", "5", str(timeout_s), "nice", "-n",
                             "19", "cangen", channel, "-i", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def socket_matches(channel: str, filters: Sequence[dict]) -> int | None:
    """Frames the kernel passed to the one raw socket on ``channel`` whose filters are
    exactly ``filters`` (python-can's), from /proc/net/can/rcvlist_fil: counted before the
    socket's receive buffer, so a socket that reads fewer lost the rest there. None if
    there is no such list or not exactly one such socket."""
    try:
        text = Path("/proc/net/can/rcvlist_fil").read_text()
    except OSError:
        return None
    want = set()
    for f in filters:
        can_id, mask = f["can_id"], f["can_mask"] | CAN_EFF_FLAG
        want.add(((can_id | CAN_EFF_FLAG) & mask, mask))
    socks: dict[str, list[tuple[int, int, int]]] = {}
    for line in text.splitlines():
        p = line.split()
        if len(p) == 7 and p[0] == channel and p[6] == "raw":
            try:
                socks.setdefault(p[4], []).append((int(p[1], 16), int(p[2], 16), int(p[5])))
            except ValueError:
                continue
    found = [sum(n for _, _, n in rows) for rows in socks.values()
             if {(i & m, m) for i, m, _ in rows} == want]
    return found[0] if len(found) == 1 else None


def cut_log(frames: Sequence[Frame], path: Path, t_from: float = -math.inf,
            t_to: float = math.inf) -> tuple[Path, list[Frame]]:
    """Write the frames with ``t_from <= t < t_to`` as a log for canplayer."""
    part = [f for f in frames if t_from <= f.t < t_to]
    return write_log(path, part), part


def link_stat(channel: str, name: str) -> int:
    """A counter of the interface (``rx_packets``, ``tx_dropped``...; no rights needed)."""
    return int(Path(f"/sys/class/net/{channel}/statistics/{name}").read_text())


class Net:
    """``ip`` and ``tc`` on the test interface, as root or through ``sudo -n``; undoes what
    it changed (:meth:`restore`)."""

    def __init__(self, channel: str, prefix: Sequence[str]):
        self.channel = channel
        self.prefix = list(prefix)
        self._txqueuelen = self.txqueuelen()
        self._qdisc = False

    @staticmethod
    def find_prefix(channel: str) -> tuple[list[str] | None, str]:
        """How to run ``ip link set`` on the channel: ``[]`` as root, ``["sudo", "-n"]``;
        None (with the reason) if neither is allowed. Setting a link that is up "up" again
        changes nothing but needs CAP_NET_ADMIN like any change."""
        errors = []
        for prefix in ([], ["sudo", "-n"]):
            if prefix and not shutil.which("sudo"):
                continue
            res = subprocess.run([*prefix, "ip", "link", "set", "dev", channel, "up"],
                                 capture_output=True, text=True, timeout=10, check=False)
            if res.returncode == 0:
                return prefix, ""
            errors.append(res.stderr.strip().splitlines()[-1] if res.stderr.strip() else
                          f"exit {res.returncode}")
        return None, ("changing the interface needs CAP_NET_ADMIN: run as root or allow "
                      f"'sudo -n ip' ({'; '.join(errors)})")

    def run(self, *cmd: str) -> subprocess.CompletedProcess:
        return subprocess.run([*self.prefix, *cmd], capture_output=True, text=True,
                              check=True, timeout=30)

    def link(self, state: str) -> None:
        self.run("ip", "link", "set", "dev", self.channel, state)

    def txqueuelen(self) -> int:
        return int(Path(f"/sys/class/net/{self.channel}/tx_queue_len").read_text())

    def set_txqueuelen(self, n: int) -> None:
        self.run("ip", "link", "set", "dev", self.channel, "txqueuelen", str(n))

    def qdisc(self, *spec: str) -> subprocess.CompletedProcess:
        """``tc qdisc replace dev CHANNEL root SPEC...``"""
        self._qdisc = True
        return self.run("tc", "qdisc", "replace", "dev", self.channel, "root", *spec)

    def clear_qdisc(self) -> None:
        if self._qdisc:
            subprocess.run([*self.prefix, "tc", "qdisc", "del", "dev", self.channel, "root"],
                           capture_output=True, timeout=30, check=False)
            self._qdisc = False

    def restore(self) -> None:
        self.clear_qdisc()
        subprocess.run([*self.prefix, "ip", "link", "set", "dev", self.channel, "txqueuelen",
                        str(self._txqueuelen), "up"], capture_output=True, timeout=30,
                       check=False)


# ---------------------------------------------------------------------------------------------
# Decoding, offline replay, comparison
# ---------------------------------------------------------------------------------------------

#: TIREVS_EST's quantities (each may be published as not available in a valid estimate)
QUANTITY_SIGNALS = frozenset({"TirePressure", "EffectiveRadius", "TireTemperature",
                              "RollingResistanceCoeff"})


class Decoder:
    """The daemon's output frames decoded with cantools from dbc/tirevs-outputs.dbc alone."""

    def __init__(self) -> None:
        import cantools
        self.db = cantools.database.Database(frame_id_mask=PGN_MASK)
        self.db.add_dbc_file(str(OUT_DBC))

    def decode(self, fr: Frame) -> tuple[str, dict] | None:
        """Name and physical values; an estimate's quantity whose raw value is all ones
        (J1939's "not available", which cantools scales like any other) is nan."""
        try:
            m = self.db.get_message_by_frame_id(fr.arbitration_id)
        except KeyError:
            return None
        values = m.decode(fr.data, decode_choices=False)
        raw = m.decode(fr.data, decode_choices=False, scaling=False)
        for sig in m.signals:
            if sig.name in QUANTITY_SIGNALS and raw[sig.name] == (1 << sig.length) - 1:
                values[sig.name] = math.nan
        return m.name, values


def est_status(fr: Frame) -> int:
    """EstimatorStatus of a TIREVS_EST frame (bits 55-56; 0 ok, 1 stale), without cantools:
    the recorder's predicates run for every frame."""
    return (fr.data[6] >> 7) | ((fr.data[7] & 1) << 1)


def outputs(frames: Iterable[Frame], sa: int = DAEMON_SA) -> list[Frame]:
    """The frames the daemon sent (its source address), in order."""
    return [f for f in frames if f.is_extended and f.source == sa]


class Estimates(NamedTuple):
    """TIREVS_EST of one wheel: arrays over the frames, time on some clock [s]."""

    t: np.ndarray
    status: np.ndarray
    pressure_kpa: np.ndarray
    radius_m: np.ndarray
    temperature_degc: np.ndarray
    crr: np.ndarray

    def valid(self) -> Estimates:
        return Estimates(*(a[self.status == 0] for a in self))

    def where(self, mask: np.ndarray) -> Estimates:
        return Estimates(*(a[mask] for a in self))


def estimates(frames: Iterable[Frame], decoder: Decoder) -> dict[int, Estimates]:
    """TIREVS_EST frames by tire location."""
    rows: dict[int, list] = {}
    for f in frames:
        d = decoder.decode(f)
        if d is None or d[0] != "TIREVS_EST":
            continue
        s = d[1]
        rows.setdefault(int(s["TireLocation"]), []).append(
            (f.t, s["EstimatorStatus"], s["TirePressure"], s["EffectiveRadius"],
             s["TireTemperature"], s["RollingResistanceCoeff"]))
    return {loc: Estimates(*(np.array(c, dtype=float) for c in zip(*r)))
            for loc, r in sorted(rows.items())}


class Replayed(NamedTuple):
    frames: list[Frame]  #: what the daemon would have sent
    how: str  #: which code replayed
    rejected: int  #: input frames the engine refused (bursts, duplicates, bad frames)


def offline_replay(config, log: Path, out_dir: Path) -> Replayed:
    """What the daemon would have sent for ``log``, replayed offline.

    ``tirevs.replay.replay.replay`` when the package has it (the code behind ``tirevs replay``),
    else the same per-frame path done here: the daemon's receive filter, then
    :meth:`Engine.on_frame` and :meth:`Engine.poll` at each frame's time stamp, and the
    daemon's idle polls every receive timeout without a frame.
    """
    try:
        from tirevs.replay import replay
    except ImportError:
        replay = None
    if replay is not None:
        summary = replay(config, [log], out_dir=out_dir, jobs=1)[0]
        return Replayed(read_log(summary.log_path), "tirevs.replay.replay.replay", summary.rejected)
    from tirevs.engine.engine import Engine
    engine = Engine(config)
    match = filter_matcher(daemon_filters(config))
    tick = min(0.02, 0.2 / config.output.estimate_rate_hz)
    out: list[Frame] = []
    last = None
    for f in read_log(log):
        if not match(f):
            continue
        if last is not None:
            k = 1
            while last + k * tick < f.t:
                out += [Frame(o.t_s, o.arbitration_id, o.data, True)
                        for o in engine.poll(last + k * tick)]
                k += 1
        engine.on_frame(f.arbitration_id, f.data, f.t, is_extended=f.is_extended)
        out += [Frame(o.t_s, o.arbitration_id, o.data, True) for o in engine.poll(f.t)]
        last = f.t
    return Replayed(out, "tirevs.engine.engine.Engine (tirevs.replay.replay not available)",
                    engine.stats.as_dict()["rejected"])


class TimeMap:
    """Kernel time of the played frames -> the log's time, from the recording.

    canplayer sends each frame at its log time relative to the first, on its own 1 ms
    sleep loop; the kernel stamps it when it passes vcan. The map interpolates between
    the played frames, so an estimate sent between two inputs maps between their log times.
    """

    def __init__(self, played: Sequence[Frame], recorded: Sequence[Frame]):
        key = [(f.arbitration_id, f.data) for f in played]
        got = [f for f in recorded if f.source != DAEMON_SA or not f.is_extended]
        if [(f.arbitration_id, f.data) for f in got] != key:
            extra = [f for f in got if (f.arbitration_id, f.data) not in set(key)][:5]
            raise AssertionError(
                f"the recording holds {len(got)} frames besides the daemon's where the log has "
                f"{len(key)}, or different ones (canplayer or candump lost frames?); frames "
                f"not in the log: {extra}")
        self.kernel = np.array([f.t for f in got])
        self.log = np.array([f.t for f in played])
        d = (self.kernel - self.kernel[0]) - (self.log - self.log[0])
        self.lag_s = d  # canplayer's lateness per frame, relative to the first frame

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.kernel, self.log)


def truth(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """The simulator's truth CSV by tire location: timestamp (the log's clock),
    pressure_kpa, radius_m, ... arrays."""
    import csv
    cols: dict[int, dict[str, list[float]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            c = cols.setdefault(int(row["tire_location"]), {})
            for k, v in row.items():
                if k != "tire_location":
                    c.setdefault(k, []).append(float(v))
    return {loc: {k: np.array(v) for k, v in c.items()} for loc, c in cols.items()}


def against_truth(est: Estimates, tr: dict[str, np.ndarray]) -> tuple[float, float, int]:
    """Steady-state errors of valid estimates on the log's clock: the largest relative
    pressure error and the mean relative radius error, and the number of estimates."""
    v = est.valid()
    v = v.where(v.t - EPOCH_S >= STEADY_AFTER_S)
    p = np.interp(v.t, tr["timestamp"], tr["pressure_kpa"])
    r = np.interp(v.t, tr["timestamp"], tr["radius_m"])
    # (a valid estimate has its pressure; its radius may be not available: nan, left out)
    return (float(np.max(np.abs(v.pressure_kpa - p) / p)),
            float(np.nanmean(np.abs(v.radius_m - r) / r)), len(v.t))


#: the bus issue's tolerances in the steady state: pressure (every sample), radius (mean)
P_TOL, R_TOL = 0.01, 0.001


def truth_verdict(label: str, live: Estimates, replayed: Estimates, from_log: Estimates,
                  tr: dict[str, np.ndarray], min_n: int) -> tuple[str, str] | None:
    """The bus issue's tolerances on the live estimates (all on the log's clock): None if
    met, else ``("fail", why)``. Reports the figures."""
    p_err, r_err, n = against_truth(live, tr)
    report(f"{label} live vs truth (steady state, {n} estimates): max pressure error "
           f"{100 * p_err:.3f} %, mean radius error {100 * r_err:.4f} %")
    if n < min_n:
        return "fail", f"{label}: only {n} steady-state estimates"
    if p_err < P_TOL and r_err < R_TOL:
        return None
    p_rec, r_rec, _ = against_truth(replayed, tr)
    p_log, r_log, _ = against_truth(from_log, tr)
    report(f"{label} replay of the frames received vs truth: max pressure error "
           f"{100 * p_rec:.3f} %, mean radius error {100 * r_rec:.4f} %; replay of the log: "
           f"{100 * p_log:.3f} %, {100 * r_log:.4f} %")
    return "fail", (f"{label}: max pressure error {100 * p_err:.3f} % (limit 1 %), mean "
                    f"radius error {100 * r_err:.4f} % (limit 0.1 %)")


#: live vs a replay of the log, estimate by estimate in the steady state: pressure [kPa],
#: radius [m]. Measured: up to 1.1 kPa and 0.2 mm (before the EKF's jump detector was fixed,
#: up to 12 kPa where canplayer's late frames made it trigger); the bounds leave room for the
#: sampling instants (one frame's change) and the warm-up.
P_LOG_KPA, R_LOG_M = 2.5, 3e-4


def log_verdict(label: str, live: Agreement, replayed: Agreement) -> tuple[str, str] | None:
    """Live estimates against a replay of the log (``live``), and the same for a replay of
    the frames the daemon received (``replayed``): None if within :data:`P_LOG_KPA` and
    :data:`R_LOG_M`, else a failure (with both figures reported)."""
    if live.pressure_kpa <= P_LOG_KPA and live.radius_m <= R_LOG_M:
        return None
    why = (f"{label}: live vs replay of the log differ by up to {live.pressure_kpa:.2f} kPa "
           f"(limit {P_LOG_KPA}) and {live.radius_m * 1e3:.2f} mm (limit {R_LOG_M * 1e3}); "
           f"a replay of the frames received by {replayed.pressure_kpa:.2f} kPa, "
           f"{replayed.radius_m * 1e3:.2f} mm")
    report(why)
    return "fail", why


def settle(verdicts: Iterable[tuple[str, str] | None]) -> None:
    """Fail if a verdict failed."""
    fails = [why for v in verdicts if v is not None for kind, why in (v,)]
    assert not fails, "; ".join(fails)


class Agreement(NamedTuple):
    """How two estimate series of one wheel agree, matched by time."""

    n: int  #: estimates matched
    unmatched: int  #: estimates of ``a`` with none of ``b`` within the match window
    pressure_kpa: float  #: largest difference
    radius_m: float
    temperature_degc: float
    identical: float  #: fraction of matched pairs equal in every field

    def line(self) -> str:
        return (f"{self.n} matched ({self.unmatched} unmatched), max |dP| "
                f"{self.pressure_kpa:.3f} kPa, max |dR| {self.radius_m * 1e3:.3f} mm, max |dT| "
                f"{self.temperature_degc:.3f} degC, {100 * self.identical:.1f} % identical")


def agreement(a: Estimates, b: Estimates, window_s: float = 0.05) -> Agreement:
    """Each valid estimate of ``a`` against the valid estimate of ``b`` nearest in time."""
    a, b = a.valid(), b.valid()
    if not len(a.t) or not len(b.t):
        return Agreement(0, len(a.t), math.nan, math.nan, math.nan, math.nan)
    j = np.clip(np.searchsorted(b.t, a.t), 1, len(b.t) - 1)
    j = np.where(np.abs(b.t[j - 1] - a.t) <= np.abs(b.t[j] - a.t), j - 1, j)
    ok = np.abs(b.t[j] - a.t) <= window_s
    a, j = a.where(ok), j[ok]
    # a quantity not available (nan) on both sides agrees; on one side it is not compared
    def same_as(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x == y) | (np.isnan(x) & np.isnan(y))

    dp = np.abs(a.pressure_kpa - b.pressure_kpa[j])
    dr = np.abs(a.radius_m - b.radius_m[j])
    dt = np.abs(a.temperature_degc - b.temperature_degc[j])
    same = same_as(a.pressure_kpa, b.pressure_kpa[j]) & same_as(a.radius_m, b.radius_m[j]) \
        & same_as(a.temperature_degc, b.temperature_degc[j]) & same_as(a.crr, b.crr[j])
    return Agreement(int(ok.sum()), int((~ok).sum()), float(np.nanmax(dp, initial=0)),
                     float(np.nanmax(dr, initial=0)), float(np.nanmax(dt, initial=0)),
                     float(same.mean()) if len(same) else math.nan)


#: TIREVS_EST resolution: pressure [kPa], effective radius [m], temperature [degC]
LSB = np.array([0.05, 1e-4, 0.125])


class Trajectory(NamedTuple):
    """An offline replay through the engine, frame by frame (see :func:`trajectory`)."""

    t: np.ndarray  #: time stamp of each input frame [s]
    values: dict[int, np.ndarray]  #: by location: (frames, 3) pressure kPa, radius m, temp degC
    out: list[Frame]  #: what the engine returned when polled at each frame's time stamp
    rejected: int  #: input frames it refused (bursts, duplicates, bad frames)


def trajectory(config, frames: Sequence[Frame]) -> Trajectory:
    """Replay ``frames`` (through the daemon's filter) at their full time stamps: every
    wheel's estimate after each input frame (the samples the daemon may publish, whichever
    frame it polls after), and the frames a poll at each frame's time stamp returns."""
    from tirevs.engine.engine import Engine
    engine = Engine(config)
    match = filter_matcher(daemon_filters(config))
    t: list[float] = []
    values: dict[int, list] = {}
    out: list[Frame] = []
    for f in frames:
        if not match(f):
            continue
        engine.on_frame(f.arbitration_id, f.data, f.t, is_extended=f.is_extended)
        t.append(f.t)
        for r in engine.report(f.t):
            e = r.raw  # every quantity (the published ones are compared where available)
            values.setdefault(r.location, []).append(
                (e.pressure_pa / 1000.0, e.radius_m, e.temperature_degc))
        out += [Frame(o.t_s, o.arbitration_id, bytes(o.data), True) for o in engine.poll(f.t)]
    return Trajectory(np.array(t), {k: np.array(v) for k, v in values.items()}, out,
                      engine.stats.as_dict()["rejected"])


class KernelRecorder:
    """The input frames as the daemon gets them: a python-can socketcan bus with the
    daemon's kernel filters, read by a thread, keeping python-can's time stamps (the
    kernel's, in nanoseconds: candump -L prints microseconds, and the estimator's
    trajectory can depend on less). Frames are read as they come: a socket's receive
    buffer holds only some 280 frames."""

    def __init__(self, channel: str, filters: Sequence[dict]):
        import can
        self._bus = can.Bus(interface="socketcan", channel=channel, can_filters=list(filters))
        self.frames: list[Frame] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True,
                                        name=f"python-can {channel}")
        self._thread.start()

    def _read(self) -> None:
        recv, add = self._bus.recv, self.frames.append
        while not self._stop.is_set():
            m = recv(0.1)
            if m is not None and not m.is_error_frame:
                add(Frame(m.timestamp, m.arbitration_id, bytes(m.data), m.is_extended_id))

    def stop(self, sa: int = DAEMON_SA) -> list[Frame]:
        """The frames received, without the daemon's own (its address claim passes the
        daemon's filters; the daemon's socket does not receive what it sent itself)."""
        self._stop.set()
        self._thread.join(10)
        self._bus.shutdown()
        return [f for f in self.frames if not (f.is_extended and f.source == sa)]


class Explained(NamedTuple):
    """Published estimates against the replayed trajectory (see :func:`explain`)."""

    n: int  #: valid estimates compared
    worst_lsb: np.ndarray  #: per field (P, R, T): the largest distance, in TIREVS_EST steps
    frames_back: np.ndarray  #: per estimate: which frame matched, 0 = the last before it

    def line(self) -> str:
        k = np.bincount(self.frames_back, minlength=3)
        share = ", ".join(f"{100 * c / self.n:.0f} % {i} back" for i, c in enumerate(k[:3]))
        return (f"{self.n} estimates, each within {self.worst_lsb[0]:.1f} / "
                f"{self.worst_lsb[1]:.1f} / {self.worst_lsb[2]:.1f} steps (pressure / radius "
                f"/ temperature) of the state after one of the input frames before it "
                f"({share})")


def explain(est: Estimates, traj: Trajectory, loc: int, frames: int = 300) -> Explained:
    """For each valid published estimate at time ``t``: the replayed estimates after the
    last ``frames`` input frames before ``t``; the latest within one TIREVS_EST step in
    every field published (rounding; a field not available is not compared) is taken, else
    the nearest. The daemon computes an estimate when
    it polls after a frame and sends it a little later, so it should be the state after one
    of the last few frames. Consecutive states often round alike: "frames back" is then
    the fewest consistent with the value."""
    v = est.valid()
    got = np.column_stack([v.pressure_kpa, v.radius_m, v.temperature_degc])
    vals = traj.values[loc]
    worst = np.zeros(3)
    back = []
    for t, g in zip(v.t, got):
        hi = int(np.searchsorted(traj.t, t, side="right"))
        lo = max(0, hi - frames)
        if hi <= lo:
            worst[:] = np.inf
            back.append(0)
            continue
        # a quantity published as not available (nan in a valid estimate) is not compared
        d = np.where(np.isnan(g), 0.0, np.abs(vals[lo:hi] - g) / LSB)
        close = np.nonzero(d.max(axis=1) <= 1.0 + 1e-6)[0]
        k = int(close[-1]) if len(close) else int(np.argmin(d.max(axis=1)))
        worst = np.maximum(worst, d[k])
        back.append(hi - 1 - (lo + k))
    return Explained(len(v.t), worst, np.array(back, dtype=int))


# ---------------------------------------------------------------------------------------------
# The daemon in this process, and its latency
# ---------------------------------------------------------------------------------------------

def recording_engine_class():
    """An :class:`~tirevs.engine.engine.Engine` that remembers the frames it was given
    (``frames_in``, with python-can's time stamps: the kernel's; not ``inputs``, which is
    the engine's own input admission) and, for every poll that
    returned frames, the time stamp of the frame just before it and whether the poll came
    right after that frame or from an idle tick (``polls``). Instances are kept in
    ``cls.instances``. Only the observer thread calls it, as the real engine."""
    from tirevs.engine.engine import Engine

    class RecordingEngine(Engine):
        instances: ClassVar[list[RecordingEngine]] = []

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.polls: list[tuple[float, bool, list]] = []
            self.frames_in: list[Frame] = []
            self._t_in: float | None = None
            self._fresh = False
            RecordingEngine.instances.append(self)

        def on_frame(self, arbitration_id, data, t_s, **kwargs):
            super().on_frame(arbitration_id, data, t_s, **kwargs)
            self.frames_in.append(Frame(t_s, arbitration_id, bytes(data),
                                     kwargs.get("is_extended", True)))
            self._t_in, self._fresh = t_s, True

        def poll(self, now_s):
            out = super().poll(now_s)
            if out:
                self.polls.append((self._t_in, self._fresh, out))
            self._fresh = False
            return out

    return RecordingEngine


def latencies(polls: Sequence[tuple[float, bool, list]], bus_out: Sequence[Frame],
              kind: str = "estimate") -> np.ndarray:
    """Input frame -> resulting output frame [s] on the kernel's clock.

    ``polls`` (from :func:`recording_engine_class`) lists the frames the engine returned, in
    the order the publisher sent them; ``bus_out`` the daemon's frames as recorded on the
    bus, in the same order (checked frame by frame). For every poll that came right after an
    input frame and returned a frame of ``kind``: the recorded time of the first such frame
    minus the input frame's time stamp.
    """
    n_sent = sum(len(out) for _, _, out in polls)
    assert len(bus_out) == n_sent, f"{n_sent} frames returned by the engine, {len(bus_out)} on the bus"
    lat = []
    i = 0
    for t_in, fresh, out in polls:
        first = None
        for o in out:
            f = bus_out[i]
            i += 1
            assert (o.arbitration_id, bytes(o.data)) == (f.arbitration_id, f.data), (o, f)
            if first is None and o.kind == kind:
                first = f
        if fresh and first is not None:
            lat.append(first.t - t_in)
    return np.array(lat)


def latency_line(what: str, lat: np.ndarray) -> str:
    ms = lat * 1e3
    return (f"latency {what}: median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} "
            f"ms, max {ms.max():.2f} ms, min {ms.min():.2f} ms, n {len(ms)} "
            f"(input frame -> estimate frame, kernel time stamps)")


def wait_reports(service, pred: Callable[[tuple, dict], bool], timeout: float) -> bool:
    """Block until ``pred(reports, health)`` holds after one of the service's polls that
    sent frames (at least 10 Hz, also while every send fails); False on timeout."""
    hit = threading.Event()

    def check(reports) -> None:
        if not hit.is_set() and pred(reports, service.health()):
            hit.set()
    unsubscribe = service.subscribe_reports(check)
    try:
        return hit.wait(timeout)
    finally:
        unsubscribe()


def all_valid(reports, health) -> bool:
    return bool(reports) and all(r.valid for r in reports)


def health_numbers(line: str) -> dict[str, int]:
    """The counters of a health line (``frames read 12, decoded 10, ...``) by name."""
    out = {}
    for part in re.split(r"[,;] ", line):
        m = re.fullmatch(r"(?:stopped; )?([a-z][a-z ]*?) (\d+)", part.strip())
        if m:
            out[m.group(1)] = int(m.group(2))
    return out


def warm_up(rec: Recorder, frames: Sequence[Frame], match: Callable[[Frame], bool],
            channel: str, tmp: Path, timeout_s: float = 900) -> int:
    """Bring a daemon that has just started up to speed before the drive is played.

    The daemon's observer loads its compiled estimator (numba's on-disk cache) at the first
    complete inputs and at the first valid report, not at start-up: under a second on a PC,
    6 s with an empty cache, 30-40 s in an emulated VM, while the frames wait in the queue
    and the estimates go out late and stale. So canplayer plays the drive's first 0.3 s
    (inputs only), again each time the daemon has answered, until it answers with a valid
    estimate while the shot lasts. Then the inputs stay silent for longer than the engine's
    ``GAP_RESEED_S``, so the drive played next restarts the estimators, from the slow
    states of these tenths of a second of the same drive: its estimates differ from a fresh
    start's by 0.1-0.4 kPa after 5 s (measured offline), by far more in the first 2 s, where
    a fresh estimator swings by up to 10 %. Returns the number of shots."""
    try:
        from tirevs.engine.engine import GAP_RESEED_S
    except ImportError:
        GAP_RESEED_S = 0.0
    shot = [f for f in frames if f.t < frames[0].t + 0.3 and match(f)]
    path = write_log(tmp / "warm-up.log", shot)
    deadline = time.monotonic() + timeout_s

    def answer(f: Frame) -> bool:
        return f.is_extended and f.source == DAEMON_SA and f.pgn == PGN_TIREVS_EST

    n = 0
    while True:
        n += 1
        start = len(rec.frames)
        rc, err = finish(player(path, channel, timeout_s=60), 90)
        assert rc == 0, f"canplayer failed ({rc}): {err}"
        last = rec.wait_for(lambda f: (f.arbitration_id, f.data) ==
                            (shot[-1].arbitration_id, shot[-1].data), 30, start)
        assert last is not None, "candump did not see the warm-up frames"
        t_last = last.t
        if rec.wait_for(lambda f, t=t_last: answer(f) and est_status(f) == 0 and f.t < t + 0.15,
                        0.5, start) is not None:
            break
        left = deadline - time.monotonic()
        assert left > 0 and rec.wait_for(lambda f, t=t_last: answer(f) and f.t > t, left,
                                         start) is not None, \
            f"the daemon did not answer {n} warm-up shots within {timeout_s:g} s"
    gap = last.t + GAP_RESEED_S + 0.5 - time.time()
    if gap > 0:
        time.sleep(gap)  # a silence the engine must see, not a synchronisation
    return n


def tirevs_command(*args: str) -> list[str]:
    """``tirevs ARGS`` with this interpreter (no console-script shim: it costs seconds in an
    emulated VM)."""
    return [sys.executable, "-m", "tirevs", *args]


def simulate_args(out_dir: Path, duration_s: float = DRIVE_S) -> list[str]:
    """``tirevs simulate`` arguments of the drive every test plays."""
    return ["simulate", str(CONFIG), str(SCENARIO), "--duration", f"{duration_s:g}",
            "--log", str(out_dir / "drive.log"), "--truth", str(out_dir / "truth.csv"),
            "--log-channel", LOG_IFACE]
