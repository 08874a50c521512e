"""J1939-81 address claim (winning and losing against a contender) and the rate limit."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from framegen import frames_from_sim
from scenarios import short

from tirevs.config import load_service_config
from tirevs.daemon.service import Service
from tirevs.engine.engine import Engine
from tirevs.j1939.address import AddressClaimer, ClaimState, J1939Name, TokenBucket
from tirevs.j1939.ids import NULL_ADDRESS, j1939_id
from tirevs.sim import simulate

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
OURS = J1939Name()
STRONGER = dataclasses.replace(OURS, identity_number=1)        # lower value: wins
WEAKER = dataclasses.replace(OURS, identity_number=0x1FFFFF)   # higher value: loses


def test_name_layout():
    n = J1939Name(identity_number=0x12345, manufacturer_code=0x3AB, ecu_instance=5,
                  function_instance=17, function=200, vehicle_system=100,
                  vehicle_system_instance=9, industry_group=1, arbitrary_address_capable=True)
    v = n.value
    assert v & 0x1FFFFF == 0x12345 and v >> 21 & 0x7FF == 0x3AB
    assert v >> 32 & 7 == 5 and v >> 35 & 31 == 17 and v >> 40 & 0xFF == 200
    assert v >> 49 & 0x7F == 100 and v >> 56 & 15 == 9 and v >> 60 & 7 == 1 and v >> 63 == 1
    assert n.to_bytes() == v.to_bytes(8, "little")
    with pytest.raises(ValueError, match="function must be 0-255"):
        J1939Name(function=256)


def test_claim_state_machine():
    c = AddressClaimer(OURS, 0x33)
    [(arb, data)] = c.start(0.0)
    assert arb == 0x18EEFF33 and data == OURS.to_bytes()
    c.poll(0.2)
    assert not c.may_send
    c.poll(0.25)
    assert c.may_send
    # a weaker contender gets our claim again; a request is answered with it
    assert c.on_frame(j1939_id(60928, 0x33, 6, 0xFF), WEAKER.to_bytes(), 1.0) == [(arb, data)]
    assert c.on_frame(j1939_id(59904, 0x80, 6, 0x33), b"\x00\xee\x00", 1.1) == [(arb, data)]
    assert c.on_frame(j1939_id(59904, 0x80, 6, 0x44), b"\x00\xee\x00", 1.1) == []
    assert c.may_send
    # a stronger one takes the address: "cannot claim" from the null address, then silence
    [(arb2, data2)] = c.on_frame(j1939_id(60928, 0x33, 6, 0xFF), STRONGER.to_bytes(), 2.0)
    assert arb2 & 0xFF == NULL_ADDRESS and data2 == OURS.to_bytes()
    assert c.state is ClaimState.LOST and not c.may_send
    assert c.on_frame(j1939_id(59904, 0x80, 6, 0xFF), b"\x00\xee\x00", 3.0) == [(arb2, data2)]


def _engine_run(extra=(), **output):
    cfg = load_service_config(CONFIG)
    if output:
        cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, **output))
    eng = Engine(cfg)
    from tirevs.sim import PAPER_SCENARIO, load_scenario
    frames = frames_from_sim(simulate(short(load_scenario(PAPER_SCENARIO), duration_s=10.0,
                                            period_s=0.02)))
    frames = sorted(list(frames) + list(extra), key=lambda f: f[0])
    out = []
    for t, arb, data in frames:
        eng.on_frame(arb, data, t)
        out.extend(eng.poll(t))
    return eng, out


def test_engine_claims_before_anything_else_and_yields_to_a_stronger_name():
    eng, out = _engine_run()
    assert out[0].kind == "claim" and out[0].arbitration_id == 0x18EEFF33
    assert all(f.t_s >= out[0].t_s + 0.25 for f in out[1:])
    assert sum(f.kind == "estimate" for f in out) > 150
    contender = (5.0, j1939_id(60928, 0x33, 6, 0xFF), STRONGER.to_bytes())
    eng, out = _engine_run([contender])
    after = [f for f in out if f.t_s >= 5.0]
    assert [f.kind for f in after] == ["claim"]
    assert after[0].arbitration_id & 0xFF == NULL_ADDRESS
    assert eng.claimer.lost_to == STRONGER.value
    weaker = (5.0, j1939_id(60928, 0x33, 6, 0xFF), WEAKER.to_bytes())
    eng, out = _engine_run([weaker])
    after = [f for f in out if f.t_s >= 5.0]
    assert after[0].kind == "claim" and after[0].arbitration_id == 0x18EEFF33
    assert sum(f.kind == "estimate" for f in after) > 80


def test_rate_limit_bounds_what_is_sent():
    eng, out = _engine_run(max_frames_per_s=5.0)
    sent = [f for f in out if f.kind != "claim"]
    span = out[-1].t_s - out[0].t_s
    # a token bucket: at most burst + rate * time
    assert len(sent) <= eng.publisher.bucket.burst + 5.0 * span + 1
    assert eng.stats.rate_limited > 0
    b = TokenBucket(10.0, 2)
    assert [b.take(0.0) for _ in range(3)] == [True, True, False]
    assert b.take(0.1) and not b.take(0.1)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("contender, silenced", [(STRONGER, True), (WEAKER, False)])
def test_contending_node_on_the_virtual_bus(contender, silenced):
    cfg = load_service_config(CONFIG)
    channel = f"claim-{uuid.uuid4().hex}"
    cfg = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, channel=channel))
    peer = can.Bus(interface="virtual", channel=channel)
    service = Service(cfg)
    stop = threading.Event()
    seen: list[can.Message] = []

    def feed():
        from tirevs.sim import PAPER_SCENARIO, load_scenario
        frames = frames_from_sim(simulate(short(load_scenario(PAPER_SCENARIO), duration_s=4.0,
                                                period_s=0.02)))
        sender = can.Bus(interface="virtual", channel=channel)
        t0 = time.monotonic()
        for t, arb, data in frames:
            if stop.wait(max(0.0, t - (time.monotonic() - t0))):
                break
            sender.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
        sender.shutdown()

    service.start()
    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        deadline = time.monotonic() + 20
        # wait for our claim and the first estimates, then contend
        while time.monotonic() < deadline:
            msg = peer.recv(0.5)
            if msg is not None and msg.arbitration_id & 0xFF in (0x33, NULL_ADDRESS):
                seen.append(msg)
                if sum(m.arbitration_id >> 8 & 0xFFFF == 0xFF42 for m in seen) >= 4:
                    break
        assert seen[0].arbitration_id == 0x18EEFF33
        peer.send(can.Message(arbitration_id=j1939_id(60928, 0x33, 6, 0xFF),
                              data=contender.to_bytes(), is_extended_id=True))
        after = []
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            msg = peer.recv(0.2)
            if msg is not None and msg.arbitration_id & 0xFF in (0x33, NULL_ADDRESS):
                after.append(msg)
    finally:
        stop.set()
        th.join(10)
        service.stop()
        peer.shutdown()
    estimates = [m for m in after if m.arbitration_id >> 8 & 0xFFFF == 0xFF42]
    claims = [m for m in after if m.arbitration_id >> 16 & 0xFF == 0xEE]
    if silenced:
        assert claims and claims[0].arbitration_id & 0xFF == NULL_ADDRESS
        # at most the frames already queued when the claim was lost
        assert len(estimates) <= 4
    else:
        assert claims and claims[0].arbitration_id == 0x18EEFF33
        assert len(estimates) >= 20
