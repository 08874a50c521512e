"""The daemon's status file and the health verdict that ``tirevs health`` prints.

The daemon (:class:`StatusWriter`, with ``service.status_file``) rewrites a small JSON
document atomically every ``service.status_period_s``; ``tirevs health`` reads it
(:func:`check_status_file`) from another process and says healthy (exit 0) or unhealthy
(exit 1) with one line of reason. Why atomic but not durable, how its age is measured and
the verdict's rules: ``docs/architecture.md``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tirevs.engine.gating import gate_text
from tirevs.errors import TirevsError

__all__ = [
    "DEFAULT_MAX_AGE_S",
    "STATUS_FORMAT",
    "HealthVerdict",
    "StatusWriter",
    "boot_id",
    "calibration_lines",
    "check_status_file",
    "evaluate",
    "health_report",
    "pid_alive",
    "read_status",
    "status_document",
    "status_file_of",
    "write_status",
]

log = logging.getLogger(__name__)

#: ``format`` of a status document; a reader rejects any other
STATUS_FORMAT = "tirevs-status/1"
#: the smallest default ``max_age_s`` [s]; the default is the larger of this and three
#: status periods, so that one late write does not flap the verdict
DEFAULT_MAX_AGE_S = 5.0
_BOOT_ID_PATH = Path("/proc/sys/kernel/random/boot_id")


def boot_id() -> str | None:
    """The kernel's id of this boot (Linux), or None where there is none."""
    try:
        return _BOOT_ID_PATH.read_text(encoding="ascii").strip() or None
    except OSError:
        return None


def status_document(health: Mapping[str, Any], *, period_s: float, pid: int,
                    monotonic_s: float, time_s: float, boot: str | None) -> dict[str, Any]:
    """The JSON document the daemon writes: ``health`` with who wrote it and when.

    Parameters
    ----------
    health : mapping
        :meth:`tirevs.daemon.service.Service.health`.
    period_s : float
        The writer's period [s] (the reader's default ``max_age_s`` follows from it).
    pid : int
        The daemon's process id.
    monotonic_s, time_s : float
        ``time.monotonic()`` and ``time.time()`` [s] at the write.
    boot : str or None
        :func:`boot_id`.
    """
    return {"format": STATUS_FORMAT, "pid": pid, "boot_id": boot, "monotonic_s": monotonic_s,
            "time_s": time_s,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time_s)),
            "period_s": period_s, "health": dict(health)}


def write_status(path: str | Path, document: Mapping[str, Any]) -> None:
    """Write ``document`` as JSON to ``path`` atomically (:func:`write_atomically`).

    Raises
    ------
    OSError
        If the folder is missing or not writable; the temporary file is removed.
    """
    write_atomically(path, json.dumps(document, separators=(",", ":"),
                                      default=str).encode("utf-8"))


