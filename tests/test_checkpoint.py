"""Checkpoints: atomic writes, SIGKILL at any moment, corrupt/incompatible/old files, resume."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from framegen import frames_from_sim
from scenarios import short

from tirevs.config import load_service_config
from tirevs.engine.checkpoint import (
    CheckpointError,
    WheelCheckpoint,
    read_checkpoint,
    remove_leftovers,
    write_checkpoint,
)
from tirevs.engine.engine import Engine
from tirevs.sim import simulate

ROOT = Path(__file__).resolve().parent.parent
WHEELS = [WheelCheckpoint(0x10, 31.5, 8.31, 0.4, 0.01, 2),
          WheelCheckpoint(0x11, 30.9, 8.29, 0.5, 0.01, 3)]


def test_round_trip_and_rejections(tmp_path):
    p = tmp_path / "ck.json"
    write_checkpoint(p, WHEELS, wall_time_s=1000.0, fp="abc")
    assert read_checkpoint(p, fp="abc", now_wall_s=1010.0, max_age_s=60.0) == WHEELS
    assert [f.name for f in tmp_path.iterdir()] == ["ck.json"]  # no temp file left
    with pytest.raises(CheckpointError, match="another estimator"):
        read_checkpoint(p, fp="xyz", now_wall_s=1010.0, max_age_s=60.0)
    with pytest.raises(CheckpointError, match="1000 s old"):
        read_checkpoint(p, fp="abc", now_wall_s=2000.0, max_age_s=60.0)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        read_checkpoint(tmp_path / "none.json", fp="abc", now_wall_s=0.0, max_age_s=60.0)
    for junk in (b"{", b"[]", json.dumps({"version": 1}).encode(),
                 json.dumps({"version": 1, "fingerprint": "abc", "wall_time_s": 1000.0,
                             "wheels": [{"location": 16}]}).encode()):
        p.write_bytes(junk)
        with pytest.raises(CheckpointError, match="corrupt"):
            read_checkpoint(p, fp="abc", now_wall_s=1000.0, max_age_s=60.0)
    p.write_text(json.dumps({"version": 99}))
    with pytest.raises(CheckpointError, match="version 99"):
        read_checkpoint(p, fp="abc", now_wall_s=1000.0, max_age_s=60.0)


def test_failed_write_keeps_the_previous(tmp_path, monkeypatch):
    p = tmp_path / "ck.json"
    write_checkpoint(p, WHEELS, wall_time_s=1.0, fp="abc")
    before = p.read_bytes()

    def boom(*a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_checkpoint(p, WHEELS[:1], wall_time_s=2.0, fp="abc")
    assert p.read_bytes() == before
    assert [f.name for f in tmp_path.iterdir()] == ["ck.json"]


WRITER = """
import sys, itertools
from tirevs.engine.checkpoint import WheelCheckpoint, write_checkpoint
path = sys.argv[1]
print("ready", flush=True)
for i in itertools.count():
    ws = [WheelCheckpoint(0x10 + k, 20.0 + i % 50, 8.0 + k, 0.1, 0.01, 2) for k in range(40)]
    write_checkpoint(path, ws, wall_time_s=float(i), fp="kill")
"""


@pytest.mark.timeout(120)
def test_sigkill_at_any_moment_leaves_a_valid_checkpoint(tmp_path):
    p = tmp_path / "ck.json"
    rng = random.Random(5)
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE,
                                text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.05, 0.4))  # the moment of the kill, on purpose random
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        if p.exists():
            wheels = read_checkpoint(p, fp="kill", now_wall_s=1e6, max_age_s=1e9)
            assert len(wheels) == 40
    assert p.exists()
    # what a kill mid-write leaves (temporaries never renamed) goes at the next start
    left = len(list(tmp_path.glob(".ck.json.*.tmp")))
    (tmp_path / ".ck.json.abc123.tmp").write_text("{")
    (tmp_path / ".other.json.abc123.tmp").write_text("{")
    assert remove_leftovers(p) == left + 1
    assert [f.name for f in tmp_path.iterdir() if f.name.endswith(".tmp")] == [
        ".other.json.abc123.tmp"]


def test_engine_resumes_the_slow_states(paper_scenario):
    cfg = load_service_config(ROOT / "configs" / "paper-truck-virtual.yaml")
    r = simulate(short(paper_scenario, duration_s=30.0, period_s=0.02))
    frames = frames_from_sim(r)
    first = Engine(cfg)
    for t, arb, data in frames:
        first.on_frame(arb, data, t)
    saved = first.checkpoint()
    assert len(saved) == 2
    # after 30 s on CAN rates T is known only to a few degC; the checkpoint carries that
    ck = saved[0]
    assert abs(ck.temperature_degc - r.temperature[-1]) < 3 * ck.sd_temperature_degc
    assert abs(ck.pressure_bar - r.pressure[-1]) < 3 * ck.sd_pressure_bar + 0.01
    # a new engine seeded from the checkpoint starts from the saved T and P (and their
    # covariance), not from the ambient temperature and the reference pressure
    resumed, fresh = Engine(cfg), Engine(cfg)
    assert resumed.resume(saved) == 2
    fake = [WheelCheckpoint(w.location, 60.0, 7.5, 0.3, 0.01, 3) for w in saved]
    resumed.resume(fake)
    for eng in (resumed, fresh):
        for t, arb, data in frames[:20]:
            eng.on_frame(arb, data, t)
    x_res = resumed.wheels.wheels[0].est.state
    x_new = fresh.wheels.wheels[0].est.state
    assert abs(x_res[2] - 60.0) < 1.0 and abs(x_new[2] - 25.0) < 1.0
    assert resumed.wheels.wheels[0].monitor.level == 3  # the warning survives the restart
    assert resumed.fingerprint == fresh.fingerprint
