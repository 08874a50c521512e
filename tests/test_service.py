"""The daemon (tirevs.daemon.service) on python-can's ``virtual`` interface.

Each test uses its own channel name. A "truck" bus on the same channel sends the inputs
(cantools-encoded from ``dbc/tirevs-inputs.dbc``) with python-can's own cyclic tasks at
their J1939 periods, and receives what the service publishes (decoded with
``dbc/tirevs-outputs.dbc``).

Clock: the virtual bus stamps each frame with the sender's ``time.time()`` at ``send``
(``test_virtual_bus_stamps_frames_with_the_senders_clock``), so the service sees the wall
clock and the inputs are driven in real time; estimates and TIRE1 carry the publisher's
``time.time()`` the same way. Running faster than real time would need the senders to use
``preserve_timestamps=True`` and a simulated clock; real time keeps the staleness checks
meaningful and the file still runs in about 20 s.

Synchronisation is by ``recv(timeout)``, Events, and the service's report callbacks (called
after every poll that sends frames, so at least at 10 Hz), never by sleeping.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import pytest

from tirevs.config import load_service_config
from tirevs.daemon.run import run_service
from tirevs.daemon.service import Service
from tirevs.engine.engine import Engine, WheelReport
from tirevs.errors import TirevsError

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
IN_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-inputs.dbc"))
OUT_DB = cantools.database.load_file(str(ROOT / "dbc" / "tirevs-outputs.dbc"),
                                     frame_id_mask=0x03FFFF00)
LOCATIONS = (0x10, 0x11)  # rear-left, rear-right in the config
SPEED_MPS = 14.0
BRAKE_RADIUS_M = 0.48  # the config's brake_radius_m: HRW speed = omega * 0.48 m
TORQUE_PCT = 76.0  # 2 N m per percent with gear ratio 1.0: ~152 N m holds 14 m/s
STATUS_OK, STATUS_STALE = 0, 1
NO_WARNING, NOT_AVAILABLE = 2, 7

pytestmark = pytest.mark.timeout(60)


def input_message(name: str, **signals: float) -> can.Message:
    """An input frame with the given signals (the others 0), as its ECU would send it."""
    msg = IN_DB.get_message_by_name(name)
    data = msg.encode({s.name: signals.get(s.name, 0) for s in msg.signals})
    return can.Message(arbitration_id=msg.frame_id & 0x1FFFFFFF, is_extended_id=True,
                       data=data)


def hrw(kmh: float = SPEED_MPS * 3.6) -> can.Message:
    return input_message("HRW", FrontLeftWheelSpeed=kmh, FrontRightWheelSpeed=kmh,
                         RearLeftWheelSpeed=kmh, RearRightWheelSpeed=kmh)


def steady_drive() -> list[tuple[can.Message, float]]:
    """(frame, period [s]) of a steady drive at 14 m/s with all six input PGNs."""
    kmh = SPEED_MPS * 3.6
    return [(hrw(kmh), 0.02),
            (input_message("EEC1", ActualEnginePercentTorque=TORQUE_PCT, EngineSpeed=1200), 0.02),
            (input_message("CCVS1", WheelBasedVehicleSpeed=kmh), 0.1),
            (input_message("ETC2", TransActualGearRatio=1.0, TransCurrentGear=12), 0.1),
            (input_message("EBC2", FrontAxleSpeed=kmh, RelSpeedFrontLeft=0,
                           RelSpeedFrontRight=0, RelSpeedRear1Left=0, RelSpeedRear1Right=0,
                           RelSpeedRear2Left=0, RelSpeedRear2Right=0), 0.1),
            (input_message("VDS", NavigationBasedVehicleSpeed=kmh, Pitch=0), 1.0)]


UNRELATED = [  # ids no input PGN matches: DM1, EEC2, TIRE1 of a real TPMS, an 11-bit id
    can.Message(arbitration_id=0x18FECA00, data=bytes(8)),
    can.Message(arbitration_id=0x0CF00300, data=bytes(8)),
    can.Message(arbitration_id=0x18FEF433, data=bytes(8)),
    can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)),
]


class Truck:
    """The other ECUs: a virtual bus that sends the inputs and receives the outputs."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self._tasks: list = []

    def drive(self) -> None:
        self._tasks = [self.bus.send_periodic(m, p) for m, p in steady_drive()]

    def park(self) -> None:
        """Stop sending every input."""
        for task in self._tasks:
            task.stop()
        self._tasks = []

    def outputs(self, until, timeout_s: float = 10.0) -> list[tuple[can.Message, str, dict]]:
        """Receive and decode outputs until ``until(received)`` is true (or the timeout)."""
        received: list[tuple[can.Message, str, dict]] = []
        deadline = time.monotonic() + timeout_s
        while not until(received):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"condition not met within {timeout_s} s; got {len(received)} "
                            "frames")
            msg = self.bus.recv(min(remaining, 0.5))
            if msg is not None:
                db_msg = OUT_DB.get_message_by_frame_id(msg.arbitration_id)
                received.append((msg, db_msg.name, db_msg.decode(msg.data,
                                                                 decode_choices=False)))
        return received

    def drain(self) -> list[can.Message]:
        out = []
        while (msg := self.bus.recv(0)) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self.park()
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"tirevs-test-{uuid.uuid4()}"


