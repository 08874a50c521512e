"""What replay reports about one log: :class:`ReplaySummary` (counts, inputs, outputs,
warnings) and :class:`InputPresence` of each input, and the text a person reads."""

from __future__ import annotations

import dataclasses
import math

from tirevs.engine.gating import gate_text
from tirevs.engine.warning import level_name

__all__ = ["InputPresence", "ReplaySummary", "input_presence"]


@dataclasses.dataclass(frozen=True)
class InputPresence:
    """How one input PGN was present in a log.

    ``longest_gap_s`` is the longest time without a decoded frame, the stretch before the
    first and after the last frame of the log included, and ``longest_gap_at_s`` where it
    began (seconds from the start of the log); ``stale_s`` the total time the input was
    older than its staleness limit (``stale_multiple`` times its period); ``used`` whether
    the configuration reads it.
    """

    name: str
    pgn: int
    used: bool
    frames: int
    first_s: float
    last_s: float
    longest_gap_s: float
    longest_gap_at_s: float
    stale_s: float
    stale_limit_s: float


@dataclasses.dataclass(frozen=True)
class ReplaySummary:
    """What one replayed log contained and what replay wrote (see :meth:`format_summary`)."""

    log: str
    format: str
    size_bytes: int
    csv_path: str
    log_path: str
    plot_path: str | None
    frames: int
    to_engine: int
    decoded: int
    ignored: int
    rejected: int
    rejected_by_reason: dict[str, int]
    na_values: int
    malformed: int
    malformed_messages: tuple[str, ...]
    first_s: float
    last_s: float
    channels: tuple[str, ...]
    inputs: tuple[InputPresence, ...]
    estimates_written: int
    frames_sent: dict[str, int]
    warnings_raised: int
    warnings_cleared: int
    warning_events: tuple[tuple[float, str, int], ...]
    resets: int
    out_of_order: int
    rate_limited: int
    has_inputs: bool
    warnings: tuple[str, ...]
    elapsed_s: float
    #: False if reading stopped before the end of the file (a cut or corrupt compression)
    read_to_end: bool = True
    #: the engine reference torque over the log (EC1 or the config; "": the config's
    #: value throughout, no EC1 seen)
    reference_torque: str = ""
    #: per quantity (tirevs.engine.report.NAMES): the estimate rows in which it is available
    available_rows: dict[str, int] = dataclasses.field(default_factory=dict)
    #: per gate: seen or blind, how often it held (tirevs.engine.gating.gate_summary)
    gates: dict = dataclasses.field(default_factory=dict)

    @property
    def span_s(self) -> float:
        return self.last_s - self.first_s if self.frames else 0.0

    def format_summary(self, warnings: bool = True) -> str:
        """A few lines for a person: counts, inputs, outputs and (with ``warnings``) the
        warnings."""
        lines = []
        rate = self.frames / self.elapsed_s if self.elapsed_s > 0 else math.inf
        lines.append(f"{self.log} ({self.format}, {_size(self.size_bytes)}): {self.frames} "
                     f"frames, {self.span_s:.3f} s of log time"
                     + (f" from {self.first_s:.6f} to {self.last_s:.6f}" if self.frames else "")
                     + f"; replayed in {self.elapsed_s:.2f} s ({rate:,.0f} frames/s)")
        rej = ", ".join(f"{k.lower().replace('_', ' ')} {v}" for k, v in
                        sorted(self.rejected_by_reason.items()))
        lines.append(f"  frames: {self.decoded} decoded, {self.ignored} ignored (not an input), "
                     f"{self.rejected} rejected{f' ({rej})' if rej else ''}; "
                     f"{self.na_values} not-available values; {self.malformed} malformed lines")
        for m in self.malformed_messages:
            lines.append(f"    {m}")
        if self.malformed > len(self.malformed_messages):
            lines.append(f"    ... and {self.malformed - len(self.malformed_messages)} more")
        for p in self.inputs:
            if not p.used and not p.frames:
                continue
            tag = "" if p.used else " (not used by this configuration)"
            if not p.frames:
                lines.append(f"  input {p.name}: missing for the whole log{tag}")
                continue
            lines.append(f"  input {p.name}: {p.frames} frames, longest gap {p.longest_gap_s:.3f}"
                         f" s at +{p.longest_gap_at_s:.3f} s, stale {p.stale_s:.3f} s "
                         f"(limit {p.stale_limit_s:g} s){tag}")
        if self.reference_torque:
            lines.append(f"  reference torque: {self.reference_torque}")
        sent = ", ".join(f"{v} {k}" for k, v in sorted(self.frames_sent.items()))
        lines.append(f"  outputs: {self.estimates_written} estimate rows; frames {sent or 'none'};"
                     f" warnings raised {self.warnings_raised}, cleared "
                     f"{self.warnings_cleared}; estimator resets {self.resets}"
                     + (f"; {self.out_of_order} frames out of time order"
                        if self.out_of_order else "")
                     + (f"; {self.rate_limited} frames held back by the rate limit"
                        if self.rate_limited else ""))
        if self.estimates_written and self.available_rows:
            share = ", ".join(f"{q} {100.0 * n / self.estimates_written:.1f} %"
                              for q, n in self.available_rows.items())
            lines.append(f"  available: {share} of the estimate rows")
        if any(g["context"] for g in self.gates.values()):  # the bus has context messages
            lines.append(gate_text(self.gates))
        for t, wheel, level in self.warning_events:
            lines.append(f"    +{t - self.first_s:.3f} s {wheel}: {level_name(level)}")
        wrote = [self.csv_path, self.log_path] + ([self.plot_path] if self.plot_path else [])
        lines.append(f"  wrote {', '.join(wrote)}")
        for w in self.warnings if warnings else ():
            lines.append(f"  warning: {w}")
        return "\n".join(lines)

def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def input_presence(name: str, pgn: int, used: bool, seen: tuple, limit: float, t0: float,
              t1: float) -> InputPresence:
    """An input's presence over the log ``[t0, t1]`` from the engine's record of the frames
    it used (:meth:`Engine.presence`), the log's start and end counted as gaps too."""
    frames, first, last, longest, longest_at, stale = seen
    if frames == 0:
        span = max(t1 - t0, 0.0)
        return InputPresence(name, pgn, used, 0, math.nan, math.nan, span, 0.0, span, limit)
    for start, end in ((t0, first), (last, t1)):
        g = end - start
        if g > longest:
            longest, longest_at = g, start
        if g > limit:
            stale += g - limit
    return InputPresence(name, pgn, used, frames, first, last, longest, longest_at - t0,
                         stale, limit)
