"""Dask distributed helpers: a client on a ``LocalCluster`` of worker processes or on an
existing scheduler, and a text progress bar over futures.

Two-machine cluster (README, "Suite and tuning")::

    machine A$ dask scheduler                      # listens on tcp://A:8786
    machine A$ dask worker tcp://A:8786 --nworkers 2 --nthreads 1
    machine B$ pip install /path/to/hil && dask worker tcp://A:8786 --nworkers 2 --nthreads 1
    client$    hil suite --scheduler tcp://A:8786
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator, Sequence

from hil.errors import ConfigError

__all__ = ["dask_client", "as_completed_with_progress", "ProgressBar"]


def _single_thread_env() -> None:
    # one BLAS/OpenMP thread per worker process: the runs are single-core work
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler`` (``tcp://host:8786``) if given, else on a new
    ``LocalCluster`` of ``workers`` processes (default: the number of cores), one thread each, no
    dashboard. Both are closed on exit."""
    from distributed import Client, LocalCluster

    if scheduler:
        if workers is not None:
            raise ConfigError("--workers and --scheduler exclude each other: an existing cluster has its own workers")
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as exc:
            raise ConfigError(f"cannot reach the Dask scheduler {scheduler!r}: {exc}", key="--scheduler") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"--workers: expected an integer >= 1, found {workers!r}")
    _single_thread_env()
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        yield client


def n_workers(client: Any) -> int:
    """Number of workers the client's scheduler knows of now."""
    return len(client.scheduler_info().get("workers", {}))


class ProgressBar:
    """``label [#####.....] done/total`` on stderr (redrawn in place on a terminal, one line per
    update otherwise when ``always``)."""

    def __init__(self, total: int, label: str = "", stream=None, enabled: bool = True):
        self.total, self.done, self.label = total, 0, label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.draw()

    def draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(round(width * self.done / max(self.total, 1)))
        text = f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} {note}"
        if self.tty:
            self.stream.write("\r" + text[:200].ljust(80))
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def advance(self, note: str = "") -> None:
        self.done += 1
        self.draw(note)


def as_completed_with_progress(futures: Sequence[Any], label: str, enabled: bool = True) -> Iterator[Any]:
    """Yield futures as they finish, advancing a :class:`ProgressBar`."""
    from distributed import as_completed

    bar = ProgressBar(len(futures), label, enabled=enabled)
    for fut in as_completed(futures):
        yield fut
        bar.advance()