@pytest.fixture
def truck(channel):
    t = Truck(channel)
    yield t
    t.close()


@pytest.fixture
def services():
    """Make services; every one is stopped after the test, passed or failed."""
    made: list[Service] = []

    def make(cfg, **kwargs) -> Service:
        svc = Service(cfg, **kwargs)
        made.append(svc)
        return svc
    yield make
    for svc in made:
        assert svc.stop(15.0), "service did not stop"


REPEATS = ("DUPLICATE", "BURST")


def _faults(h: dict) -> int:
    """Rejected frames other than the repeats a periodic sender's catch-up produces."""
    return h["rejected"] - sum(h["rejected_by_reason"].get(k, 0) for k in REPEATS)


def config(channel: str, *, tire_period_s: float = 1.0, interface: str | None = None,
           **service):
    """The paper truck on ``channel``; TIRE1 every second so that tests need not wait 10 s."""
    cfg = load_service_config(CONFIG).with_bus(interface=interface, channel=channel)
    return dataclasses.replace(
        cfg, output=dataclasses.replace(cfg.output, tire_period_s=tire_period_s),
        service=dataclasses.replace(cfg.service, **service))


def wait_for(svc: Service, predicate, timeout_s: float = 10.0) -> bool:
    """Wait until ``predicate(svc.health())``, re-checked at each report callback."""
    cond = threading.Condition()

    def wake(_reports) -> None:
        with cond:
            cond.notify_all()
    unsubscribe = svc.subscribe_reports(wake)
    deadline = time.monotonic() + timeout_s
    try:
        with cond:
            while not predicate(svc.health()):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                cond.wait(remaining)
        return True
    finally:
        unsubscribe()


def estimates(received, location, status=None):
    return [(m, d) for m, name, d in received if name == "TIREVS_EST"
            and d["TireLocation"] == location and (status is None
                                                   or d["EstimatorStatus"] == status)]


def tire1(received, location, valid=None):
    out = [(m, d) for m, name, d in received if name == "TIRE1" and d["TireLocation"] == location]
    if valid is not None:
        out = [(m, d) for m, d in out if (m.data[1] != 0xFF) == valid]
    return out


def our_threads(channel: str) -> list[threading.Thread]:
    """The threads of a service on ``channel``: ours and the Notifier's."""
    return [t for t in threading.enumerate() if channel in t.name and "Cyclic" not in t.name]


# ------------------------------------------------------------------------------------------


def test_virtual_bus_stamps_frames_with_the_senders_clock(channel):
    """What clock the daemon sees on the virtual bus (python-can 4.6): the sender's
    ``time.time()`` at ``send``, or with ``preserve_timestamps=True`` the sender's own
    ``Message.timestamp``."""
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    tx_keep = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        before = time.time()
        tx.send(can.Message(timestamp=123.25, arbitration_id=1, data=b"\x01"))
        after = time.time()
        msg = rx.recv(1.0)
        assert before <= msg.timestamp <= after
        tx_keep.send(can.Message(timestamp=123.25, arbitration_id=1, data=b"\x02"))
        assert rx.recv(1.0).timestamp == 123.25
    finally:
        for b in (rx, tx, tx_keep):
            b.shutdown()


