"""Many projects on a Dask cluster: the machinery of ``workflow batch`` (docs/batch.md).

The process that calls :func:`run_batch` (the *driver*) runs one :class:`~.runner.Runner` per
project, each in a thread of its own: planning, cache keys, the project's run lock, moving
outputs into place and ``lock.json`` / ``manifest.json`` all stay there, exactly as in
``workflow run``. Only the stages' work goes to the cluster, through :class:`DaskExecutor`: a
stage of :data:`~.tasks.PER_CAPTURE` as one task per capture, any other stage as one task. So
the captures of one project and the stages of different projects run at the same time, and the
driver never computes.

Decisions
---------
* **Dask schedules, we do not.** A worker that dies mid-task (SIGKILL, a lost machine) is
  noticed by the scheduler, which runs its tasks again on another worker; a task writes only
  into a fresh folder (:func:`~.tasks.run_job`), so the retry's result is the one used and the
  outputs are those of an undisturbed run. A task whose workers die
  ``distributed.scheduler.allowed-failures`` + 1 times (default 3 + 1) fails its project.
* **Same cache, same keys.** Whether a stage runs is decided by the runner, before anything is
  submitted; a batch rerun with nothing changed submits nothing. A project run by ``workflow
  run`` and then by ``workflow batch`` (or the other way) reuses every stage.
* **The driver and the workers see the same files** (a shared file system; docs/batch.md says
  what object storage would change), and run the same code: :func:`check_workers` refuses
  workers whose stage code differs from the driver's, since the cache keys are computed from
  the driver's code.
* **Projects at a time**: ``2 x worker threads + 1`` threads by default, enough to keep every
  worker busy while some projects wait for their slowest capture, few enough that projects
  finish one after another rather than all at the end. Earlier projects' tasks go first
  (Dask priority).
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ConfigError, StageError, WorkflowError, os_error
from .tasks import PER_CAPTURE, WORKER_ENV, merge_captures, merge_metrics, run_job

log = logging.getLogger("workflow")


class DaskExecutor:
    """Runs a runner's stages as tasks on a ``distributed.Client`` (see :class:`~.runner.Runner`
    ``executor``). ``priority``: Dask priority of this project's tasks (higher runs first)."""

    def __init__(self, client, priority: int = 0):
        self.client, self.priority = client, priority

    def run_stage(self, job):
        from distributed import KilledWorker

        caps = [c.name for c in job.project.captures] if job.stage in PER_CAPTURE else []
        tag = uuid.uuid4().hex[:8]
        futures = [self.client.submit(run_job, job, cap, pure=False, priority=self.priority,
                                      key=f"{job.stage}-{cap or 'all'}-{job.project.name}-{tag}")
                   for cap in (caps or [None])]
        try:
            results = self.client.gather(futures)
        except KilledWorker as exc:
            self.client.cancel(futures)
            last = getattr(exc.last_worker, "address", exc.last_worker)
            raise StageError(f"stage '{job.stage}': the workers running task {exc.task} died "
                             f"each time it was tried (last: {last})",
                             fix="look for out-of-memory kills in the workers' logs (dmesg), "
                             "then run the batch again") from None
        except BaseException:
            self.client.cancel(futures)
            raise
        workers = sorted({r.worker for r in results})
        for r in results:  # the stage's own lines, into the project's workflow.log
            for line in r.log:
                log.info("%s%s [%s]", f"{r.capture}: " if r.capture else "", line, r.worker)
        if not caps:
            r = results[0]
            return Path(r.out), r.metrics, r.warnings, workers
        dest = Path(job.tmp_root) / f"{job.stage}.merged.{tag}"
        merge_captures(job.stage, results, dest)
        for r in results:   # (emptied by the merge)
            shutil.rmtree(r.out, ignore_errors=True)
        return dest, merge_metrics(results), [w for r in results for w in r.warnings], workers


def code_fingerprint() -> str:
    """Digest of the code of every stage and of the task module (as the cache keys see it)."""
    from ..io.digest import code_digests, combine
    from ..stages import REGISTRY

    modules = tuple(f"workflow.stages.{n}" for n in REGISTRY) + ("workflow.pipeline.tasks",)
    return combine({m: d[:16] for m, d in code_digests(modules).items()})


def check_workers(client) -> int:
    """The number of worker threads; refuses workers that run other code than the driver."""
    mine = code_fingerprint()
    # a worker that is gone by the time it is asked returns an error: it runs nothing either
    theirs = client.run(code_fingerprint, on_error="return")
    other = sorted(w for w, fp in theirs.items() if isinstance(fp, str) and fp != mine)
    if other:
        more = f" (and {len(other) - 1} more)" if len(other) > 1 else ""
        raise ConfigError(f"worker {other[0]}{more} runs other workflow code than this "
                          "process; its results would be cached under keys of this code",
                          fix="start the workers from the same checkout or version")
    info = client.scheduler_info(n_workers=-1)["workers"]
    return sum(w.get("nthreads", 1) for w in info.values())


