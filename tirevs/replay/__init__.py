"""Offline replay of CAN logs through the daemon's per-frame path (:mod:`.session` for one
log, :mod:`.runner` for several), its summary, outputs and plot, and playback of logs onto a
bus (:mod:`.playback`); :mod:`.command` is ``tirevs replay``."""

from tirevs.replay.command import main_replay
from tirevs.replay.outputs import CSV_COLUMNS, output_paths
from tirevs.replay.playback import PlayStats, parse_loop, play
from tirevs.replay.plot import plot_estimates
from tirevs.replay.progress import ReplayProgress, terminal_progress
from tirevs.replay.runner import exit_code, replay
from tirevs.replay.session import LogReplay
from tirevs.replay.summary import InputPresence, ReplaySummary

__all__ = [
    "CSV_COLUMNS",
    "InputPresence",
    "LogReplay",
    "PlayStats",
    "ReplayProgress",
    "ReplaySummary",
    "exit_code",
    "main_replay",
    "output_paths",
    "parse_loop",
    "play",
    "plot_estimates",
    "replay",
    "terminal_progress",
]
