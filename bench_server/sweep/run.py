"""Run a sweep's variants in chunks: local worker processes (default) or a Dask cluster.

A chunk is a list of variants run in lockstep by :func:`~bench_server.sweep.batch.run_chunk`
in one worker; chunks are sized so every worker gets the same number of them.  Results come
back as chunks complete (the progress bar counts variants) and are returned in variant order.

* local: a :class:`concurrent.futures.ProcessPoolExecutor` with ``workers`` processes
  (forked on Linux: the parent has loaded the compiled kernel already);
* ``dask="local"``: a ``distributed.LocalCluster`` of ``workers`` single-threaded worker
  processes on 127.0.0.1 (no dashboard);
* ``dask="tcp://HOST:8786"``: an existing Dask distributed scheduler; every worker needs the
  same bench-server installed (the config and the bench parameters travel with the chunks).
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures import as_completed as as_completed_local
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from bench_server.core.errors import BenchError
from bench_server.sweep.batch import Shift, run_chunk
from bench_server.sweep.shift_params import defects_of

if TYPE_CHECKING:
    from collections.abc import Callable, Generator

    from bench_server.config.schema import BenchConfig
    from bench_server.plant.bench import BenchParams

#: variants per chunk at most: the kernel call is shared by this many, more buys little
MAX_CHUNK = 64


class SweepError(BenchError, RuntimeError):
    """The sweep could not run (no cluster, a worker failed); the message says which.

    :param rows: the variants finished before the failure (variant order).
    """

    def __init__(self, message: str, rows: list[dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.rows = rows or []


@dataclass(frozen=True, slots=True)
class Plan:
    """What to run where."""

    workers: int
    dask: str | None = None
    chunk: int | None = None


def chunks(n: int, workers: int, chunk: int | None = None) -> list[range]:
    """Split ``range(n)`` into chunks, a multiple of ``workers`` of them when sized freely."""
    if n == 0:
        return []
    if chunk is None:
        count = max(workers, math.ceil(n / MAX_CHUNK))
        count = math.ceil(count / workers) * workers
        chunk = math.ceil(n / count)
    return [range(i, min(n, i + chunk)) for i in range(0, n, chunk)]


Job = list[tuple[int, dict[str, float]]]


@dataclass(frozen=True, slots=True)
class Work:
    """What every chunk needs besides its variants."""

    cfg: BenchConfig
    params: BenchParams
    shift: Shift
    traces: frozenset[int]


def _ignore_sigint() -> None:
    # Ctrl-C is the parent's to handle: a worker interrupted while it holds the pool's queue
    # could leave the pool stuck, and would print a traceback of its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _local(work: Work, jobs: list[Job], workers: int) -> Generator[list[dict[str, Any]]]:
    """Yield each chunk's rows as it completes; on Ctrl-C, the running chunks' rows too."""
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_ignore_sigint
    ) as pool:
        w = work
        pending = {pool.submit(run_chunk, w.cfg, w.params, w.shift, j, w.traces) for j in jobs}
        failed: BaseException | None = None
        try:
            while pending and failed is None:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    err = fut.exception()
                    if err is None:
                        yield fut.result()
                    elif failed is None:
                        failed = err
        except KeyboardInterrupt:
            failed = KeyboardInterrupt()
        finally:  # queued chunks are dropped; whatever is still running is waited for
            running = {f for f in pending if not f.cancel()}
        for fut in as_completed_local(running):
            if fut.exception() is None:
                yield fut.result()
        if failed is not None:
            raise failed


def _dask(
    work: Work, jobs: list[Job], workers: int, address: str
) -> Generator[list[dict[str, Any]]]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as err:  # pragma: no cover - distributed is a pinned dependency
        raise SweepError(f"dask distributed is not installed: {err}") from None
    cluster = None
    try:
        if address == "local":
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=logging.ERROR,
            )  # fmt: skip
            client = Client(cluster)
        else:
            client = Client(address, timeout="5s")
    except (OSError, TimeoutError, ValueError) as err:
        if cluster is not None:
            cluster.close()
        raise SweepError(f"--dask {address}: cannot connect: {err}") from None
    try:
        cfg_f, params_f = client.scatter([work.cfg, work.params], broadcast=True)
        futs = [
            client.submit(run_chunk, cfg_f, params_f, work.shift, j, work.traces, pure=False)
            for j in jobs
        ]
        failed: BaseException | None = None
        seen: set[Any] = set()
        try:
            for fut in as_completed(futs):
                seen.add(fut)
                if fut.status == "finished":
                    yield fut.result()
                else:
                    failed = fut.exception() or SweepError(f"a chunk ended {fut.status}")
                    break
        except KeyboardInterrupt:
            failed = KeyboardInterrupt()
        rest = [f for f in futs if f not in seen]
        client.cancel([f for f in rest if not f.done()])
        for fut in rest:  # finished but not collected yet
            if fut.status == "finished":
                yield fut.result()
        if failed is not None:
            raise failed
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_sweep(
    cfg: BenchConfig,
    params: BenchParams,
    shift: Shift,
    variants: list[dict[str, float]],
    plan: Plan,
    traces: frozenset[int] = frozenset(),
    progress: Callable[[int], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run every variant; return the rows (variant order) and how it ran (timing, backend).

    On Ctrl-C (KeyboardInterrupt) the finished variants are returned with
    ``interrupted: true``.
    :param progress: called with the number of variants each finished chunk held.
    :raises SweepError: the cluster cannot be reached or a chunk failed.
    """
    if plan.workers < 1:
        raise SweepError(f"--workers must be >= 1, got {plan.workers}")
    # the variants of a chunk share one plant: group them by their defect factors first
    groups: dict[tuple[tuple[str, float], ...], list[int]] = {}
    for i, v in enumerate(variants):
        groups.setdefault(tuple(sorted(defects_of(v).items())), []).append(i)
    jobs: list[Job] = []
    for idx in groups.values():
        share = max(1, round(plan.workers * len(idx) / len(variants)))
        for r in chunks(len(idx), share, plan.chunk):
            jobs.append([(idx[j], variants[idx[j]]) for j in r])
    t0 = time.perf_counter()
    work = Work(cfg, params, shift, traces)
    if plan.dask is None:
        it = _local(work, jobs, min(plan.workers, len(jobs)))
    else:
        it = _dask(work, jobs, plan.workers, plan.dask)
    rows: list[dict[str, Any]] = []
    interrupted = False
    try:
        for got in it:
            rows.extend(got)
            if progress is not None:
                progress(len(got))
    except KeyboardInterrupt:  # Ctrl-C: the finished variants are kept, the rest cancelled
        interrupted = True
        it.close()  # (if it came outside the backend: cancel the queued chunks now)
    except SweepError as err:
        raise SweepError(str(err), sorted(rows, key=lambda r: int(r["variant"]))) from None
    except Exception as err:
        raise SweepError(
            f"a sweep chunk failed: {type(err).__name__}: {err}",
            sorted(rows, key=lambda r: int(r["variant"])),
        ) from err
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: int(r["variant"]))
    sim = sum(float(r["simulated_s"]) for r in rows)
    return rows, {
        "backend": "processes" if plan.dask is None else f"dask {plan.dask}",
        "workers": plan.workers,
        "chunks": len(jobs),
        "chunk_size": max((len(j) for j in jobs), default=0),
        "variants": len(rows),
        "requested": len(variants),
        "interrupted": interrupted,
        "wall_s": wall,
        "variants_per_s": len(rows) / wall if wall > 0 else None,
        "simulated_s": sim,
        "real_time_factor": sim / wall if wall > 0 else None,
        "cpu_count": os.cpu_count(),
    }
