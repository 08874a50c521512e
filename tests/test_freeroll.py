"""Free-rolling wheels: the ``freeroll`` estimator, their configuration, and the engine's
per-wheel estimators, speed-reference scale and per-sender wheel-speed slots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from tirevs import model
from tirevs.config import load_service_config
from tirevs.daemon.status import wheel_health
from tirevs.engine.engine import Engine
from tirevs.engine.report import Reason
from tirevs.errors import ConfigError
from tirevs.estimators import InitialGuess, make_estimator
from tirevs.estimators.freeroll import free_slip
from tirevs.model import ModelParams
from tirevs.replay.outputs import csv_row

ROOT = Path(__file__).resolve().parent.parent
STEP = 1.0 / 256.0 / 3.6  # J1939's speed resolution [m/s]

pytestmark = pytest.mark.timeout(120)


def _free_wheel_drive(prm: ModelParams, t: np.ndarray, v: np.ndarray, p: np.ndarray,
                      temp: np.ndarray, noise: float = 1e-3, seed: int = 1):
    """A free-rolling wheel's speed [rad/s] at a known vehicle speed: the radius (12)-(13)
    and the free wheel's braking slip, with relative noise and HRW's quantisation."""
    pa = prm.to_array()
    radius = np.array([model.effective_radius(pp, vv, pa) for pp, vv in zip(p, v)])
    lam = np.array([free_slip(tt, pp, vv, vv / r, pa)
                    for tt, pp, vv, r in zip(temp, p, v, radius)])
    w = v / (radius * (1.0 - lam))
    w = w * (1.0 + noise * np.random.default_rng(seed).standard_normal(t.shape[0]))
    return np.round(w * 0.5 / STEP) * STEP / 0.5  # HRW at a 0.5 m brake radius


def _thermal_truth(prm, t, v, t0, t_amb):
    """Eqs. (9)-(11) integrated along the speed profile (the estimator has nothing else)."""
    pa = prm.to_array()
    out = np.empty(t.shape[0])
    x = t0
    for k in range(t.shape[0]):
        if k:
            dt = t[k] - t[k - 1]
            tsc = model.stationary_temperature(v[k], t_amb, pa)
            x += dt * (tsc - x) / model.time_constant(v[k], pa)
        out[k] = x
    return out


@pytest.mark.parametrize("a_r", [0.3, 0.015])
def test_freeroll_tracks_a_step_and_a_leak(a_r):
    prm = ModelParams(radius_pressure_pct_per_pct=a_r, nominal_pressure_bar=9.0,
                      loaded_radius_m=0.49, quarter_car_mass_kg=3500.0)
    dt = 0.02
    t = np.arange(0.0, 1200.0, dt)
    v = 20.0 + 3.0 * np.sin(t / 60.0)  # 0.05 m/s^2 at most
    p = np.where(t < 300.0, 9.0, 7.2)  # a sudden 20 % loss ...
    p = np.where(t > 600.0, 7.2 - 1.44 * np.clip((t - 600.0) / 400.0, 0.0, 1.0), p)  # a leak
    temp = _thermal_truth(prm, t, v, 15.0, 15.0)
    wm = _free_wheel_drive(prm, t, v, p, temp)
    vm = np.where(np.arange(t.shape[0]) % 5 == 0, np.round(v / STEP) * STEP, np.nan)
    est = make_estimator("freeroll", prm, t_ambient_degc=15.0)
    est.reset(InitialGuess(v[0], wm[0], 15.0, 9.0))
    r = est.run(t, vm, wm, np.full(t.shape[0], np.nan))
    err = np.abs(r.pressure - p) / p
    settled = (t > 60.0) & ~((t >= 300.0) & (t < 330.0))
    # the noise of one radius sample is 0.1 % / a_R of pressure (0.3 % at a_R 0.3, 7 % at
    # 0.015), averaged by the filter over its ~4 s memory at 50 Hz: a mean error of 1 %
    # leaves room for the lag on the leak (3.6e-3 bar/s) and nothing for a bias such as the
    # free wheel's slip (-0.08 % of radius: 5 % of pressure at a_R 0.015)
    assert np.mean(err[settled]) < (0.002 if a_r == 0.3 else 0.01)
    assert np.max(err[settled]) < (0.01 if a_r == 0.3 else 0.05)
    # the step is followed within 30 s (the jump detector re-opens the variance)
    after = (t > 330.0) & (t < 340.0)
    assert np.max(err[after]) < (0.01 if a_r == 0.3 else 0.05)
    # the temperature is the thermal model's; C_rr is not observable
    np.testing.assert_allclose(r.temperature, temp, atol=0.2)
    assert np.all(np.isnan(r.crr))


def _config(tmp_path, wheels, **extra):
    data = yaml.safe_load((ROOT / "configs" / "paper-truck-virtual.yaml").read_text())
    data["dbc"] = {k: [str(ROOT / "dbc" / Path(p).name) for p in v]
                   for k, v in {"context": ["tirevs-context.dbc"], **data["dbc"]}.items()}
    data["truck"] = str(ROOT / "configs" / "paper-truck.yaml")
    data["wheels"] = wheels
    data.update(extra)
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


FREE = {"name": "front-left", "location": 0x00, "speed_signal": "HRW.front_left_mps",
        "brake_radius_m": 0.5, "driven": False}
DRIVEN = {"name": "rear-left", "location": 0x10, "speed_signal": "HRW.rear_left_mps",
          "brake_radius_m": 0.48, "driven": True}


def test_config_accepts_free_wheels_and_checks_truck_overrides(tmp_path):
    cfg = load_service_config(_config(tmp_path, [
        DRIVEN, {**FREE, "truck_overrides": {"quarter_car_mass_kg": 3500.0}}]))
    assert not cfg.wheels[1].driven
    assert cfg.wheels[1].params(cfg.truck_params()).quarter_car_mass_kg == 3500.0
    for overrides, message in (
            ({"quarter_car_mass": 3500.0},
             "wheels[1].truck_overrides.quarter_car_mass: unknown key (did you mean "
             "quarter_car_mass_kg?"),
            ({"loaded_radius_m": "big"},
             "wheels[1].truck_overrides.loaded_radius_m: expected a number"),
            ({"loaded_radius_m": -0.5},
             "wheels[1].truck_overrides: loaded_radius_m must be > 0")):
        with pytest.raises(ConfigError) as err:
            load_service_config(_config(tmp_path, [DRIVEN, {**FREE,
                                                            "truck_overrides": overrides}]))
        assert message in str(err.value)
    with pytest.raises(ConfigError, match=r"wheels\[0\]\.source_address: must be 0-253"):
        load_service_config(_config(tmp_path, [{**FREE, "source_address": 300}]))


class Bus:
    """Frames of a truck at a constant speed with free-rolling wheels at known pressures."""

    def __init__(self, engine: Engine, v: float = 20.0, p_bar: float = 8.2,
                 noise: float = 1e-3) -> None:
        self.engine = engine
        self.codec = engine.codec
        self.v = v
        self.noise = noise
        self.rng = np.random.default_rng(3)
        prm = engine.params.to_array()
        radius = model.effective_radius(p_bar, v, prm)
        lam = free_slip(25.0, p_bar, v, v / radius, prm)
        self.wheel_mps = 0.5 * v / (radius * (1.0 - lam))  # at the 0.5 m brake radius
        self.out = []  # the frames the engine sent

    def _send(self, t, name, values, sa=None):
        arb, data = self.codec.encode_input(name, values, source_address=sa)
        self.engine.on_frame(arb, data, t)

    def _w(self):
        return self.wheel_mps * (1.0 + self.noise * self.rng.standard_normal())

    def run(self, t0: float, t1: float, hrw=("front_left_mps",), torque=False, ebc2=(),
            reference="CCVS1"):
        """``ebc2``: (source address, {field: scale of the wheel speed}) per sender;
        ``reference``: the message that carries the vehicle speed (CCVS1 or EBC2)."""
        for k in range(int(round((t1 - t0) / 0.02))):
            t = t0 + 0.02 * k
            self._send(t, "HRW", {f: self._w() for f in hrw})
            if k % 5 == 0:
                if reference == "CCVS1":
                    self._send(t + 0.001, "CCVS1", {"vehicle_speed_mps": self.v})
                else:
                    self._send(t + 0.001, "EBC2", {"front_axle_mps": self.v})
                for sa, fields in ebc2:
                    speeds = {f: self._w() * s for f, s in fields.items()}
                    front = [speeds.get("front_left_mps", self.wheel_mps),
                             speeds.get("front_right_mps", self.wheel_mps)]
                    self._send(t + 0.002, "EBC2", {"front_axle_mps": sum(front) / 2, **speeds},
                               sa)
                if torque:
                    self._send(t + 0.003, "EEC1", {"engine_torque_pct": 40.0})
                    self._send(t + 0.004, "ETC2", {"gear_ratio": 1.0})
            self.out.extend(self.engine.poll(t + 0.005))


def test_a_free_wheel_starts_without_torque_and_has_no_crr(tmp_path):
    eng = Engine(load_service_config(_config(tmp_path, [DRIVEN, FREE])))
    bus = Bus(eng)
    bus.run(0.0, 20.0, hrw=("front_left_mps", "rear_left_mps"))
    driven, free = eng.report(20.0)
    assert driven.reason == Reason.WAITING and not driven.valid  # no EEC1: no torque
    assert free.reason == Reason.OK and free.valid
    assert free.estimate.pressure_pa / 1e5 == pytest.approx(8.2, rel=0.01)
    # rolling resistance: not observable, so not available everywhere it goes out
    assert math.isnan(free.estimate.crr) and math.isfinite(free.estimate.radius_m)
    frames = [f for f in bus.out if f.kind == "estimate" and f.t_s > 19.0]
    decoded = [eng.codec.decode_output(f.arbitration_id, f.data, f.t_s).values
               for f in frames]
    sent = {d["location"]: d for d in decoded}
    assert sent[0x10]["status"] == 3  # the driven wheel: not available while waiting
    assert math.isnan(sent[0x00]["crr"]) and math.isfinite(sent[0x00]["pressure_pa"])
    row = csv_row(free).split(",")
    assert row[8] == "" and row[5] != ""  # crr column empty, pressure given
    health = wheel_health(free)  # the status file is JSON: None, never NaN
    assert health["rolling_resistance"] is None and health["pressure_kpa"] is not None
    # and the driven wheel starts once the torque comes, the free one unaffected by it
    bus.run(20.0, 25.0, hrw=("front_left_mps", "rear_left_mps"), torque=True)
    assert eng.report(25.0)[0].reason == Reason.OK


def test_a_free_wheel_does_not_go_stale_with_the_torque(tmp_path):
    eng = Engine(load_service_config(_config(tmp_path, [DRIVEN, FREE])))
    bus = Bus(eng)
    bus.run(0.0, 5.0, hrw=("front_left_mps", "rear_left_mps"), torque=True)
    bus.run(5.0, 20.0, hrw=("front_left_mps", "rear_left_mps"))  # EEC1, ETC2 stop
    driven, free = eng.report(20.0)
    assert driven.reason == Reason.TORQUE_STALE and free.reason == Reason.OK


def test_a_trailer_gateway_ebc2_feeds_its_own_wheels(tmp_path):
    trailer = {"name": "trailer-left", "location": 0x30, "speed_signal": "EBC2.front_left_mps",
               "brake_radius_m": 0.5, "driven": False, "source_address": 0xC8}
    drive2 = {"name": "drive2-left", "location": 0x20, "speed_signal": "EBC2.rear2_left_mps",
              "brake_radius_m": 0.5, "driven": False}
    eng = Engine(load_service_config(_config(tmp_path, [drive2, trailer])))
    bus = Bus(eng)
    # the tractor's EBC2 (0x0B) carries the trailer slot's field too, 1 % off: it must not
    # reach the trailer's wheel, nor the gateway's (0xC8) reach the tractor's
    bus.run(0.0, 10.0, hrw=(), ebc2=((0x0B, {"rear2_left_mps": 1.0, "front_left_mps": 1.01}),
                                     (0xC8, {"front_left_mps": 1.0, "rear2_left_mps": 0.99})))
    assert eng.stats.rejected == {}
    w2, wt = eng.wheels.wheels
    # one sample: 0.1 % noise (0.02 m/s) and EBC2's 1/16 km/h steps; the wrong sender's
    # value would be 1 % (0.2 m/s) off
    assert wt.omega * 0.5 == pytest.approx(bus.wheel_mps, abs=0.07)
    assert w2.omega * 0.5 == pytest.approx(bus.wheel_mps, abs=0.07)
    for r in eng.report(10.0):
        assert r.reason == Reason.OK
        assert r.estimate.pressure_pa / 1e5 == pytest.approx(8.2, rel=0.01)


@pytest.mark.parametrize("reference", ["CCVS1", "EBC2"])  # the compiled path, Python's
def test_v_scale_scales_the_speed_reference(tmp_path, reference):
    path = _config(tmp_path, [FREE], speed_reference=f"{reference}."
                   + ("vehicle_speed_mps" if reference == "CCVS1" else "front_axle_mps"))
    p = []
    for scale in (1.0, 1.0001):
        eng = Engine(load_service_config(path))
        eng.inputs.state.wheels["v_scale"] = scale
        Bus(eng, noise=0.0).run(0.0, 60.0, reference=reference)
        # started on the scaled reference too
        assert eng.wheels.wheels[0].est.initial.v_mps == eng.inputs.input("v") * scale
        p.append(eng.report(60.0)[0].estimate.pressure_pa / 1e5)
    # a 0.01 % larger reference reads as a 0.01 % larger radius: 0.01 / a_R % of P_nom more
    # pressure by (12) (a_R = 0.3, P_nom = 8.2 bar: +2.7 mbar)
    assert p[1] - p[0] == pytest.approx(8.2 * 0.01 / 0.3 / 100.0, rel=0.1)


def _drive_slip(fx_per_tire: float, fz_per_tire: float, pa: np.ndarray) -> float:
    """The slip at which the adhesion (2) gives ``fx / fz``, by bisection on its rising
    branch (independent of the estimator's closed form)."""
    need = fx_per_tire / fz_per_tire
    lo, hi = 0.0, float(pa[model.I_LAM0])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if model.adhesion(mid, pa) < need else (lo, mid)
    return 0.5 * (lo + hi)


def test_the_radius_estimator_of_a_driven_dual_takes_its_drive_slip():
    """A driven dual wheel end pulling 1.5-3 kN: its wheel turns faster than its radius
    says by the drive slip (0.1-0.3 %, 0.4-1 % of pressure at a_R 0.3); ``radius``'s
    estimator (freeroll with driven, over two tires) takes it out of the pressure, the free
    wheel's model does not."""
    prm = ModelParams(radius_pressure_pct_per_pct=0.3, nominal_pressure_bar=8.5,
                      loaded_radius_m=0.47, normal_force_n=22072.5)
    pa = prm.to_array()
    dt = 0.02
    t = np.arange(0.0, 900.0, dt)
    v = np.full(t.shape[0], 22.0)
    p = np.full(t.shape[0], 8.5)
    u = np.where((t // 120.0) % 2 == 0, 700.0, 1400.0)  # [N m] on the end: two levels
    radius = model.effective_radius(8.5, 22.0, pa)
    lam = np.array([_drive_slip(uu / radius / 2.0, prm.normal_force_n, pa) for uu in u])
    w = v / (radius * (1.0 - lam))
    w = np.round(w * 0.5 / STEP) * STEP / 0.5
    vm = np.where(np.arange(t.shape[0]) % 5 == 0, np.round(v / STEP) * STEP, np.nan)
    errors = {}
    for gains in ({"driven": 1.0, "tires": 2.0}, {}):
        est = make_estimator("freeroll", prm, gains, t_ambient_degc=15.0)
        est.reset(InitialGuess(v[0], w[0], 15.0, 8.5))
        r = est.run(t, vm, w, u)
        errors[bool(gains)] = float(np.mean(np.abs(r.pressure[t > 60.0] - 8.5)) / 8.5)
    assert errors[True] < 0.001  # the slip taken out: the quantisation is left
    assert errors[False] > 0.004  # 0.1-0.3 % of radius over a_R 0.3, uncorrected


def test_config_takes_the_radius_estimator_for_driven_wheels(tmp_path):
    cfg = load_service_config(_config(tmp_path, [FREE, {**DRIVEN, "dual": True}],
                                      estimator={"name": "radius"}))
    engine = Engine(cfg)
    free, driven = engine.wheels.wheels
    assert driven.est.name == free.est.name == "freeroll"
    assert driven.est.gains.driven == 1.0 and driven.est.gains.tires == 2.0
    assert free.est.gains.driven == 0.0
    with pytest.raises(ConfigError, match="radius"):
        load_service_config(_config(tmp_path, [DRIVEN], estimator={"name": "radios"}))


def test_a_hold_adds_no_pressure_variance_so_the_first_interval_after_it_is_not_the_estimate():
    """A gate's hold is a gap in the measurements, not evidence that the pressure moved: the
    random walk's variance grew over it (q x 60 s: 0.03 bar^2 against one interval's 0.03
    bar^2 of noise at a_R 0.015), and the first noisy interval after each brake or retarder
    hold set the estimate, which the next hold then kept (1-3 % steps on the real drives).
    After a 60 s hold the variance is what it was, and the first interval moves the estimate
    no more than a steady one does."""
    from tirevs.estimators.freeroll import STATE, freeroll_hold

    prm = ModelParams(radius_pressure_pct_per_pct=0.015, nominal_pressure_bar=9.0,
                      loaded_radius_m=0.49, quarter_car_mass_kg=3500.0)
    dt = 0.02
    t = np.arange(0.0, 300.0, dt)
    v = np.full(t.shape[0], 20.0)
    p = np.full(t.shape[0], 9.0)
    temp = _thermal_truth(prm, t, v, 15.0, 15.0)
    wm = _free_wheel_drive(prm, t, v, p, temp)
    vm = np.where(np.arange(t.shape[0]) % 5 == 0, np.round(v / STEP) * STEP, np.nan)
    est = make_estimator("freeroll", prm, t_ambient_degc=15.0)
    est.reset(InitialGuess(v[0], wm[0], 15.0, 9.0))
    s, prm_a, g = est._s, prm.to_array(), est.kernel()[3]
    step = est._kernel
    held = (t >= 120.0) & (t < 180.0)
    var_before = None
    moves_before, moves_after = [], []
    for k in range(t.shape[0]):
        if held[k]:
            if var_before is None:
                var_before = float(s[STATE.p_var])
            freeroll_hold(s)
        before = float(est.state[3])
        step(s, prm_a, g, t[k], vm[k], wm[k], np.nan)
        if not math.isnan(vm[k]):
            move = abs(float(est.state[3]) - before)
            if 60.0 <= t[k] < 120.0:
                moves_before.append(move)
            elif t[k] >= 180.0 and len(moves_after) < 3:
                moves_after.append(move)
        if k and t[k - 1] < 180.0 <= t[k]:
            assert float(s[STATE.p_var]) == pytest.approx(var_before, rel=1e-9)
    assert max(moves_after) <= max(moves_before), (moves_after, max(moves_before))
