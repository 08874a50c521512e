"""Run every benchmark script in this folder, one after the other (or only those named:
``run_all.py bench_itpms bench_false_alarms``). bench_itpms.py takes about 15 minutes,
bench_false_alarms.py (10 simulated hours per truck) about 40 and bench_realdrive.py (its eight
real drives) about 8 on two cores."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    only = {Path(a).stem for a in (sys.argv[1:] if argv is None else argv)}
    scripts = [s for s in sorted(here.glob("bench_*.py")) if not only or s.stem in only]
    if only - {s.stem for s in scripts}:
        print(f"no such benchmark: {', '.join(sorted(only - {s.stem for s in scripts}))}")
        return 2
    failed = 0
    for script in scripts:
        print(f"=== {script.name}", flush=True)
        rc = subprocess.run([sys.executable, str(script)]).returncode
        if rc:
            print(f"=== {script.name} failed with exit code {rc}")
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
