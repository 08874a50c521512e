"""``tirevs demo`` on a terminal: the live table is redrawn in place and stays intact while
the daemon logs its warnings (the paper's 20 % drop at 90-100 s raises and clears one).

The demo runs under a pseudo-terminal (python's ``pty``) and what it writes is fed to a
VT100 emulator (pyte, in the ``test`` extra): the screen at the end is what a user sees.
"""

from __future__ import annotations

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

pyte = pytest.importorskip("pyte")

ROOT = Path(__file__).resolve().parents[1]
COLS, ROWS = 110, 30  # the table fits; the longest log lines are cut
pytestmark = pytest.mark.timeout(120)

HEADER = re.compile(r"^t = +\d+\.\d s  wheel +P est/true kPa +T est/true degC +R est/true m "
                    r"+C_rr est/true  warning$")
NUMBER = r"(?:-?\d+\.\d+| +n/a)"
ROW = re.compile(rf"^ {{13}}(rear-left|rear-right) +{NUMBER}/{NUMBER} +{NUMBER}/{NUMBER} +"
                 rf"{NUMBER}/{NUMBER} +{NUMBER}/{NUMBER} +(ok|UNDER-INFLATED|EXTREME|n/a)$")


def screen_of_demo(*args: str) -> tuple[int, list[str]]:
    """Run ``tirevs demo ARGS`` with stdout and stderr on one pseudo-terminal of COLS x
    ROWS, as in a user's shell; returns the exit code and the screen's lines at the end."""
    parent, child = pty.openpty()
    fcntl.ioctl(child, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLS, 0, 0))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    env.pop("COLUMNS", None)
    proc = subprocess.Popen([sys.executable, "-m", "tirevs", "demo", *args], stdin=child,
                            stdout=child, stderr=child, env=env, cwd=ROOT, close_fds=True)
    os.close(child)
    screen = pyte.Screen(COLS, ROWS)
    stream = pyte.ByteStream(screen)
    try:
        while True:
            try:
                data = os.read(parent, 65536)  # blocks until output or the child's exit
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            stream.feed(data)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(parent)
    return rc, [line.rstrip() for line in screen.display]


def test_the_live_table_stays_intact_while_warnings_are_logged():
    # This checks the screen, not a cold start: in a fresh clone numba's cache is empty, and
    # the seconds of compiling at the daemon's first frames would put it behind a simulator
    # running at 50x (queue drops, estimates stale). A short run first fills the cache.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    subprocess.run([sys.executable, "-m", "tirevs", "demo", "--speed", "50", "--duration", "5"],
                   env=env, cwd=ROOT, capture_output=True, timeout=240, check=True)
    rc, lines = screen_of_demo("--speed", "50", "--duration", "120")
    text = "\n".join(lines)
    assert rc == 0, text
    headers = [i for i, line in enumerate(lines) if HEADER.match(line)]
    assert len(headers) == 1, text  # redrawn in place: one table on the screen
    top = headers[0]
    assert lines[top].startswith("t =  120.0 s"), text
    rows = lines[top + 1:top + 3]
    assert [ROW.match(r).group(1) if ROW.match(r) else r for r in rows] == [
        "rear-left", "rear-right"], text
    # the warning was raised and cleared (the summary), and logged: below the table, in
    # its own region, never between the table's lines
    assert "warning UNDER-INFLATED at 9" in text and ", ok at 1" in text, text
    assert re.match(r"^log \(\d+ lines\):$", lines[top + 3]), text
    region = lines[top + 4:top + 9]
    assert sum("under pressure" in line for line in region) == 2, text
    assert all(line == "" or line.startswith("  WARNING tirevs.") for line in region), text
    assert all(len(line) < COLS for line in lines[top:top + 9])  # cut, never wrapped
    assert not [ln for ln in lines[:top] if "WARNING" in ln], text
    assert lines[top + 9] == "" and lines[top + 10].startswith("simulated 120.0 s in "), text