def test_steady_drive_publishes_estimates_at_10_hz_and_tire1(channel, truck, services,
                                                             caplog):
    caplog.set_level(logging.INFO, logger="tirevs.daemon.service")
    svc = services(config(channel, health_period_s=0.5))
    seen: list = []
    svc.subscribe_reports(seen.append)
    svc.start()
    truck.drive()

    def enough(rx) -> bool:
        return all(len(estimates(rx, loc, STATUS_OK)) >= 21 and tire1(rx, loc, valid=True)
                   for loc in LOCATIONS)
    rx = truck.outputs(enough, timeout_s=15.0)

    for loc in LOCATIONS:
        est = estimates(rx, loc, STATUS_OK)
        t = [m.timestamp for m, _ in est]
        gaps = [b - a for a, b in itertools.pairwise(t)]
        # the engine keeps the 100 ms phase; a single gap jitters by the observer's tick
        assert (t[-1] - t[0]) / len(gaps) == pytest.approx(0.1, abs=0.01)
        assert all(0.05 < g < 0.15 for g in gaps), gaps
        _, d_est = est[-1]
        assert d_est["EstimateQuality"] <= 5
        # the first TIRE1 goes out once the address is claimed (250 ms after the first
        # frame): "not available" if the estimator had not all its inputs yet, else the
        # estimate; either way the status and the threshold agree
        first, d_first = tire1(rx, loc)[0]
        assert (first.data[1] == 0xFF) == (d_first["TirePressureThresholdDetection"]
                                          == NOT_AVAILABLE)
        _, d_tire = tire1(rx, loc, valid=True)[-1]
        assert d_tire["TirePressureThresholdDetection"] == NO_WARNING
        assert d_tire["TireStatus"] == 0
        # no warning means a loss below 20 % of the reference (TIRE2's required pressure)
        required = [d["RequiredTirePressure"] for _, name, d in rx
                    if name == "TIRE2" and d["TireLocation"] == loc][-1]
        assert 0.8 * required < d_est["TirePressure"] < 1.2 * required

    reports = svc.latest_reports()
    assert [r.name for r in reports] == ["rear-left", "rear-right"]
    assert all(isinstance(r, WheelReport) and r.valid for r in reports)
    with pytest.raises(dataclasses.FrozenInstanceError):
        reports[0].valid = False  # type: ignore[misc]
    assert seen and all(isinstance(s, tuple) for s in seen)

    truck.park()
    assert svc.stop()
    ids = [m.arbitration_id for m, _, _ in rx] + [m.arbitration_id for m in truck.drain()]
    est_id = OUT_DB.get_message_by_name("TIREVS_EST").frame_id & 0x1FFFFFFF
    h = svc.health()
    assert h["state"] == "stopped" and h["failure"] is None
    assert h["frames_read"] == h["frames"] == h["decoded"] + h["rejected"]
    assert h["decoded"] > 100
    # python-can's cyclic sender may repeat a frame at once when its thread starts late: the
    # engine drops such repeats as DUPLICATE/BURST (tests/test_engine.py); nothing else
    assert _faults(h) == h["ignored"] == h["queue_drops"] == 0
    assert h["send_errors"] == h["send_drops"] == h["bus_errors"] == 0
    # the virtual bus delivers every frame
    assert h["frames_sent"] == len(ids)
    assert h["estimates_sent"] == ids.count(est_id)
    assert [w["valid"] for w in h["wheels"]] == [True, True]
    lines = [r.getMessage() for r in caplog.records if r.name == "tirevs.daemon.service"
             and r.getMessage().startswith("frames read")]
    assert lines and "rear-left valid" in lines[-1] and "queue drops 0" in lines[-1]


