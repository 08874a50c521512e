"""Soak: a 24-hour simulated drive as fast as possible, with fuzz traffic beside it.

Run from anywhere: ``python benchmarks/bench_soak.py [--hours H] [--fuzz-rate N]``. Prints
resident memory at the start and the end, frames processed, crashes, NaN published and the
time taken; exits 1 if anything crashed, a garbage value was published, the estimator state
went non-finite, or the resident memory grew by more than ``--rss-bound-mb`` from the end of
the first simulated minute (by then numba has compiled the engine's kernel at its first
call, some 60 MB, and the first chunks of the simulation are allocated).

What runs
---------
The daemon's per-frame path itself, :class:`tirevs.engine.engine.Engine`, fed directly in one
process: ``on_frame`` for every frame, ``poll`` after every frame and ``report`` after each
poll that sent frames, as the service's observer thread does. Not the :class:`Service` on the
virtual bus: there the sender, python-can's virtual bus (a deep copy of every frame per
receiver) and the daemon's threads share one interpreter, which sustains a few thousand
frames per second, so 24 hours (about 30 million frames with the fuzz) would take hours;
the threads, queues and bus handling around the engine are what ``tests/faults`` exercises
against the real service. Here the engine sees about a hundred thousand frames per second,
and a day takes minutes on one core.

The drive: the paper's truck (configs/paper-truck-virtual.yaml, both driven rear wheels)
through :class:`tirevs.sim.BusSimulator` with the other ECUs' background traffic, on a
drive cycle that repeats every hour (14, 20, 10 and 17 m/s), with a 25 % pressure drop on
both tires for ten minutes in the sixth hour (a warning raised and cleared).

Beside it, the fuzz (seeded): ``--fuzz-rate`` random frames per second of simulated time,
any 29- or 11-bit identifier, length 0-8 (CAN FD up to 64), 5 % remote, 2 % error, 3 % FD
frames; one frame a minute with a nan or infinite time stamp; and every hour 10 s of random
payloads at 20 frames/s under the identifiers of our own inputs, from any sender (decoded as
data, the worst the bus can do; the estimators may diverge and are reset). Finite time
stamps far off the bus clock are left out: they are their own fault class in tests/faults,
and today they silence the rate limiter for as long as the clock was off (see the suite's
report), which would hide the rest of the day.

Every frame the engine sends is decoded with cantools from dbc/tirevs-outputs.dbc and
checked (tests/faults/outputs.py): each value not available or finite and inside its range,
and the frame consistent with its own status fields.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import random
import resource
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
try:
    import tirevs  # noqa: F401
except ImportError:  # not installed: run from the source tree
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from faults.outputs import EST_OK, OutputChecker  # noqa: E402
from faults.scenarios import random_frame  # noqa: E402

from tirevs.config import load_service_config  # noqa: E402
from tirevs.engine.engine import Engine  # noqa: E402
from tirevs.sim import BusSimulator, PressureEvent, load_scenario  # noqa: E402
from tirevs.sim.scenario import SpeedProfile  # noqa: E402

CONFIG = ROOT / "configs" / "paper-truck-virtual.yaml"
SCENARIO = ROOT / "configs" / "scenarios" / "nominal-10min.yaml"
#: one hour of the drive cycle: (t [s], v [m/s]), interpolated, repeated
CYCLE = ((0.0, 14.0), (600.0, 14.0), (900.0, 20.0), (1500.0, 20.0), (1800.0, 10.0),
         (2400.0, 10.0), (2700.0, 17.0), (3300.0, 17.0), (3600.0, 14.0))
INPUT_FUZZ_S = 10.0  #: seconds of input-id fuzz at the start of every hour (after the first)
INPUT_FUZZ_HZ = 20.0


def rss_kb() -> int:
    """Resident set size [kB] now (VmRSS; the peak from getrusage where /proc is missing)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def scenario(hours: float):
    sc = load_scenario(SCENARIO)
    n = math.ceil(hours)
    points = tuple((h * 3600.0 + t, v) for h in range(n) for t, v in CYCLE[:-1]) + (
        (n * 3600.0, CYCLE[-1][1]),)
    events = (PressureEvent("drop", 5.5 * 3600.0, 5.5 * 3600.0 + 600.0, 0.25),) \
        if hours > 5.7 else ()
    return dataclasses.replace(sc, name=f"soak-{hours:g}h", duration_s=hours * 3600.0,
                               speed=SpeedProfile(kind="table", points=points),
                               pressure_events=events)


