"""What SocketCAN's time stamps do to the estimator, offline (no interface needed).

On a real bus, and with canplayer on a vcan, frames do not arrive at their nominal
instants: an ECU is late, a loaded bus or host delays one frame, and the next comes close
behind. The daemon takes the kernel's receive time stamps as they are. Here the drive is
replayed through the engine with one HRW frame every few seconds arriving 0.1 ms after the
EEC1 frame that normally follows it 2.5 ms later (a frame 2.6 ms late, which canplayer in a
VM produces several times a minute), against the drive as logged. Moving a wheel-speed
sample by 2.6 ms should move the pressure estimate by hardly anything (the wheel turns at a
constant speed). (It moved it by 1-3 % while the EKF's jump detector filtered on the time
since any input rather than since the last wheel speed; fixed in ekf_step.)
"""

from __future__ import annotations

import numpy as np
import vcanlib

PGN_HRW, PGN_EEC1 = 0xFE6E, 0xF004


def test_a_late_wheel_speed_frame_barely_moves_the_pressure(drive):
    from tirevs.config import load_service_config
    config = load_service_config(vcanlib.CONFIG)
    frames = drive["frames"]
    t0 = frames[0].t
    late = set()
    for k, f in enumerate(frames):
        nxt = next((g for g in frames[k + 1:k + 40] if g.pgn == PGN_EEC1), None)
        if f.pgn == PGN_HRW and nxt is not None and (f.t - t0) % 5.0 < 0.02 and f.t - t0 > 4:
            late.add(k)
            assert 0.002 < nxt.t - f.t < 0.003  # the simulator's phases: EEC1 2.5 ms later
    assert len(late) >= 3
    moved = sorted((f._replace(t=f.t + 0.0026) if k in late else f
                    for k, f in enumerate(frames)), key=lambda f: f.t)
    base = vcanlib.trajectory(config, frames)
    test = vcanlib.trajectory(config, moved)
    # (where the pressure is published in both: nan while it is not available)
    diffs = [np.abs(test.values[loc][:, 0] - np.interp(test.t, base.t, base.values[loc][:, 0]))
             for loc in base.values]
    assert all(np.isfinite(d).mean() > 0.9 for d in diffs)
    worst = max(float(np.nanmax(d)) for d in diffs)
    # a sample 2.6 ms late in a steady drive: less than 10 TIREVS_EST steps (0.5 kPa)
    assert worst < 0.5, f"pressure moved by {worst:.1f} kPa ({worst / 8.2:.2f} %)"