def test_unrelated_ids_are_filtered_on_the_bus_the_service_opens(channel, truck, services):
    svc = services(config(channel))
    svc.start()
    for msg in UNRELATED * 5:
        truck.bus.send(msg)
    for _ in range(5):
        truck.bus.send(hrw())
    truck.bus.send(input_message("CCVS1", WheelBasedVehicleSpeed=50.0))
    # frames arrive in order: once the six inputs are through, so is everything before
    assert wait_for(svc, lambda h: h["frames"] >= 6)
    h = svc.health()
    assert h["frames_read"] == h["frames"] == 6
    # used, or dropped as repeats (the five HRW frames come at once), never ignored
    assert h["decoded"] + h["rejected"] == 6 and h["decoded"] >= 2
    assert set(h["rejected_by_reason"]) <= set(REPEATS)
    assert h["ignored"] == 0


def test_unrelated_ids_are_ignored_on_a_bus_without_filters(channel, truck, services):
    bus = can.Bus(interface="virtual", channel=channel)  # no filters: all frames come in
    try:
        svc = services(config(channel), bus=bus)
        svc.start()
        for msg in UNRELATED * 5:
            truck.bus.send(msg)
        short = hrw()
        short.data, short.dlc = short.data[:4], 4
        truck.bus.send(short)
        for _ in range(5):
            truck.bus.send(hrw())
        truck.bus.send(input_message("CCVS1", WheelBasedVehicleSpeed=50.0))
        assert wait_for(svc, lambda h: h["decoded"] + h["rejected"] >= 7)
        h = svc.health()
        assert h["ignored"] == len(UNRELATED) * 5
        assert {k: v for k, v in h["rejected_by_reason"].items()
                if k not in REPEATS} == {"SHORT_DLC": 1}
        assert h["frames"] == h["frames_read"] == len(UNRELATED) * 5 + 1 + 6
        assert svc.stop()
        bus.send(hrw())  # the caller's bus is left open
    finally:
        bus.shutdown()