def connect(scheduler: str | None, workers: int | None):
    """``(client, cluster)``: a client of the scheduler at ``scheduler``, or of a new
    LocalCluster of ``workers`` single-threaded worker processes (default: one per core)."""
    import os

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answers ({exc})",
                              fix="start one with `dask scheduler` (and workers with `dask "
                              "worker ADDRESS`), or leave --scheduler out for a local "
                              "cluster") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=WORKER_ENV,
                           dashboard_address=":0" if _has_dashboard() else None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _has_dashboard() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def dashboard_link(client) -> str | None:
    """The scheduler's dashboard address, when it serves one (it needs bokeh)."""
    try:
        services = client.scheduler_info().get("services", {})
    except Exception:  # an old or odd scheduler: no link, nothing else lost
        return None
    # a scheduler without bokeh lists the service too, serving only a page that asks for it;
    # the cluster and this process share one environment, so bokeh here tells
    if "dashboard" not in services or not _has_dashboard():
        return None
    return client.dashboard_link


@dataclass
class Outcome:
    path: str                  # project.yaml as given
    ok: bool
    message: str = ""          # the error, one line
    exit_code: int = 0
    seconds: float = 0.0
    ran: int = 0               # stages run
    cached: int = 0            # stages up to date


def _run_one(path: str, client, priority: int, overrides, force, until) -> Outcome:
    from .config import load_project
    from .runner import Runner

    t0 = time.monotonic()
    try:
        project = load_project(path, overrides=overrides)
        runner = Runner(project, force=force, until=until, quiet=True,
                        executor=DaskExecutor(client, priority=priority))
        items = runner.run()
    except WorkflowError as exc:
        return Outcome(path, False, str(exc), exc.exit_code, time.monotonic() - t0)
    except OSError as exc:
        err = os_error(exc)
        return Outcome(path, False, str(err), err.exit_code, time.monotonic() - t0)
    except Exception as exc:  # a bug: this project fails, the others go on
        log.debug("project %s failed", path, exc_info=True)
        return Outcome(path, False, f"{exc.__class__.__name__}: {exc}", 1, time.monotonic() - t0)
    return Outcome(path, True, seconds=time.monotonic() - t0,
                   ran=sum(i.status == "run" for i in items),
                   cached=sum(i.status == "skip" for i in items))


def run_batch(paths: list[str], client, *, overrides: list[str] | None = None,
              force: bool = False, until: str | None = None, parallel: int | None = None,
              report: Callable[[str], None] = print, resume: str = "workflow batch") -> list[Outcome]:
    """Run every project of ``paths`` on ``client``'s cluster; one :class:`Outcome` each, in
    the order given. ``report`` gets the progress lines; ``resume`` starts a failed project's
    resume command."""
    paths = list(dict.fromkeys(str(p) for p in paths))   # a project given twice runs once
    threads = parallel or 2 * check_workers(client) + 1
    link = dashboard_link(client)
    report(f"batch: {len(paths)} project(s), {threads} at a time"
           + (f"; dashboard {link}" if link else ""))
    outcomes: dict[str, Outcome] = {}
    state = {"running": 0}
    guard = threading.Lock()

    def one(k: int, path: str) -> Outcome:
        with guard:
            state["running"] += 1
        try:
            return _run_one(path, client, -k, overrides, force, until)
        finally:
            with guard:
                state["running"] -= 1

    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="project") as pool:
        futures = {pool.submit(one, k, p): p for k, p in enumerate(paths)}
        try:
            _collect(futures, outcomes, state, guard, len(paths), report, resume)
        except KeyboardInterrupt:  # the projects' threads wait on tasks: end them, then go
            for f in futures:
                f.cancel()
            client.close()
            raise
    return [outcomes[p] for p in paths]


def _collect(futures, outcomes, state, guard, total, report, resume) -> None:
    for fut in as_completed(futures):
        o = fut.result()
        outcomes[o.path] = o
        if o.ok:
            line = f"done   {o.path}: {o.ran} stage(s) ran, {o.cached} up to date, " \
                   f"{o.seconds:.1f} s"
        else:
            line = f"FAILED {o.path}: {o.message} [resume with: {resume} {o.path}]"
        with guard:
            running = state["running"]
        done = sum(x.ok for x in outcomes.values())
        failed = len(outcomes) - done
        report(f"{line}\nbatch: {done} done, {running} running, {failed} failed, "
               f"{total - len(outcomes) - running} waiting")
