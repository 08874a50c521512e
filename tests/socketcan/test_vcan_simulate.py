"""``tirevs simulate -i socketcan -c CHANNEL``: the bus simulator sending onto SocketCAN.

The command as the README documents it, run in this process (``tirevs.cli.main``: the same
code as the console script without another interpreter start, which costs half a minute in
an emulated VM), in real time for a few seconds with its own log beside the bus; candump
records the interface. The frames on the bus must be the log's, in order. How close to real
time they go out is printed, not asserted: in an emulated VM the simulator's Python (a
cantools encode per frame) cannot keep up with 280 frames/s and falls seconds behind.
"""

from __future__ import annotations

import numpy as np
import pytest
import vcanlib
from vcanlib import report

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]

SIM_S = 3.0


def test_simulate_sends_its_log_onto_socketcan(channel, jit, tmp_path, capsys):
    from tirevs.cli import main
    rec = vcanlib.Recorder(channel)
    rec.sync()
    log = tmp_path / "sim.log"
    rc = main(["simulate", str(vcanlib.CONFIG), str(vcanlib.SCENARIO), "-i", "socketcan",
               "-c", channel, "--realtime", "--duration", f"{SIM_S:g}", "--log", str(log),
               "--log-channel", vcanlib.LOG_IFACE])
    out = capsys.readouterr().out
    got = rec.stop()
    assert rc == 0, out
    assert "send errors 0" in out, out
    written = vcanlib.read_log(log)
    assert len(written) > 250 * SIM_S, len(written)
    assert [(f.arbitration_id, f.data) for f in got] == \
        [(f.arbitration_id, f.data) for f in written]
    lag = np.array([(g.t - got[0].t) - (w.t - written[0].t) for g, w in zip(got, written)])
    report(f"tirevs simulate -i socketcan -c {channel} --realtime: {len(got)} frames on the "
           f"bus as in its log; kernel time minus log time: median {1e3 * np.median(lag):.2f}"
           f" ms, p99 {1e3 * np.percentile(lag, 99):.2f} ms, max {1e3 * lag.max():.2f} ms"
           f" ({out.splitlines()[0] if out else ''})")
