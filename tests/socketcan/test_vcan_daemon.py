"""``tirevs run`` on a SocketCAN interface, fed by ``canplayer``, recorded by ``candump``.

The drive is a candump log made by ``tirevs simulate`` (the paper's truck at 14 m/s, nominal
pressure, with the simulator's unrelated traffic). canplayer plays it onto the interface in
real time while ``tirevs run -i socketcan -c CHANNEL`` runs as its own process; ``candump -L``
records the whole bus; cantools decodes the daemon's TIREVS_EST frames with
dbc/tirevs-outputs.dbc alone.

A daemon that has just started is slow at first: its observer loads the compiled estimator
(numba's cache) at the first complete inputs, which takes under a second on a PC, 6 s with
an empty cache and 30-40 s in an emulated VM; the frames wait in the receive queue meanwhile
(none is lost) and the estimates that go out while it catches up are late and so marked
stale. So the daemon is brought up to speed first (:func:`vcanlib.warm_up`), and the drive
comparisons are in the steady state, from 5 s into the drive.

What agreement is achievable, measured here:

* Against a replay of the *recording* (the frames with the kernel time stamps the daemon
  saw, warm-up included): the same trajectory. Every published estimate is, within one
  TIREVS_EST step (rounding), the replayed state after one of the input frames received
  just before it. Not always the last one: the daemon computes an estimate when it polls
  after a frame, at the frame's time stamp plus its queue delay, and sends it a little
  later; a replay polls at the frame's own time stamp, and so may take its 10 Hz sample one
  frame later.
* Against a replay of the *log* (the log's time stamps, no warm-up): the live estimates are
  stamped with the kernel's time, mapped to the log's through the recorded inputs.
  canplayer keeps the log's relative timing only to its 1 ms sleep loop (in a VM frames are
  late by up to tens of ms), so the observer integrates over slightly different steps, and
  it restarted from the warm-up's slow states: estimate by estimate the two differ by up to
  a few kPa (the change one frame makes, 0.2 %), each live estimate is within a few steps of
  the replay's state after one of the frames before it; far inside the bus issue's
  tolerances.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import vcanlib
from vcanlib import report

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(1200)]

class Daemon:
    """``tirevs run CONFIG -i socketcan -c CHANNEL`` as a process, its log read by a thread."""

    def __init__(self, channel: str, timeout_s: float = 1500):
        self.lines: list[str] = []
        self.listening = threading.Event()
        self.proc = subprocess.Popen(
            ["timeout", "-k", "10", str(timeout_s),
             *vcanlib.tirevs_command("run", str(vcanlib.CONFIG), "-i", "socketcan", "-c",
                                     channel)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            if "listening on" in line:
                self.listening.set()
        self.listening.set()  # ended: whoever waits sees it is not running

    def stop(self) -> int:
        """SIGTERM (as a service manager would): the daemon stops cleanly, exit 0."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # timeout(1) passes it on
        try:
            rc = self.proc.wait(60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(10)
        self._thread.join(10)
        return rc

    def health(self) -> dict[str, int]:
        last = [ln for ln in self.lines if "stopped; frames read" in ln]
        assert last, "no final health line:\n" + "\n".join(self.lines[-20:])
        return vcanlib.health_numbers(last[-1].split("stopped; ", 1)[1])


def test_tirevs_run_matches_truth_and_offline_replay(channel, drive, config, decoder,
                                                     tmp_path):
    played = drive["frames"]
    filters = vcanlib.daemon_filters(config)
    match = vcanlib.filter_matcher(filters)
    rec = vcanlib.Recorder(channel)
    exact = vcanlib.KernelRecorder(channel, filters)
    t_start = time.monotonic()
    daemon = Daemon(channel)
    try:
        # while the daemon starts (half a minute in a VM): the offline replays of the log
        off_log = vcanlib.offline_replay(config, drive["log"], tmp_path / "replay-log")
        traj_log = vcanlib.trajectory(config, played)
        assert daemon.listening.wait(600) and daemon.proc.poll() is None, \
            "tirevs run did not start:\n" + "\n".join(daemon.lines)
        t_listen = time.monotonic() - t_start
        rec.sync()
        shots = vcanlib.warm_up(rec, played, match, channel, tmp_path)
        t_warm = time.monotonic() - t_start
        t_drive = time.time()  # the kernel stamps frames with CLOCK_REALTIME
        rc, err = vcanlib.finish(vcanlib.player(drive["log"], channel,
                                                timeout_s=drive["duration_s"] + 60),
                                 drive["duration_s"] + 90)
        assert rc == 0, f"canplayer failed ({rc}): {err}"
        last_in = vcanlib.wait_played(rec, [f for f in played if match(f)], t_drive)
    finally:
        daemon_rc = daemon.stop()
        everything = rec.stop()
        received = exact.stop()
    log_text = "\n".join(daemon.lines)
    vcanlib.keep("tirevs-run.recording.log", everything)
    vcanlib.keep("tirevs-run.stderr.txt", log_text)
    assert daemon_rc == 0, log_text
    assert "Traceback" not in log_text and " ERROR " not in log_text, log_text
    theirs = [f for f in everything if f.source != vcanlib.DAEMON_SA or not f.is_extended]
    frames = [f for f in everything if f.t >= t_drive]
    # what the daemon received (warm-up included), replayed at its time stamps
    rep = vcanlib.trajectory(config, received)

    # the daemon read exactly the inputs: the kernel filters kept the rest out; it refused
    # what a replay of what it received refuses (canplayer's late frames, sent in a burst)
    h = daemon.health()
    assert h["frames read"] == len(received) == sum(map(match, theirs)), (h, log_text)
    assert h["ignored"] == 0 and h["queue drops"] == 0, (h, log_text)
    assert h["rejected"] == rep.rejected, (h, rep.rejected)
    assert h["send errors"] == 0 and h["bus errors"] == 0, (h, log_text)

    tmap = vcanlib.TimeMap(played, frames)
    lag = tmap.lag_s * 1e3
    report(f"tirevs run: listening {t_listen:.1f} s after its start, up to speed after "
           f"{t_warm:.1f} s ({shots} warm-up shots)")
    report(f"canplayer on {channel}: {len(played)} frames over {drive['duration_s']:.0f} s; "
           f"kernel time minus log time (from the first frame): median {np.median(lag):.2f} "
           f"ms, p99 {np.percentile(lag, 99):.2f} ms, max {lag.max():.2f} ms; the daemon "
           f"refused {h['rejected']} of {h['frames read']} input frames (bursts), a replay "
           f"of the log {off_log.rejected}")

    live = vcanlib.estimates(vcanlib.outputs(frames), decoder)
    assert set(live) == {0x10, 0x11}, sorted(live)
    off = vcanlib.estimates(off_log.frames, decoder)
    rep_est = {loc: e._replace(t=tmap(e.t))
               for loc, e in vcanlib.estimates(rep.out, decoder).items()}
    verdicts = []
    for loc, est in live.items():
        name = f"wheel 0x{loc:02X}"
        n_valid = int((est.status == 0).sum())
        # 10 Hz over the drive, valid from its first complete set of inputs (80 %: on a
        # loaded machine some go out stale, late behind their inputs)
        assert n_valid >= 8 * (last_in.t - t_drive - 0.5), (loc, n_valid)
        # the same trajectory as a replay of what it received
        x_rec = vcanlib.explain(est, rep, loc)
        report(f"{name} live vs replay of the frames received: {x_rec.line()}")
        assert x_rec.n == n_valid and np.all(x_rec.worst_lsb <= 1.0 + 1e-6), x_rec
        # a replay of the log: the log's time base, a fresh start
        in_log = est._replace(t=tmap(est.t))
        steady = in_log.where(in_log.t - vcanlib.EPOCH_S >= vcanlib.STEADY_AFTER_S)
        x_log = vcanlib.explain(steady, traj_log, loc)
        report(f"{name} live vs replay of the log, steady state: {x_log.line()}")
        a = vcanlib.agreement(steady, off[loc])
        report(f"{name} live vs replay of the log ({off_log.how}), steady state, estimate by "
               f"estimate: {a.line()}")
        assert a.unmatched == 0 and a.n == int((steady.status == 0).sum()), a
        verdicts.append(vcanlib.log_verdict(name, a, vcanlib.agreement(
            rep_est[loc].where(rep_est[loc].t - vcanlib.EPOCH_S >= vcanlib.STEADY_AFTER_S),
            off[loc])))
        # the bus issue's tolerances: pressure within 1 % (every sample), radius within
        # 0.1 % (mean), in the steady state
        verdicts.append(vcanlib.truth_verdict(
            name, in_log, rep_est[loc], off[loc], drive["truth_by_loc"][loc],
            min_n=5 * (drive["duration_s"] - vcanlib.STEADY_AFTER_S - 1)))
    vcanlib.settle(verdicts)
