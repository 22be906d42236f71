"""Forked worker processes for independent jobs: :func:`parallel_map` (the synthetic renders,
and the per-capture work of the stages that take a while per capture).

Workers are forked (they inherit what the caller prepared, e.g. compiled kernels or cached
grids), die with the calling process, hold none of its lock files, and give their results in
job order, so nothing written depends on the number of workers.
"""

from __future__ import annotations

import os
import time


def _drop_inherited_locks() -> None:
    """Point every inherited descriptor of a ``*.lock`` file at /dev/null: a forked worker must
    not keep its parent's locks (``flock`` is released only when every copy is closed). The
    descriptor numbers stay valid, so no object copied from the parent closes a reused one."""
    try:
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return
    null = None
    for name in fds:
        try:
            target = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            continue
        if target.endswith(".lock"):
            null = os.open(os.devnull, os.O_RDWR) if null is None else null
            os.dup2(null, int(name))
    if null is not None:
        os.close(null)


def _die_with_parent(parent: int) -> None:
    """Pool worker start: exit when ``parent`` (the process that made the pool) ends, even by
    SIGKILL: a death signal on Linux, and a watchdog thread everywhere (polls every 0.5 s)."""
    import signal
    import sys
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # it ended before the death signal was set
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _pool_worker_init(parent: int) -> None:
    _die_with_parent(parent)
    _drop_inherited_locks()


def parallel_map(fn, jobs: list[tuple], workers: int | None = None, progress=None) -> list:
    """``[fn(*job) for job in jobs]`` in ``workers`` forked processes (default: one per core, at
    most 2); results in job order, so outputs never depend on ``workers``. Workers die with the
    calling process and hold none of its lock files; on an error the jobs not started are
    cancelled."""
    workers = min(2, os.cpu_count() or 1, len(jobs)) if workers is None else workers
    wrap = progress or (lambda items, total=None: items)
    import multiprocessing

    # a daemonic process (a Dask worker: one core of a batch) may not start children
    if workers <= 1 or os.name != "posix" or multiprocessing.current_process().daemon:
        return [fn(*job) for job in wrap(jobs, total=len(jobs))]
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                               initializer=_pool_worker_init, initargs=(os.getpid(),))
    try:
        futures = [pool.submit(fn, *job) for job in jobs]
        results = [f.result() for f in wrap(futures, total=len(futures))]
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


__all__ = ["parallel_map"]
