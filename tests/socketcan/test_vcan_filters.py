"""Kernel filters: the daemon on an interface flooded with traffic it does not read.

``tirevs run`` opens its bus with receive filters on the input PGNs (and the address-claim
PGNs), which SocketCAN applies in the kernel: other frames never reach the process. Two
``cangen`` flood the interface beside the drive canplayer plays: 29-bit frames with
incrementing identifiers (priority 0, PGNs 0x0000-0x00FF, none an input) and 11-bit frames
with random identifiers, some thousands of frames per second together. The daemon (in this
process, as ``tirevs run`` builds it) must read exactly the drive's input frames, count
nothing as ignored, drop nothing, and estimate as a replay of what it received does.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
import vcanlib
from vcanlib import report

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]

#: drive played [s]
PLAY_S = 12.0
#: unrelated frames per second the test wants at least ("several thousand")
MIN_FLOOD_PER_S = 2000


def test_kernel_filters_keep_unrelated_traffic_out(channel, drive, config, decoder, daemon,
                                                   tmp_path, caplog):
    t0 = drive["frames"][0].t
    log, played = vcanlib.cut_log(drive["frames"], tmp_path / "part.log", t_to=t0 + PLAY_S)
    filters = vcanlib.daemon_filters(config)
    match = vcanlib.filter_matcher(filters)
    # record only what the daemon may read and what it sends (candump keeps up with the
    # flood in the kernel; a Python reader of every frame would not, in a VM)
    rec = vcanlib.Recorder(channel, vcanlib.candump_filters(filters)
                           + [vcanlib.daemon_candump_filter(config)])
    service, engine = daemon()
    rec.sync()
    rx0, tx_drop0 = (vcanlib.link_stat(channel, n) for n in ("rx_packets", "rx_dropped"))
    m0 = time.monotonic()
    flood = [vcanlib.cangen(channel, "-e", "-I", "i", "-L", "8", "-D", "r", "-g", "1", "-c", "20"),
             vcanlib.cangen(channel, "-I", "r", "-L", "8", "-D", "r", "-g", "1", "-c", "2")]
    try:
        t_play = time.time()
        rc, err = vcanlib.finish(vcanlib.player(log, channel, timeout_s=PLAY_S + 60),
                                 PLAY_S + 90)
        assert rc == 0, f"canplayer failed ({rc}): {err}"
        alive = [g.poll() is None for g in flood]
    finally:
        ends = [vcanlib.stop(g) for g in flood]
    elapsed = time.monotonic() - m0
    rx = vcanlib.link_stat(channel, "rx_packets") - rx0
    rx_dropped = vcanlib.link_stat(channel, "rx_dropped") - tx_drop0
    last_in = vcanlib.wait_played(rec, [f for f in played if match(f)], t_play)
    delivered = vcanlib.socket_matches(channel, filters)  # before the socket closes
    assert service.stop(60)
    frames = [f for f in rec.stop() if f.t >= t_play]
    vcanlib.keep("filters.recording.log", frames)
    assert all(alive), f"cangen ended early: {ends}"
    h = service.health()

    ours = len(played) + sum(1 for f in frames if f.source == vcanlib.DAEMON_SA
                             and f.is_extended)
    flood_per_s = (rx - ours) / elapsed
    n_inputs = sum(map(match, played))
    report(f"kernel filters on {channel}: {rx - ours} unrelated frames from cangen in "
           f"{elapsed:.1f} s ({flood_per_s:,.0f} frames/s) beside {len(played)} frames of "
           f"the drive; the daemon read {h['frames_read']} (the drive's inputs: "
           f"{n_inputs}), queue drops {h['queue_drops']}; kernel rx_dropped {rx_dropped}")
    assert flood_per_s >= MIN_FLOOD_PER_S, (
        f"cangen sent only {flood_per_s:.0f} frames/s (at the lowest CPU priority: is the "
        "machine busy?)")
    # only the filtered identifiers reached the daemon: exactly the drive's inputs
    assert h["frames_read"] == n_inputs, (
        f"the daemon read {h['frames_read']} of the {n_inputs} input frames; the kernel "
        f"passed {delivered} to its socket"
        + (f": {delivered - h['frames_read']} were lost in the socket's receive buffer, "
           "which its health line does not show" if delivered == n_inputs else ""))
    assert h["ignored"] == 0 and h["queue_drops"] == 0 and h["bus_errors"] == 0, h
    # ... and its health line says so
    lines = [r.getMessage() for r in caplog.records if r.name == "tirevs.daemon.service"
             and r.levelno == logging.INFO and "stopped; frames read" in r.getMessage()]
    assert lines, [r.getMessage() for r in caplog.records]
    said = vcanlib.health_numbers(lines[-1].split("stopped; ", 1)[1])
    assert said["frames read"] == n_inputs and said["ignored"] == 0, said
    assert said["queue drops"] == 0, said

    # the estimates are unaffected: those of a replay of what the daemon received (at
    # its time stamps) ...
    assert [(f.arbitration_id, f.data) for f in engine.frames_in] == \
        [(f.arbitration_id, f.data) for f in played if match(f)]
    vcanlib.keep("filters.engine-inputs.log", engine.frames_in)
    rep = vcanlib.trajectory(config, engine.frames_in)
    assert h["rejected"] == rep.rejected, (h["rejected"], rep.rejected)
    live = vcanlib.estimates(vcanlib.outputs(frames), decoder)
    assert set(live) == {0x10, 0x11}, sorted(live)
    # ... and within the bus issue's tolerances of the truth
    tmap = vcanlib.TimeMap([f for f in played if match(f)],
                           [f for f in frames if f.source != vcanlib.DAEMON_SA
                            or not f.is_extended])
    off = vcanlib.estimates(vcanlib.offline_replay(config, log, tmp_path / "replay-log").frames,
                            decoder)
    rep_est = vcanlib.estimates(rep.out, decoder)
    verdicts = []
    for loc, est in live.items():
        n_valid = int((est.status == 0).sum())
        assert n_valid >= 8 * (last_in.t - t_play - 1.0), (loc, n_valid)
        x = vcanlib.explain(est, rep, loc)
        report(f"wheel 0x{loc:02X} under the flood, live vs replay of the frames received: "
               f"{x.line()}")
        assert x.n == n_valid and np.all(x.worst_lsb <= 1.0 + 1e-6), x
        verdicts.append(vcanlib.truth_verdict(
            f"wheel 0x{loc:02X} under the flood", est._replace(t=tmap(est.t)),
            rep_est[loc]._replace(t=tmap(rep_est[loc].t)), off[loc],
            drive["truth_by_loc"][loc], min_n=5 * (PLAY_S - vcanlib.STEADY_AFTER_S)))
    lat = vcanlib.latencies(engine.polls, vcanlib.outputs(frames))
    report(vcanlib.latency_line(f"under the flood ({flood_per_s:,.0f} frames/s of unrelated "
                                f"traffic)", lat))
    vcanlib.settle(verdicts)
