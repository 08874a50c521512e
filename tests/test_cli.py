"""The command line: reproduce --quick end to end, help, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tirevs.cli import main


def test_reproduce_quick(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reproduce", "--quick", "-o", str(out), "-j", "1"]) == 0
    text = capsys.readouterr().out
    assert "Table III at a 0.2 ms sampling period" in text
    assert "Table III at a 20 ms sampling period" in text
    records = json.loads((out / "results.json").read_text())
    keys = {"estimator", "period_s", "case", "e_T", "e_P", "e_rr", "e_R", "tc_P", "tc_T"}
    assert all(keys <= set(r) for r in records)
    paper = [r for r in records if r["estimator"] == "paper"]
    assert [r["case"] for r in paper] == [0, 1, 2, 3, 4, 5]
    assert paper[0]["e_T"] == 3.4
    combos = {(r["estimator"], r["period_s"], r["case"]) for r in records}
    for est in ("literal", "corrected", "ekf", "ekf-mass"):
        for period in (2e-4, 0.02):
            for case in range(6):
                assert (est, period, case) in combos
    ekf0 = next(r for r in records if r["estimator"] == "ekf" and r["case"] == 0
                and r["period_s"] == 2e-4)
    assert ekf0["tc_P"] is not None and ekf0["e_P"] < 0.13
    literal0 = next(r for r in records if r["estimator"] == "literal" and r["case"] == 0
                    and r["period_s"] == 2e-4)
    assert literal0["tc_P"] is None  # eq. (18) as printed never converges
    for name in ("fig1_radius_pressure.png", "fig2_crr_temperature.png", "results.csv"):
        assert (out / name).stat().st_size > 0


def test_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("noise: {colour: pink}\n")
    assert main(["reproduce", "--quick", "--scenario", str(bad), "-o", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("tirevs: error: ") and "noise.colour: unknown key" in err
    assert "\n" not in err
    assert main(["reproduce", "--estimators", "oracle", "-o", str(tmp_path)]) == 1
    assert "unknown estimator 'oracle'" in capsys.readouterr().err


def test_help_and_module_entry():
    out = subprocess.run([sys.executable, "-m", "tirevs", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    assert "reproduce" in out.stdout and "observability" in out.stdout
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--help"])
    assert exc.value.code == 0