def test_receive_queue_overflow_is_counted(channel, truck, services, caplog):
    svc = services(config(channel, queue_size=1))
    blocked, release, overflowed = threading.Event(), threading.Event(), threading.Event()

    class Spy(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            if "receive queue full" in record.getMessage():
                overflowed.set()
    spy = Spy()
    logging.getLogger("tirevs.daemon.service").addHandler(spy)

    def hold_observer(_reports) -> None:
        # runs on the observer thread: while it waits, nothing empties the receive queue
        if not blocked.is_set():
            blocked.set()
            release.wait(10.0)
    try:
        svc.subscribe_reports(hold_observer)
        svc.start()
        truck.bus.send(hrw())  # the first frame starts the bus clock: estimates are due
        assert blocked.wait(5.0)
        burst = 500
        for _ in range(burst):
            truck.bus.send(hrw())
        assert overflowed.wait(5.0)
        release.set()
        assert wait_for(svc, lambda h: h["frames_read"] == burst + 1)
        assert svc.stop()
    finally:
        release.set()
        logging.getLogger("tirevs.daemon.service").removeHandler(spy)
    h = svc.health()
    assert h["queue_drops"] >= 1
    assert h["frames"] + h["queue_drops"] == h["frames_read"] == burst + 1  # none silent


def test_an_observer_behind_its_queue_does_not_call_the_inputs_stale(channel, truck, services):
    # The observer thread held up (a busy gateway, a neighbour holding the GIL) for three
    # times the stale time: the frames wait in the receive queue, the bus had no gap. Bus
    # time is the frames' own, not the last frame's plus the time it waited.
    cfg = config(channel)
    svc = services(cfg)
    ready, held = threading.Event(), threading.Event()

    def hold_observer(reports) -> None:
        if ready.is_set() and not held.is_set():
            held.set()
            time.sleep(3 * cfg.service.stale_multiple * 0.02)  # HRW's stale time x 3
    svc.subscribe_reports(hold_observer)
    svc.start()
    truck.drive()
    truck.outputs(lambda rx: all(estimates(rx, loc, STATUS_OK) for loc in LOCATIONS))
    truck.drain()
    ready.set()
    assert held.wait(5.0)
    # a second of estimates after the hold-up: the backlog, then the live ones
    rx = truck.outputs(lambda rx: all(len(estimates(rx, loc)) >= 15 for loc in LOCATIONS))
    for loc in LOCATIONS:
        assert [d["EstimatorStatus"] for _, d in estimates(rx, loc)] == [STATUS_OK] * len(
            estimates(rx, loc))


def test_stale_inputs_make_outputs_not_available_then_recover(channel, truck, services):
    cfg = config(channel)
    svc = services(cfg)
    svc.start()
    truck.drive()
    truck.outputs(lambda rx: all(estimates(rx, loc, STATUS_OK) and tire1(rx, loc, valid=True)
                                 for loc in LOCATIONS))

    truck.park()
    t_stop = time.time()
    rx = truck.outputs(lambda rx: all(len(estimates(rx, loc, STATUS_STALE)) >= 5
                                      and tire1(rx, loc, valid=False) for loc in LOCATIONS))
    # stale bound: stale_multiple periods of the slowest input the estimate needs (CCVS1,
    # ETC2: 100 ms), plus one estimate period, plus the observer's tick
    bound_s = cfg.service.stale_multiple * 0.1 + 0.1 + 0.05
    for loc in LOCATIONS:
        first, d = estimates(rx, loc, STATUS_STALE)[0]
        assert first.timestamp - t_stop < bound_s
        assert first.data[1:3] == b"\xff\xff"  # pressure not available
        assert d["EstimateQuality"] == 7
        # estimates go on at 10 Hz while the inputs are missing
        later = [m.timestamp for m, _ in estimates(rx, loc, STATUS_STALE)]
        assert (later[-1] - later[0]) / (len(later) - 1) == pytest.approx(0.1, abs=0.02)
        m, d = tire1(rx, loc, valid=False)[-1]
        assert m.timestamp - t_stop < cfg.output.tire_period_s + bound_s
        assert m.data[1] == 0xFF and m.data[2:4] == b"\xff\xff"  # pressure, temperature
        assert d["TirePressureThresholdDetection"] == NOT_AVAILABLE

    truck.drive()
    t_back = time.time()
    rx = truck.outputs(lambda rx: all(estimates(rx, loc, STATUS_OK) and tire1(rx, loc, valid=True)
                                      for loc in LOCATIONS))
    for loc in LOCATIONS:
        m, _ = estimates(rx, loc, STATUS_OK)[0]
        assert m.timestamp - t_back < 0.5
        _, d = tire1(rx, loc, valid=True)[-1]
        assert d["TirePressureThresholdDetection"] == NO_WARNING


def test_stop_joins_every_thread_and_shuts_the_bus_down(channel, truck, services):
    svc = services(config(channel))
    svc.start()
    names = {t.name for t in our_threads(channel)}
    assert any(n.startswith("tirevs-observer") for n in names)
    assert any(n.startswith("tirevs-publisher") for n in names)
    assert any(n.startswith("Notifier") for n in names)
    truck.drive()
    assert wait_for(svc, lambda h: h["estimates_sent"] >= 4)
    t0 = time.monotonic()
    assert svc.stop()
    assert time.monotonic() - t0 < 2.0
    assert our_threads(channel) == []
    assert svc.health()["state"] == "stopped"
    with pytest.raises(can.CanOperationError):
        svc.bus.send(hrw())  # shut down
    assert svc.stop()  # idempotent


def test_bus_errors_are_counted_and_the_service_goes_on(channel, truck, services, caplog):
    caplog.set_level(logging.INFO, logger="tirevs.daemon.service")

    class FlakyBus(can.interfaces.virtual.VirtualBus):
        """Raises in the first three receives and sends, as a SocketCAN bus with a full
        transmit queue does (ENOBUFS)."""

        recv_failures = send_failures = 3

        def _recv_internal(self, timeout):
            if self.recv_failures:
                self.recv_failures -= 1
                raise can.CanOperationError("Error receiving: interface down")
            return super()._recv_internal(timeout)

        def send(self, msg, timeout=None):
            if self.send_failures:
                self.send_failures -= 1
                raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer "
                                            "space available")
            super().send(msg, timeout)

    bus = FlakyBus(channel=channel)
    try:
        svc = services(config(channel), bus=bus)

        def broken(_reports):
            raise RuntimeError("subscriber bug")
        svc.subscribe_reports(broken)
        svc.start()
        truck.drive()
        rx = truck.outputs(lambda rx: len(estimates(rx, LOCATIONS[0], STATUS_OK)) >= 3)
        assert rx
        assert svc.stop()
    finally:
        bus.shutdown()
    h = svc.health()
    assert h["failure"] is None
    assert h["bus_errors"] == 3 and "interface down" in h["last_bus_error"]
    assert h["send_errors"] == 3 and "No buffer space" in h["last_send_error"]
    msgs = [r.getMessage() for r in caplog.records if r.name == "tirevs.daemon.service"]
    # rate limited: the first of each is logged, the next two within 10 s are not
    assert sum("CAN receive error" in m for m in msgs) == 1
    assert sum("CAN send failed" in m for m in msgs) == 1
    assert sum("subscriber" in m for m in msgs) == 1  # logged once, then unsubscribed