class Fuzz:
    """Seeded random frames as ``(t, id, data, extended, remote, error, fd)``."""

    def __init__(self, seed: int, rate_hz: float) -> None:
        self.rng = random.Random(seed)
        self.rate_hz = rate_hz
        self._acc = 0.0
        self._acc_inputs = 0.0
        self._last_t = 0.0
        self._next_bad_stamp = 60.0
        self.sent = 0
        self.sent_inputs = 0
        self.bad_stamps = 0

    def frames(self, t: float) -> list[tuple]:
        rng = self.rng
        dt, self._last_t = t - self._last_t, t
        out = []
        self._acc += dt * self.rate_hz
        while self._acc >= 1.0:
            self._acc -= 1.0
            out.append(self._random(t, inputs=False))
        if t >= 3600.0 and t % 3600.0 < INPUT_FUZZ_S:
            self._acc_inputs += dt * INPUT_FUZZ_HZ
            while self._acc_inputs >= 1.0:
                self._acc_inputs -= 1.0
                out.append(self._random(t, inputs=True))
                self.sent_inputs += 1
        if t >= self._next_bad_stamp:
            self._next_bad_stamp += 60.0
            f = self._random(t, inputs=True)
            out.append((rng.choice((math.nan, math.inf, -math.inf)),) + f[1:])
            self.bad_stamps += 1
        self.sent += len(out)
        return out

    def _random(self, t: float, *, inputs: bool) -> tuple:
        """The fault suite's random frame, as the engine's arguments."""
        m = random_frame(self.rng, t, input_ids=inputs)
        return (t, m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame,
                m.is_error_frame, m.is_fd)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hours", type=float, default=24.0, help="simulated hours (default 24)")
    p.add_argument("--fuzz-rate", type=float, default=100.0,
                   help="random frames per simulated second beside the drive (default 100)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-background", action="store_true",
                   help="leave out the other ECUs' traffic (about half the frames)")
    p.add_argument("--rss-bound-mb", type=float, default=8.0,
                   help="largest growth of resident memory allowed after the first minute "
                   "[MB] (default 8)")
    args = p.parse_args(argv)
    if not args.hours > 0:
        p.error("--hours must be > 0")

    rss_start = rss_kb()
    t_wall0 = time.monotonic()
    cfg = load_service_config(CONFIG)
    sc = scenario(args.hours)
    sim = BusSimulator(cfg, sc, background=not args.no_background)
    changes: list[str] = []

    def on_warning(r) -> None:
        if len(changes) < 40:
            changes.append(f"{r.t_s / 3600:.3f} h {r.name} level {r.warning} "
                           f"({100 * r.loss_fraction:.1f} % below reference)")
    engine = Engine(cfg, on_warning=on_warning)
    checker = OutputChecker()
    fuzz = Fuzz(args.seed, args.fuzz_rate)
    on_frame, poll, report = engine.on_frame, engine.poll, engine.report
    check = checker.check
    truth: dict[int, float] = {}

    def on_truth(row) -> None:
        truth[row.location] = row.pressure_kpa

    frames = crashes = nonfinite = 0
    est_ok = est_total = 0
    first_crash = ""
    rss_warm: int | None = None
    next_hour = 3600.0
    last_t = 0.0
    print(f"soak: {args.hours:g} h simulated, fuzz {args.fuzz_rate:g} frames/s, seed "
          f"{args.seed}; resident memory at start {rss_start / 1024:.1f} MB", flush=True)

    def feed(t, arb, data, ext=True, rtr=False, err=False, fd=False) -> None:
        nonlocal crashes, first_crash, est_ok, est_total, nonfinite
        try:
            on_frame(arb, data, t, ext, rtr, err, fd)
            if not t - t == 0.0:
                return  # the service never polls at a non-finite time either
            out = poll(t)
            if out:
                for r in report(t):
                    e = r.estimate
                    if r.valid and not all(math.isfinite(x) for x in (
                            e.pressure_pa, e.temperature_degc, e.radius_m, e.crr)):
                        nonfinite += 1
                for f in out:
                    d = check(f.arbitration_id, f.data)
                    if d is not None and d.name == "TIREVS_EST":
                        est_total += 1
                        est_ok += d.values["EstimatorStatus"] == EST_OK
        except Exception:  # counted, and the soak goes on
            crashes += 1
            if not first_crash:
                first_crash = traceback.format_exc()

    for t, arb, data in sim.frames(on_truth=on_truth):
        frames += 1
        feed(t, arb, data)
        for f in fuzz.frames(t):
            frames += 1
            feed(*f)
        last_t = t
        if rss_warm is None and t >= 60.0:
            rss_warm = rss_kb()
        if t >= next_hour:
            rss = rss_kb()
            errs = ", ".join(
                f"{r.location:#04x} "
                + (f"{100 * (r.estimate.pressure_pa / 1000 / truth[r.location] - 1):+.2f} %"
                   if r.valid else r.reason)
                for r in report(t) if r.location in truth)
            print(f"  {t / 3600:5.1f} h: {frames:>11,} frames, rss {rss / 1024:6.1f} MB, "
                  f"{time.monotonic() - t_wall0:6.0f} s; pressure error {errs}", flush=True)
            next_hour += 3600.0

    wall = time.monotonic() - t_wall0
    rss_end = rss_kb()
    st = engine.stats.as_dict()
    base = rss_warm if rss_warm is not None else rss_start
    growth_mb = (rss_end - base) / 1024
    print(f"simulated {last_t / 3600:.2f} h in {wall:.0f} s ({last_t / wall:,.0f}x real time); "
          f"{frames:,} frames ({frames / wall:,.0f}/s), of them {fuzz.sent:,} fuzz "
          f"({fuzz.sent_inputs:,} under input ids, {fuzz.bad_stamps} with nan/inf stamps)")
    print(f"engine: decoded {st['decoded']:,}, ignored {st['ignored']:,}, rejected "
          f"{st['rejected']:,} {st['rejected_by_reason']}, resets {st['resets']}, time jumps "
          f"{st['time_jumps']}, warnings raised {st['warnings_raised']} cleared "
          f"{st['warnings_cleared']}, rate limited {st['rate_limited']}")
    print("warning changes: " + ("; ".join(changes) or "none"))
    print(f"published: {dict(checker.frames)}; estimates valid {est_ok:,}/{est_total:,} "
          f"({100 * est_ok / max(est_total, 1):.2f} %)")
    print(f"resident memory: at start {rss_start / 1024:.1f} MB, after the first simulated "
          f"minute {base / 1024:.1f} MB, at the end {rss_end / 1024:.1f} MB (growth "
          f"{growth_mb:+.1f} MB since the first minute, bound {args.rss_bound_mb:g} MB)")
    print(f"crashes {crashes}, NaN/garbage published {checker.bad}, non-finite estimator "
          f"state {nonfinite}")
    if first_crash:
        print(first_crash)
    for e in checker.examples[:5]:
        print(f"  {e}")
    ok = crashes == 0 and checker.bad == 0 and nonfinite == 0 and growth_mb <= args.rss_bound_mb
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
