"""Input rates (issue 11, part 4): a sender faster than the J1939 default rate is legal and
keeps every frame (a 10 Hz VDS, a 10 ms HRW); a babbling node or a bridged duplicate is
still dropped and counted (the burst rule of tirevs/engine/admission.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from tirevs.config import load_service_config
from tirevs.j1939.codec import Codec
from tirevs.j1939.ids import PGN_HRW, PGN_VDS, pgn_of
from tirevs.logs.candump import CandumpWriter
from tirevs.replay.session import ReplayJob, ReplayOptions, replay_log
from tirevs.resources import CONFIG_DIR, DBC_DIR
from tirevs.sim import load_scenario
from tirevs.sim.vehicle import load_vehicle
from tirevs.sim.vehicle_traffic import VehicleSimulator

SCENARIO = Path(__file__).parent / "fixtures" / "rates-tractor-trailer-60s.yaml"


def _config(folder: Path) -> Path:
    """The drive axle's two wheel ends (HRW rear), VDS as the speed reference."""
    cfg = {
        "dbc": {"inputs": [str(DBC_DIR / "tirevs-inputs.dbc")],
                "outputs": [str(DBC_DIR / "tirevs-outputs.dbc")],
                "context": [str(DBC_DIR / "tirevs-context.dbc")]},
        "truck": str(CONFIG_DIR / "paper-truck.yaml"),
        "speed_reference": "VDS.gnss_speed_mps",
        "torque": {"engine_reference_torque_nm": 3000.0, "axle_ratio": 3.08,
                   "driveline_efficiency": 0.95, "gear_ratio": 1.0, "driven_wheels": 4},
        "wheels": [{"name": "left", "location": 0x10, "speed_signal": "HRW.rear_left_mps",
                    "brake_radius_m": 0.5, "driven": True},
                   {"name": "right", "location": 0x13, "speed_signal": "HRW.rear_right_mps",
                    "brake_radius_m": 0.5, "driven": True}],
        # the trailer gateway's EBC2 is a second sender of EBC2: pin the tractor's
        "input_sources": {"EBC2": 0x0B},
    }
    path = folder / "rates.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """The one-minute drive's frames (VDS at 10 Hz) and a config reading them."""
    folder = tmp_path_factory.mktemp("rates")
    config = load_service_config(_config(folder))
    sc = load_scenario(SCENARIO)
    codec = Codec.from_files([DBC_DIR / "tirevs-inputs.dbc"], [DBC_DIR / "tirevs-outputs.dbc"])
    frames = list(VehicleSimulator(load_vehicle(sc.vehicle), sc, codec).frames())
    return folder, config, frames


def _replay(folder: Path, config, frames, name: str):
    log = folder / f"{name}.log"
    with CandumpWriter(log, "can0") as out:
        for t, arb, data in sorted(frames, key=lambda f: f[0]):
            out.write(t, arb, data)
    job = ReplayJob(log, folder / f"{name}.estimates.csv", folder / f"{name}.tirevs.log")
    return replay_log(config, job, ReplayOptions())


def _count(frames, pgn: int) -> int:
    return sum(1 for _, arb, _ in frames if pgn_of(arb) == pgn)


def _used(summary, name: str) -> int:
    return next(p.frames for p in summary.inputs if p.name == name)


def test_a_10_hz_vds_keeps_every_frame(drive):
    folder, config, frames = drive
    n_vds = _count(frames, PGN_VDS)
    assert n_vds == 600  # 10 Hz for 60 s: the truck file's rate
    s = _replay(folder, config, frames, "vds10")
    assert _used(s, "VDS") == n_vds
    assert s.rejected_by_reason.get("BURST", 0) == 0
    assert s.rejected_by_reason.get("DUPLICATE", 0) == 0


def test_a_10_ms_hrw_with_jitter_keeps_every_frame(drive):
    folder, config, frames = drive
    rng = np.random.default_rng(5)
    hrw = [f for f in frames if pgn_of(f[1]) == PGN_HRW]
    # a brake controller at 10 ms: a frame between each two of the 20 ms ones, each of
    # them up to 2.5 ms early or late (queued behind other traffic)
    extra = [(t + 0.010 + rng.uniform(-0.0025, 0.0025), arb, data) for t, arb, data in hrw]
    s = _replay(folder, config, frames + extra, "hrw10")
    assert _used(s, "HRW") == 2 * len(hrw)
    assert s.rejected_by_reason.get("BURST", 0) == 0


def test_bursts_and_babbling_are_still_dropped_and_counted(drive):
    folder, config, frames = drive
    vds = [f for f in frames if pgn_of(f[1]) == PGN_VDS]
    # every tenth VDS frame followed 0.5 ms later by another with a different speed
    bursts = [(t + 0.0005, arb, bytes([data[0], data[1], data[2] ^ 0x40]) + data[3:])
              for t, arb, data in vds[::10]]
    # a babbling brake controller: HRW every 0.5 ms for 100 ms (a frame's time at 250 kbit/s)
    hrw_arb, hrw_data = next((arb, data) for _, arb, data in frames if pgn_of(arb) == PGN_HRW)
    babble = [(40.0 + 0.0005 * k + 1e-5, hrw_arb, hrw_data) for k in range(200)]
    s = _replay(folder, config, frames + bursts + babble, "bursts")
    assert _used(s, "VDS") == len(vds)
    n_hrw = _count(frames, PGN_HRW)
    admitted_hrw = _used(s, "HRW")
    # within the 100 ms babble (5 genuine frames in it, one more just after it at most
    # lost) at most one frame per 4 ms (BURST_MAX_INTERVAL_S) is used
    assert n_hrw - 6 <= admitted_hrw <= n_hrw - 5 + 100 / 4 + 1
    rejected = s.rejected_by_reason.get("BURST", 0) + s.rejected_by_reason.get("DUPLICATE", 0)
    assert rejected == len(bursts) + n_hrw + len(babble) - admitted_hrw
    assert s.rejected_by_reason.get("BURST", 0) >= len(bursts)
