"""The daemon's Prometheus metrics (tirevs.daemon.metrics): the textfile collector's
``*.prom`` file and the HTTP endpoint, read back with prometheus-client's own parser."""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import can
import pytest
from framegen import steady_drive
from prometheus_client.parser import text_string_to_metric_families

from tirevs.config import ServiceSettings, load_dataclass, load_service_config
from tirevs.daemon.metrics import metric_families, metrics_text
from tirevs.daemon.service import Service
from tirevs.errors import ConfigError, TirevsError

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"

pytestmark = pytest.mark.timeout(60)


def parse(text: str) -> dict[str, dict[tuple, float]]:
    """{family name: {sorted label items: value}} with prometheus-client's parser (counter
    families are named without ``_total`` there)."""
    out: dict[str, dict[tuple, float]] = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out.setdefault(s.name, {})[tuple(sorted(s.labels.items()))] = s.value
    return out


def wheel_key(name: str, location: int) -> tuple:
    return (("location", f"0x{location:02X}"), ("wheel", name))


def wait_until(svc: Service, predicate, timeout_s: float = 15.0) -> None:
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
                assert remaining > 0, f"not reached within {timeout_s} s: {svc.health()}"
                cond.wait(remaining)
    finally:
        unsubscribe()


@pytest.fixture
def channel() -> str:
    return f"tirevs-prom-{uuid.uuid4()}"


@pytest.fixture
def truck(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    tasks = [bus.send_periodic(m, p) for m, p in steady_drive()]
    yield bus
    for t in tasks:
        t.stop()
    bus.shutdown()


def metrics_config(channel: str, path: Path, port: int | None = None):
    cfg = load_service_config(CONFIG).with_bus(channel=channel)
    return dataclasses.replace(cfg, service=dataclasses.replace(
        cfg.service, metrics_file=str(path), status_period_s=0.02, metrics_port=port))


def test_the_metrics_file_carries_the_running_daemons_values(tmp_path, channel, truck):
    path = tmp_path / "tirevs.prom"
    svc = Service(metrics_config(channel, path))
    svc.start()
    try:
        assert path.is_file()  # written before start() returns, like the status file
        wait_until(svc, lambda h: h["frames_sent"] > 20 and len(h["wheels"]) == 2
                   and all(w["valid"] for w in h["wheels"]))
        # the status thread rewrites the file every 20 ms: wait for one written after now
        seen = path.stat().st_mtime_ns
        wait_until(svc, lambda h: path.stat().st_mtime_ns != seen)
        running = parse(path.read_text())
        assert running["tirevs_running"][()] == 1
        assert running["tirevs_frames_received_total"][()] > 0
        assert all(v == 1 for v in running["tirevs_tire_estimate_valid"].values())
    finally:
        assert svc.stop()
    # stopped: the status thread's last write is the final state, which health() still gives
    metrics = parse(path.read_text())
    h = svc.health()
    assert metrics["tirevs_running"][()] == 0
    for name, key in (("tirevs_frames_received_total", "frames_read"),
                      ("tirevs_frames_decoded_total", "decoded"),
                      ("tirevs_frames_sent_total", "frames_sent"),
                      ("tirevs_estimate_frames_sent_total", "estimates_sent"),
                      ("tirevs_receive_queue_drops_total", "queue_drops"),
                      ("tirevs_send_drops_total", "send_drops"),
                      ("tirevs_estimator_resets_total", "resets"),
                      ("tirevs_bus_errors_total", "bus_errors")):
        assert metrics[name][()] == h[key], name
    assert h["frames_sent"] > 20
    rejected = metrics.get("tirevs_frames_rejected_total", {})
    assert {dict(k)["reason"]: v for k, v in rejected.items()} == h["rejected_by_reason"]
    reports = {r.name: r for r in svc.latest_reports()}
    assert set(reports) == {"rear-left", "rear-right"}
    for name, r in reports.items():
        key = wheel_key(name, r.location)
        e = r.estimate
        assert metrics["tirevs_tire_estimate_valid"][key] == 1
        assert metrics["tirevs_tire_pressure_pascals"][key] == pytest.approx(e.pressure_pa,
                                                                             rel=1e-12)
        # a quantity not available is NaN in the report and in the metric
        for metric, x in (("tirevs_tire_temperature_celsius", e.temperature_degc),
                          ("tirevs_tire_rolling_radius_meters", e.radius_m),
                          ("tirevs_tire_rolling_resistance_ratio", e.crr)):
            got = metrics[metric][key]
            assert got == x or (math.isnan(got) and math.isnan(x)), metric
        assert metrics["tirevs_tire_warning_level"][key] == 0  # no warning
        # the paper's truck at 50 km/h: its nominal 7.5 bar, 0.48 m, a crr of some 0.006
        assert r.quantities.pressure == r.quantities.radius == "ok"
        assert 6.0e5 < e.pressure_pa < 9.0e5 and 0.45 < e.radius_m < 0.51
        assert r.quantities.crr != "ok" or 0.001 < e.crr < 0.02


def test_the_metrics_endpoint_serves_the_same_families(tmp_path, channel, truck):
    path = tmp_path / "tirevs.prom"
    svc = Service(metrics_config(channel, path, port=0))
    svc.start()
    try:
        port = svc.metrics_port
        assert port
        wait_until(svc, lambda h: len(h["wheels"]) == 2 and all(w["valid"] for w in h["wheels"]))
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as resp:
            assert resp.status == 200
            served = parse(resp.read().decode("utf-8"))
        in_file = parse(path.read_text())
        assert set(served) >= set(in_file)
        key = wheel_key("rear-left", 0x10)
        assert served["tirevs_tire_estimate_valid"][key] == 1
        assert 6.0e5 < served["tirevs_tire_pressure_pascals"][key] < 9.0e5
        assert served["tirevs_frames_received_total"][()] > 0
    finally:
        assert svc.stop()
    assert svc.metrics_port is None
    with pytest.raises(urllib.error.URLError):  # closed with the service
        urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2)


