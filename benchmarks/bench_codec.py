"""Per-frame cost of the tirevs codec against cantools, measured in the same run.

Run from anywhere: ``python benchmarks/bench_codec.py``. Prints the median time per call in
microseconds over many batches, for

* decoding an HRW frame: tirevs' compiled decoder (J1939 not-available rules, SI units and
  the frozen record included), cantools' ``decode_message`` alone (a dict in DBC units, no
  J1939 rules), and cantools' decode followed by the same rules and record, which is what
  the codec would cost if it used cantools on the hot path;
* encoding a TIRE1 and a TIREVS_EST frame: tirevs' encoder (clamping and not-available
  patterns included) and cantools' ``encode_message`` on the same values.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cantools

ROOT = Path(__file__).resolve().parents[1]
try:
    import tirevs.j1939.codec as codec_module
except ImportError:  # not installed: run from the source tree
    sys.path.insert(0, str(ROOT))
    import tirevs.j1939.codec as codec_module

INPUTS = ROOT / "dbc" / "tirevs-inputs.dbc"
OUTPUTS = ROOT / "dbc" / "tirevs-outputs.dbc"

BATCH = 1000
BATCHES = 101


def median_us(calls: dict[str, Callable[[], object]]) -> dict[str, float]:
    """Return the median time per call [us] of each callable.

    The callables take turns batch by batch, so a load change on the machine affects all of
    them alike and their ratio stays meaningful.
    """
    per_call: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(BATCHES):
        for name, call in calls.items():
            start = time.perf_counter_ns()
            for _ in range(BATCH):
                call()
            per_call[name].append((time.perf_counter_ns() - start) / BATCH / 1000.0)
    return {name: statistics.median(times) for name, times in per_call.items()}


def report(title: str, calls: dict[str, Callable[[], object]]) -> None:
    """Print the medians, the first entry (tirevs) being the reference of the ratios."""
    medians = median_us(calls)
    ours = next(iter(medians.values()))
    print(title)
    for index, (name, value) in enumerate(medians.items()):
        ratio = "" if index == 0 else f"   ({value / ours:4.1f} x tirevs)"
        print(f"  {name:<44} {value:7.2f} us{ratio}")


def main() -> int:
    codec = codec_module.Codec.from_files([INPUTS], [OUTPUTS])
    mask = codec_module.PGN_ID_MASK
    in_db = cantools.database.load_file(INPUTS, strict=True, frame_id_mask=mask)
    out_db = cantools.database.load_file(OUTPUTS, strict=True, frame_id_mask=mask)

    # HRW from SA 0x0B, priority 2: about 80 km/h on every wheel.
    hrw_id = 0x08FE6E0B
    hrw = bytes([0x00, 0x50, 0x10, 0x50, 0x20, 0x50, 0x30, 0x50])
    hrw_message = in_db.get_message_by_frame_id(hrw_id)
    names = [s.name for s in hrw_message.signals]
    kmh = 1 / 3.6

    def cantools_equivalent() -> object:
        # What decode() would cost built on cantools: lookup, raw decode, J1939 rules, record.
        message = in_db.get_message_by_frame_id(hrw_id)
        raw = message.decode(hrw, decode_choices=False, scaling=False)
        values = []
        na = err = 0
        for bit, name in enumerate(names):
            r = raw[name]
            if r >> 8 <= 0xFA:
                values.append(r / 256 * kmh)
            else:
                values.append(math.nan)
                if r >> 8 == 0xFF:
                    na |= 1 << bit
                else:
                    err |= 1 << bit
        return codec_module.HrwFrame(1.0, 65134, hrw_id & 0xFF, na, err, *values)

    assert codec.decode(hrw_id, hrw, 1.0) == cantools_equivalent()
    report(
        "decode HRW (PGN 65134)",
        {
            "tirevs Codec.decode": lambda: codec.decode(hrw_id, hrw, 1.0),
            "cantools decode_message (dict, DBC units)": lambda: in_db.decode_message(
                "HRW", hrw, decode_choices=False
            ),
            "cantools decode + J1939 rules + record": cantools_equivalent,
        },
    )

    tire1_values = {
        "TireLocation": 0x12,
        "TirePressure": 848.0,
        "TireTemperature": 40.0,
        "TireSensorEnableStatus": 1,
        "TireStatus": 0,
        "TireSensorElectricalFault": 0,
        "ExtendedTirePressureSupport": 1,
        "TireAirLeakageRate": 12.3,
        "TirePressureThresholdDetection": 2,
    }

    def tire1() -> tuple[int, bytes]:
        return codec.encode_tire1(
            0x12, 848e3, 40.0, tire_status=0, threshold=2, leak_rate_pa_s=12.3
        )

    assert tire1()[1] == out_db.encode_message("TIRE1", tire1_values, padding=True)
    report(
        "encode TIRE1 (PGN 65268)",
        {
            "tirevs Codec.encode_tire1": tire1,
            "cantools encode_message": lambda: out_db.encode_message(
                "TIRE1", tire1_values, padding=True
            ),
        },
    )

    est_values = {
        "TireLocation": 0x12,
        "TirePressure": 851.25,
        "TireTemperature": 41.5,
        "EffectiveRadius": 0.5123,
        "RollingResistanceCoeff": 0.0061,
        "EstimatorStatus": 0,
        "EstimateQuality": 5,
        "AliveCounter": 7,
    }

    def estimate() -> tuple[int, bytes]:
        return codec.encode_estimate(0x12, 851.25e3, 41.5, 0.5123, 0.0061, 0, 5, 7)

    assert estimate()[1] == out_db.encode_message("TIREVS_EST", est_values, padding=True)
    report(
        "encode TIREVS_EST (PGN 65346)",
        {
            "tirevs Codec.encode_estimate": estimate,
            "cantools encode_message": lambda: out_db.encode_message(
                "TIREVS_EST", est_values, padding=True
            ),
        },
    )
    print(f"python {sys.version.split()[0]}, cantools {cantools.__version__}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
