"""Where the candidates run: in process, on local worker processes, or on a Dask cluster.

The candidates of one call (a Jacobian's columns) are split into one chunk per worker; each
chunk is one :func:`~bench_server.fit.problem.simulate` call (its rows one kernel call).  The
:class:`~bench_server.fit.problem.Problem` travels once: to each local worker when it starts
(forked on Linux), to the Dask workers scattered once.  As in ``bench-server sweep``: local
workers ignore Ctrl-C (the parent's to handle); ``dask="local"`` starts a
``distributed.LocalCluster`` on 127.0.0.1 without a dashboard.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np

from bench_server.core.errors import BenchError
from bench_server.fit.problem import simulate

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from bench_server.fit.problem import Problem

_PROBLEM: Problem | None = None


def _init(problem: Problem) -> None:
    global _PROBLEM
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PROBLEM = problem


def _chunk(
    xs: NDArray[np.float64], which: tuple[int, ...] | None
) -> list[list[NDArray[np.float64]]]:
    assert _PROBLEM is not None
    return simulate(_PROBLEM, xs, which)


class Pool:
    """Evaluates candidates: :meth:`simulate` ``(c, n) -> [c][recording]``; a context manager.

    :param workers: local worker processes (1: in this process).
    :param dask: ``"local"`` or a scheduler address (then ``workers`` Dask workers for local).
    """

    def __init__(self, problem: Problem, workers: int = 1, dask: str | None = None) -> None:
        """Start the workers (none for one local worker)."""
        self.problem, self.workers, self.dask = problem, max(1, workers), dask
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None
        self._cluster: Any = None
        self._scattered: Any = None
        if dask is not None:
            self._start_dask(dask)
        elif self.workers > 1:
            ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_init, initargs=(problem,)
            )

    def _start_dask(self, address: str) -> None:
        from distributed import Client, LocalCluster

        try:
            if address == "local":
                self._cluster = LocalCluster(
                    n_workers=self.workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self._client = Client(self._cluster)
            else:
                self._client = Client(address, timeout="5s")
        except (OSError, TimeoutError, ValueError) as err:
            self.close()
            raise BenchError(f"--dask {address}: cannot connect: {err}") from None
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        self._scattered = self._client.scatter(self.problem, broadcast=True)

    def simulate(
        self, xs: NDArray[np.float64], which: tuple[int, ...] | None = None
    ) -> list[list[NDArray[np.float64]]]:
        """Simulate the recordings ``which`` for every candidate row of ``xs``, in chunks."""
        if self._pool is None and self._client is None:
            return simulate(self.problem, xs, which)
        parts = [p for p in np.array_split(xs, min(self.workers, len(xs))) if len(p)]
        if self._client is not None:
            futs = [
                self._client.submit(simulate, self._scattered, p, which, pure=False) for p in parts
            ]
            got = self._client.gather(futs)
        else:
            assert self._pool is not None
            got = list(self._pool.map(_chunk, parts, [which] * len(parts)))
        return [row for chunk in got for row in chunk]

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