def test_the_text_format_escapes_labels_and_writes_nan_for_invalid_wheels():
    h = {"state": "running", "wheels": [
        {"name": 'odd "name"\\x', "location": 0x21, "valid": False, "warning": 7,
         "pressure_kpa": None}]}
    text = metrics_text(metric_families(h))
    m = parse(text)
    key = wheel_key('odd "name"\\x', 0x21)
    assert math.isnan(m["tirevs_tire_pressure_pascals"][key])
    assert math.isnan(m["tirevs_tire_warning_level"][key])
    assert m["tirevs_tire_estimate_valid"][key] == 0
    assert m["tirevs_frames_received_total"][()] == 0
    # counters are typed as counters, every name once
    types = {f.name: f.type for f in text_string_to_metric_families(text)}
    assert types["tirevs_frames_received"] == "counter"
    assert types["tirevs_tire_pressure_pascals"] == "gauge"
    assert text.count("# TYPE ") == len(types)


@pytest.mark.parametrize("key,value,message", [
    ("metrics_file", "relative.prom", "absolute path ending in .prom"),
    ("metrics_file", "/run/tirevs/tirevs.txt", "absolute path ending in .prom"),
    ("metrics_port", 70000, "0-65535"),
])
def test_metrics_settings_are_checked(key, value, message):
    with pytest.raises(ConfigError, match=rf"^x\.yaml: service\.{key}: .*{message}"):
        load_dataclass(ServiceSettings, {key: value}, "x.yaml", "service")


def test_an_unwritable_metrics_file_or_a_taken_port_fails_the_start(tmp_path, channel):
    svc = Service(metrics_config(channel, tmp_path / "no-such-dir" / "tirevs.prom"))
    with pytest.raises(TirevsError, match=r"cannot write the metrics file .*no-such-dir.*"
                       r"\(service\.metrics_file\)"):
        svc.start()
    assert svc.bus is None  # checked before the bus is opened
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    try:
        port = taken.getsockname()[1]
        svc = Service(metrics_config(channel, tmp_path / "tirevs.prom", port=port))
        with pytest.raises(TirevsError, match=rf"cannot serve metrics on 127\.0\.0\.1:{port}"):
            svc.start()
        assert svc.stopped  # the threads it had started are gone again
    finally:
        taken.close()