def test_run_service_for_a_duration_returns_0(channel):
    t0 = time.monotonic()
    assert run_service(CONFIG, channel=channel, duration_s=0.5) == 0
    assert 0.5 <= time.monotonic() - t0 < 5.0
    assert our_threads(channel) == []


def test_a_bug_in_the_engine_stops_the_service_with_exit_code_1(channel, truck, monkeypatch,
                                                                caplog):
    def boom(self, *args, **kwargs):
        raise ZeroDivisionError("engine bug")
    monkeypatch.setattr(Engine, "on_frame", boom)
    truck.drive()  # cyclic tasks on their own threads while run_service blocks this one
    t0 = time.monotonic()
    assert run_service(CONFIG, channel=channel, duration_s=30.0) == 1
    assert time.monotonic() - t0 < 5.0  # stopped itself at the first frame
    assert our_threads(channel) == []
    assert any("observer thread failed" in r.getMessage() and r.exc_info
               for r in caplog.records)


def test_run_service_names_the_interface_and_channel_it_cannot_open():
    with pytest.raises(TirevsError) as info:
        run_service(CONFIG, interface="no-such-interface", channel="can9", duration_s=0.1)
    msg = str(info.value)
    assert "no-such-interface" in msg and "can9" in msg and "\n" not in msg


SOCKETCAN = os.environ.get("TIREVS_TEST_CHANNEL") or (
    "vcan0" if Path("/sys/class/net/vcan0").exists() else None)


@pytest.mark.socketcan
@pytest.mark.skipif(SOCKETCAN is None,
                    reason="no SocketCAN interface (set TIREVS_TEST_CHANNEL or create vcan0)")
def test_socketcan_filters_in_the_kernel(services):
    svc = services(config(SOCKETCAN, interface="socketcan"))
    svc.start()
    tx = can.Bus(interface="socketcan", channel=SOCKETCAN)
    try:
        for msg in UNRELATED * 5:
            tx.send(msg)
        for _ in range(5):
            tx.send(hrw())
        tx.send(input_message("CCVS1", WheelBasedVehicleSpeed=50.0))
        assert wait_for(svc, lambda h: h["frames"] >= 6)
        # other nodes may be on a real bus, but nothing unrelated gets past the filters
        assert svc.health()["ignored"] == 0
        est_pgn = OUT_DB.get_message_by_name("TIREVS_EST").frame_id & 0x03FFFF00
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            msg = tx.recv(0.5)
            if msg is not None and msg.arbitration_id & 0x03FFFF00 == est_pgn:
                break
        else:
            pytest.fail("no TIREVS_EST frame on the bus")
    finally:
        tx.shutdown()


SIGNAL_SCRIPT = """
import logging, sys
from tirevs.config import load_service_config
from tirevs.daemon.run import install_signal_handlers
from tirevs.daemon.service import Service
logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
svc = Service(load_service_config(sys.argv[1]).with_bus(channel=sys.argv[2]))
install_signal_handlers(svc)
svc.start()
print("ready", flush=True)
svc.run_forever()
sys.exit(0 if svc.stopped and svc.failure is None else 1)
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_service_with_exit_code_0(signum, channel):
    proc = subprocess.Popen([sys.executable, "-c", SIGNAL_SCRIPT, str(CONFIG), channel],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "tirevs.daemon.service: stopped;" in err and "Traceback" not in err
