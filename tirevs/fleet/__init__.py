"""Fleet replay on a Dask cluster: every log one task running the replay of ``tirevs
replay`` (:mod:`.task`), configurations per truck or folder (:mod:`.fleetfile`), the cluster
(:mod:`.cluster`), the run (:mod:`.runner`), the Parquet dataset (:mod:`.tables`), the report
(:mod:`.report`); :mod:`.command` is ``tirevs fleet``. Needs the ``fleet`` extra (dask,
distributed, pyarrow); importing this package does not import them."""

from tirevs.fleet.fleetfile import Fleet, FleetLog, load_fleet
from tirevs.fleet.runner import FleetProgress, FleetRun, TaskFailure, run_fleet
from tirevs.fleet.task import LogTask, LogTruncatedError, TaskResult, run_task

__all__ = [
    "Fleet",
    "FleetLog",
    "FleetProgress",
    "FleetRun",
    "LogTask",
    "LogTruncatedError",
    "TaskFailure",
    "TaskResult",
    "load_fleet",
    "run_fleet",
    "run_task",
]
