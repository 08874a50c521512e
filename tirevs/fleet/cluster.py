"""The Dask cluster the fleet runs on: an existing scheduler (by address, or Dask's own
configuration ``scheduler-address`` / ``DASK_SCHEDULER_ADDRESS``), else a
``distributed.LocalCluster`` of one single-threaded worker process per core."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

from tirevs.errors import TirevsError

__all__ = ["FLEET_EXTRA", "connect", "require_dask"]

#: how to install what the fleet needs
FLEET_EXTRA = "pip install 'tirevs[fleet]' (dask[distributed], pyarrow, pandas)"


def require_dask() -> None:
    """Raise a one-line error if dask.distributed or pyarrow is missing."""
    for name in ("distributed", "pyarrow"):
        try:
            __import__(name)
        except ImportError:
            raise TirevsError(f"tirevs fleet needs {name}: {FLEET_EXTRA}") from None


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None,
            dashboard_address: str | None = ":8787") -> Iterator[Any]:
    """A ``distributed.Client``, closed (and its local cluster shut down) on exit.

    Parameters
    ----------
    scheduler : str, optional
        ``tcp://host:8786`` of a running scheduler; default: Dask's configuration
        ``scheduler-address`` if set, else a local cluster.
    workers : int, optional
        Worker processes of the local cluster (default: one per core); with a scheduler,
        an error (the cluster has the workers it has).
    dashboard_address : str, optional
        Where the local cluster serves its dashboard (needs bokeh) and its HTTP endpoints;
        ``":0"``: any free port; None: no dashboard (the endpoints on any free port).
    """
    require_dask()
    import dask
    from distributed import Client, LocalCluster

    address = scheduler or dask.config.get("scheduler-address", None)
    if address:
        if workers is not None:
            raise TirevsError("--workers is for the local cluster; the scheduler at "
                              f"{address} has its own workers")
        try:
            client = Client(address, timeout="20s")
        except OSError as exc:
            raise TirevsError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        with client:
            yield client
        return
    n = workers if workers is not None else os.cpu_count() or 1
    if n < 1:
        raise TirevsError("--workers must be at least 1")
    # one thread per worker: the replay is CPU-bound Python and numba, one log at a time
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                      dashboard_address=dashboard_address or ":0",
                      scheduler_kwargs={"dashboard": dashboard_address is not None}) \
            as cluster, \
            Client(cluster) as client:
        yield client
