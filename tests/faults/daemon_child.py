"""A daemon process for the signal tests: ``python daemon_child.py CHECKPOINT PERIOD_S``.

python-can's virtual bus lives inside one process, so the simulated truck runs here too, on
a thread beside the daemon, in real time. The daemon is the real one: :class:`Service` with
its signal handlers (SIGTERM and SIGINT stop it, SIGHUP reloads), checkpointing to
CHECKPOINT every PERIOD_S. Prints ``ready`` once the first checkpoint is on disk, and exits
as ``tirevs run`` does: 0 after a requested stop, 1 after an internal error.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import threading
import time
import uuid
from pathlib import Path

from can import Message
from can.interfaces.virtual import VirtualBus

from tirevs.config import load_service_config
from tirevs.daemon.run import install_signal_handlers
from tirevs.daemon.service import Service
from tirevs.sim import BusSimulator, load_scenario

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str]) -> int:
    checkpoint, period = Path(argv[0]), float(argv[1])
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    channel = f"child-{uuid.uuid4().hex[:8]}"
    cfg = load_service_config(ROOT / "configs" / "paper-truck-virtual.yaml")
    cfg = dataclasses.replace(
        cfg, bus=dataclasses.replace(cfg.bus, channel=channel),
        service=dataclasses.replace(cfg.service, checkpoint_file=str(checkpoint),
                                    checkpoint_period_s=period))
    svc = Service(cfg)
    install_signal_handlers(svc)
    stop = threading.Event()
    sc = dataclasses.replace(load_scenario(ROOT / "configs" / "scenarios" / "nominal-10min.yaml"),
                             duration_s=600.0)

    def truck() -> None:
        # stamped on the wall clock at the simulated instants, as a receiving kernel would
        bus = VirtualBus(channel=channel, preserve_timestamps=True)
        t0, wall0 = time.monotonic(), time.time()
        try:
            for t, arb, data in BusSimulator(cfg, sc, background=False).frames():
                delay = t - (time.monotonic() - t0)
                if delay > 0 and stop.wait(delay):
                    return
                bus.send(Message(timestamp=wall0 + t, arbitration_id=arb, data=data,
                                 is_extended_id=True))
        finally:
            bus.shutdown()

    ready = threading.Event()

    def on_reports(_reports) -> None:
        if not ready.is_set() and svc.health()["checkpoints_written"]:
            ready.set()
    svc.subscribe_reports(on_reports)
    svc.start()
    th = threading.Thread(target=truck, daemon=True, name="child-truck")
    th.start()
    if ready.wait(30.0):
        print("ready", flush=True)
    svc.run_forever()
    stop.set()
    th.join(5.0)
    return 0 if svc.failure is None else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