def write_atomically(path: str | Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically: a temporary file beside it (a dot file
    ending in ``.tmp``, which neither a reader nor node_exporter's ``*.prom`` glob picks up),
    then a rename.

    The file is readable by everyone (mode 0644 before the umask), so that a health check
    running as another user can read it. No fsync: see the module notes.

    Raises
    ------
    OSError
        If the folder is missing or not writable; the temporary file is removed.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def read_status(path: str | Path) -> dict[str, Any]:
    """Read a status document.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    TirevsError
        If it cannot be read or is not a tirevs status document (the message names it).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise TirevsError(f"cannot read status file {path}: {exc.strerror or exc}") from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise TirevsError(f"status file {path} is not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != STATUS_FORMAT \
            or not isinstance(doc.get("health"), dict):
        raise TirevsError(f"{path} is not a tirevs status file ({STATUS_FORMAT})")
    return doc


def pid_alive(pid: int) -> bool:
    """True if a process ``pid`` exists in this pid namespace (whoever owns it)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, and belongs to another user
        return True
    return True


@dataclass(frozen=True, slots=True)
class HealthVerdict:
    """What ``tirevs health`` prints: healthy or not, and one line saying why."""

    healthy: bool
    reason: str

    def line(self) -> str:
        return f"{'healthy' if self.healthy else 'unhealthy'}: {self.reason}"


def _age(seconds: float) -> str:
    return f"{seconds:.1f} s ago"


def evaluate(doc: Mapping[str, Any], *, now_monotonic_s: float, boot: str | None,
             max_age_s: float | None = None,
             alive: Callable[[int], bool] = pid_alive) -> HealthVerdict:
    """The health verdict on a status document (see the module notes for the rules).

    Parameters
    ----------
    doc : mapping
        A document from :func:`read_status`.
    now_monotonic_s : float
        The reader's ``time.monotonic()`` [s].
    boot : str or None
        The reader's :func:`boot_id`.
    max_age_s : float, optional
        The oldest document [s], and the longest time without a frame sent, that still
        counts as healthy. Default: the larger of :data:`DEFAULT_MAX_AGE_S` and three
        periods of the writer.
    alive : callable
        ``alive(pid)``: whether the daemon's process exists.
    """
    h = doc["health"]
    period = float(doc.get("period_s") or 1.0)
    max_age = max(DEFAULT_MAX_AGE_S, 3.0 * period) if max_age_s is None else float(max_age_s)
    pid = int(doc.get("pid") or 0)
    written_boot = doc.get("boot_id")
    if boot is not None and written_boot is not None and written_boot != boot:
        return HealthVerdict(False, "the status file is from an earlier boot: the daemon "
                             "has not written it since")
    age = now_monotonic_s - float(doc.get("monotonic_s", -math.inf))
    state = h.get("state")
    if state in ("stopping", "stopped"):
        failure = h.get("failure")
        return HealthVerdict(False, f"the daemon (pid {pid}) "
                             + ("is stopping" if state == "stopping" else "has stopped")
                             + (f" on an error: {failure}" if failure else "")
                             + f"; status written {_age(age)}")
    if not alive(pid):
        return HealthVerdict(False, f"the daemon (pid {pid}) is not running: it ended "
                             f"without stopping cleanly; status written {_age(age)}")
    if not age <= max_age:
        return HealthVerdict(False, f"the status file has not been updated for {age:.1f} s "
                             f"(max {max_age:g} s): the daemon (pid {pid}) is stuck or its "
                             "status thread died")
    if state != "running":
        return HealthVerdict(False, f"the daemon is {state}")
    if not h.get("frames_read"):
        return HealthVerdict(False, f"no input frames received in {h.get('uptime_s', 0):.0f} s"
                             " (interface down, wrong channel or bitrate, or no ECU sending "
                             "the input PGNs)")
    wheels = h.get("wheels") or []
    valid = [w for w in wheels if w.get("valid")]
    invalid = "; ".join(f"{w.get('name')}: {w.get('reason')}" for w in wheels
                        if not w.get("valid"))
    if not valid:
        return HealthVerdict(False, "inputs stale or missing, no valid estimate: "
                             + (invalid or "no estimate yet"))
    sent_age = h.get("last_sent_age_s")
    sent_age = None if sent_age is None else float(sent_age) + max(age, 0.0)
    if sent_age is None or sent_age > max_age:
        err = h.get("last_send_error")
        return HealthVerdict(False, "no frame sent on the bus "
                             + ("yet" if sent_age is None else f"for {sent_age:.1f} s")
                             + f" ({h.get('send_errors', 0)} send errors"
                             + (f", last: {err}" if err else "") + ")")
    text = (f"running {h.get('uptime_s', 0):.0f} s, {len(valid)}/{len(wheels)} wheels valid, "
            f"{h.get('frames_read', 0)} frames read, {h.get('frames_sent', 0)} sent (last "
            f"{sent_age:.1f} s ago), status written {_age(age)}")
    if invalid:
        text += f"; not valid: {invalid}"
    return HealthVerdict(True, text)


def check_status_file(path: str | Path, max_age_s: float | None = None) -> HealthVerdict:
    """Read the status file ``path`` and judge it now (:func:`evaluate`)."""
    path = Path(path)
    try:
        doc = read_status(path)
    except FileNotFoundError:
        return HealthVerdict(False, f"no status file {path}: the daemon is not running, has "
                             "not started yet, or writes its status elsewhere "
                             "(service.status_file)")
    except TirevsError as exc:
        return HealthVerdict(False, str(exc))
    return evaluate(doc, now_monotonic_s=time.monotonic(), boot=boot_id(),
                    max_age_s=max_age_s)


def _when(bus_time_s: float) -> str:
    """A bus time stamp for people: UTC when it looks like one (SocketCAN's clock)."""
    if bus_time_s > 1e9:
        return time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime(bus_time_s))
    return f"bus time {bus_time_s:.1f} s"


def calibration_lines(doc: Mapping[str, Any]) -> list[str]:
    """What ``tirevs health`` prints below the verdict about the calibration: a line per
    wheel (learning and how far, or calibrated with its reference and when), one for the
    resets accepted and refused; none for a document without calibration."""
    cal = doc.get("health", {}).get("calibration") or {}
    if not cal:
        return []
    if not cal.get("enabled"):
        return ["  calibration: disabled (calibration.enabled)"]
    out = []
    for w in cal.get("wheels") or []:
        where = f"  {w.get('name')} (0x{int(w.get('location', 0)):02X}): "
        ref = w.get("reference_kpa")
        ref_text = f"reference {ref:.0f} kPa" if isinstance(ref, (int, float)) else \
            "no reference"
        if w.get("state") == "calibrated":
            at = w.get("calibrated_at_s")
            out.append(where + f"calibrated, {ref_text}"
                       + (f", since {_when(float(at))}" if isinstance(at, (int, float))
                          else " (from the checkpoint)"))
        else:
            out.append(where + f"learning, {100.0 * float(w.get('progress') or 0.0):.0f} % "
                       f"of calibration.learn_time_s, {ref_text}")
    resets = cal.get("resets") or {}

    def counts(d: Mapping[str, Any]) -> str:
        return ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "none"
    bus = cal.get("bus") or {}
    out.append(f"  resets accepted: {counts(resets.get('accepted') or {})}; refused: "
               f"{counts(resets.get('refused') or {})}; TPRS frames "
               f"{bus.get('tprs_frames', 0)} (ignored {bus.get('tprs_ignored', 0)})")
    return out


def gate_lines(doc: Mapping[str, Any]) -> list[str]:
    """The gates seen and blind (tirevs.engine.gating.gate_summary); none without them."""
    gates = doc.get("health", {}).get("gates") or {}
    return [gate_text(gates)] if gates else []


def reference_torque_lines(doc: Mapping[str, Any]) -> list[str]:
    """The engine reference torque in use (tirevs.engine.reftorque.ReferenceTorque.state);
    none in a status file without it."""
    ref = doc.get("health", {}).get("reference_torque")
    if not isinstance(ref, Mapping):
        return []
    nm, origin = ref.get("nm"), ref.get("origin")
    if origin == "ec1":
        sender = ref.get("sender")
        text = f"{nm:g} N m from EC1" + (f" (from 0x{sender:02X})" if isinstance(sender, int)
                                         else "")
    elif origin == "config":
        text = f"{nm:g} N m from the config" + (
            " (reference_torque_source: config)" if ref.get("override") else "")
        last = ref.get("ec1_last_nm")
        if isinstance(last, (int, float)):
            text += f", EC1 gives {last:g} N m"
    else:
        text = "unknown: the driven wheels wait for EC1"
    if ref.get("decoded"):
        text += f"; EC1 received {ref.get('ec1_received', 0)}, bad {ref.get('ec1_bad', 0)}"
    return [f"  reference torque: {text}"]


def health_report(path: str | Path, max_age_s: float | None = None
                  ) -> tuple[HealthVerdict, list[str]]:
    """What ``tirevs health`` prints: the verdict on the status file ``path``
    (:func:`check_status_file`) and the lines of :func:`calibration_lines` below it."""
    verdict = check_status_file(path, max_age_s=max_age_s)
    try:
        doc = read_status(path)
        lines = calibration_lines(doc) + gate_lines(doc) + reference_torque_lines(doc)
    except (OSError, TirevsError):
        lines = []  # the verdict says what is wrong with the file
    return verdict, lines


def status_file_of(config_path: str | Path) -> Path:
    """The ``service.status_file`` of a service configuration, without loading the rest.

    Raises
    ------
    ConfigError
        If the file cannot be read, its ``service`` section is invalid, or it sets no
        status file.
    """
    from tirevs.config import ServiceSettings, load_dataclass, read_yaml
    from tirevs.errors import ConfigError

    data = read_yaml(config_path)
    section = data.get("service") if isinstance(data, Mapping) else None
    settings = load_dataclass(ServiceSettings, section, str(config_path), "service")
    if not settings.status_file:
        raise ConfigError(f"{config_path}: service.status_file: not set, so the daemon "
                          "writes no status to check")
    return Path(settings.status_file)


class StatusWriter:
    """The daemon's status thread: writes ``snapshot()`` to ``path`` every ``period_s``, and
    its Prometheus metrics to ``metrics_path``.

    Parameters
    ----------
    path : path or None
        The status file (its folder must exist and be writable); None: none.
    snapshot : callable
        Returns the health dict; called on this thread, so it must be safe from any thread
        (:meth:`tirevs.daemon.service.Service.health` is).
    period_s : float
        Time [s] between writes.
    done : threading.Event
        Set when the daemon has shut down: the thread writes once more (the final state)
        and ends.
    metrics_path : path, optional
        The metrics file (:func:`tirevs.daemon.metrics.metrics_text` of the same snapshot).

    Notes
    -----
    :meth:`check` writes once and raises, for start-up; after that, a failing write is
    logged (once per distinct error) and retried at the next period: the estimation never
    waits for the file, and a file that stops changing is itself reported as unhealthy.
    """

    def __init__(self, path: str | Path | None, snapshot: Callable[[], Mapping[str, Any]],
                 period_s: float, done: threading.Event,
                 metrics_path: str | Path | None = None) -> None:
        self.path = Path(path) if path else None
        self.metrics_path = Path(metrics_path) if metrics_path else None
        self._snapshot = snapshot
        self.period_s = period_s
        self._done = done
        self._pid = os.getpid()
        self._boot = boot_id()
        self._last_error: dict[Path | None, str] = {}  # the last error logged, per file
        self._thread: threading.Thread | None = None

    def _files(self, health: Mapping[str, Any]) -> list[tuple[str, Path, bytes]]:
        """(what, path, contents) of each file to write for one snapshot."""
        out = []
        if self.path is not None:
            doc = status_document(health, period_s=self.period_s, pid=self._pid,
                                  monotonic_s=time.monotonic(), time_s=time.time(),
                                  boot=self._boot)
            data = json.dumps(doc, separators=(",", ":"), default=str).encode("utf-8")
            out.append(("status file", self.path, data))
        if self.metrics_path is not None:
            from tirevs.daemon.metrics import metric_families, metrics_text

            text = metrics_text(metric_families(health))
            out.append(("metrics file", self.metrics_path, text.encode("utf-8")))
        return out

    def write(self) -> None:
        """Write the status and the metrics now; raises OSError."""
        for _, path, data in self._files(self._snapshot()):
            write_atomically(path, data)

    def check(self) -> None:
        """Write once at start-up; a :class:`TirevsError` naming the file if it cannot."""
        for what, path, data in self._files(self._snapshot()):
            try:
                write_atomically(path, data)
            except OSError as exc:
                key = "service.status_file" if what == "status file" else "service.metrics_file"
                raise TirevsError(f"cannot write the {what} {path} ({key}): "
                                  f"{exc.strerror or exc}") from None

    def start(self, name: str = "tirevs-status") -> None:
        """Write the status now, then every period on a thread called ``name``."""
        if self._thread is not None:
            raise RuntimeError("a StatusWriter can be started only once")
        self._write_logged()
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)
        self._thread.start()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread to end (after ``done``); True if it has (or never started)."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while not self._done.wait(self.period_s):
            self._write_logged()
        self._write_logged()  # the final state, with the failure if there was one

    def _write_logged(self) -> None:
        try:
            files = self._files(self._snapshot())
        except Exception as exc:  # a bug here must not stop the daemon; the files go stale
            text = f"{type(exc).__name__}: {exc}"
            if text != self._last_error.get(None):  # once per distinct error
                log.exception("cannot make the status for %s", self.path or self.metrics_path)
            self._last_error[None] = text
            return
        self._last_error.pop(None, None)
        for what, path, data in files:
            try:
                write_atomically(path, data)
            except OSError as exc:
                text = f"{type(exc).__name__}: {exc}"
                if text != self._last_error.get(path):  # once per distinct error
                    log.error("cannot write the %s %s: %s", what, path, text)
                self._last_error[path] = text
            else:
                if self._last_error.pop(path, None) is not None:
                    log.info("%s %s written again", what, path)
