"""One stage of one project as a task that any process can run (a Dask worker, or this one).

The runner (:mod:`workflow.pipeline.runner`) decides *whether* a stage runs and owns its
output folder, its cache key and ``lock.json``; a task only computes. :func:`run_job` runs a
stage, or for a stage of :data:`PER_CAPTURE` one capture of it, into a new folder of its own
under the project's ``work/.tmp/`` and returns what it produced (:class:`TaskResult`). The
runner then moves the folders of all of a stage's tasks into the stage's output folder
(:func:`merge_captures`), so a stage split into tasks leaves exactly the files the stage run
whole leaves, and the same cache key and output digest.

Decisions
---------
* **A per-capture task sees a project narrowed to its capture.** ``ctx.project.captures`` holds
  that one capture, so the stage module is unchanged: its loop over the project's captures runs
  once. Every other field of the project is the same, so keys, inputs and file checks are too.
* **Each try writes into a fresh folder** (``work/.tmp/<stage>.<capture>.<random>``). When a
  worker dies mid-task the scheduler runs the task again elsewhere; the dead try's half-written
  folder is never looked at (the next run of the project removes ``work/.tmp``), so a retry
  cannot mix its files with a dead try's.
* **Errors travel as they are.** A :class:`WorkflowError` (bad input) raised in a task reaches
  the runner with its one-line message; any other exception becomes a :class:`StageError` whose
  ``details`` hold the worker's traceback (the runner writes it to ``work/workflow.log``).
* **One thread per worker** and no nested thread pools (:func:`limit_threads`): OpenCV and
  OpenMP (Open3D) would otherwise start a pool per worker sized to all the machine's cores.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import os
import socket
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..core.errors import StageError, WorkflowError, os_error

#: stages that handle each capture on its own (outputs ``<stage>/<capture>/...`` only, metrics
#: per capture): the batch runs them as one task per capture. A stage that needs all captures
#: (calibrate, register, fuse, measure, report) runs as one task.
PER_CAPTURE = ("synth", "rectify", "denoise", "match", "planefill", "triangulate", "mesh")

#: environment of a worker process started by ``workflow batch`` (LocalCluster) -- to be set
#: the same way for ``dask worker`` processes (docs/batch.md)
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "NUMBA_NUM_THREADS": "1"}


@dataclass(frozen=True)
class StageJob:
    """Everything a task needs to run one stage of one project (picklable)."""

    stage: str
    project: Any                 # workflow.stages.project.ProjectConfig
    params: Any
    inputs: dict[str, str]       # upstream stage -> output folder
    resolved: dict[str, str]     # input role -> upstream stage
    tmp_root: str                # the project's work/.tmp


@dataclass
class TaskResult:
    out: str                     # the folder the task wrote
    capture: str | None          # the capture of a per-capture task
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    worker: str = ""             # host:pid that ran it
    log: list[str] = field(default_factory=list)   # the stage's info lines (for workflow.log)


class _Lines(logging.Handler):
    """Collects a task's info lines (warnings travel as ``TaskResult.warnings``)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record):
        if record.levelno < logging.WARNING:
            self.lines.append(record.getMessage())


def limit_threads(n: int = 1) -> None:
    """At most ``n`` threads per process for OpenCV and numba (OpenMP: :data:`WORKER_ENV`)."""
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)
    try:
        import cv2

        cv2.setNumThreads(n)
    except ImportError:  # pragma: no cover - cv2 is a dependency
        pass
    import sys

    if "numba" in sys.modules:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def run_job(job: StageJob, capture: str | None = None, threads: int | None = 1) -> TaskResult:
    """Run ``job`` (one capture of it when ``capture`` is given) into a new folder under
    ``job.tmp_root``; ``threads=None`` leaves the thread pools as they are."""
    from ..stages.base import StageContext

    if threads is not None:
        limit_threads(threads)
    spec = importlib.import_module(f"workflow.stages.{job.stage}").SPEC
    project = job.project
    if capture is not None:
        caps = tuple(c for c in project.captures if c.name == capture)
        if not caps:
            raise StageError(f"stage '{job.stage}': no capture named {capture!r}")
        project = dataclasses.replace(project, captures=caps)
    out = Path(job.tmp_root) / f"{job.stage}.{capture or 'all'}.{uuid.uuid4().hex[:12]}"
    out.mkdir(parents=True)
    log = logging.getLogger("workflow.task")
    log.setLevel(logging.INFO)
    lines = _Lines()
    log.addHandler(lines)
    ctx = StageContext(spec=spec, project=project, params=job.params,
                       inputs={k: Path(v) for k, v in job.inputs.items()}, out=out, log=log,
                       quiet=True, resolved=dict(job.resolved))
    t0 = time.monotonic()
    try:
        spec.run(ctx)
    except WorkflowError:
        raise
    except Exception as exc:  # a bug or an unexpected failure: its traceback goes along
        if isinstance(exc, OSError) and exc.errno is not None:
            err = os_error(exc, what=f"stage '{job.stage}' failed", cls=StageError)
        else:
            err = StageError(f"stage '{job.stage}' failed"
                             + (f" on capture {capture}" if capture else "")
                             + f": {exc.__class__.__name__}: {exc}",
                             fix=f"details in {Path(project.work_dir) / 'workflow.log'}")
        err.details = traceback.format_exc()
        raise err from None
    finally:
        log.removeHandler(lines)
    return TaskResult(str(out), capture, ctx.metrics, ctx.warnings, time.monotonic() - t0,
                      f"{socket.gethostname()}:{os.getpid()}", lines.lines)


def merge_metrics(results: list[TaskResult]) -> dict[str, Any]:
    """One stage's metrics from its per-capture tasks' (in capture order).

    A metric every task gives the same value keeps it; metrics that are mappings (``captures``:
    one entry per capture) are joined; ``worst_*`` takes the largest; any other metric that
    differs becomes ``{capture: value}``.
    """
    merged: dict[str, Any] = {}
    names = list(dict.fromkeys(k for r in results for k in r.metrics))
    for name in names:
        values = [(r.capture, r.metrics[name]) for r in results if name in r.metrics]
        first = values[0][1]
        if all(v == first for _, v in values):
            merged[name] = first
        elif all(isinstance(v, dict) for _, v in values):
            merged[name] = {k: x for _, v in values for k, x in v.items()}
        elif name.startswith("worst_") and all(isinstance(v, (int, float)) for _, v in values):
            merged[name] = max(v for _, v in values)
        else:
            merged[name] = {c: v for c, v in values}
    return merged


def merge_captures(stage: str, results: list[TaskResult], dest: Path) -> None:
    """Move the ``<capture>/`` folder of every per-capture task into ``dest`` (a new folder on
    the same file system, so each move is a rename). Refused when a task wrote anything else:
    such a stage is not per capture."""
    dest.mkdir(parents=True)
    for r in results:
        src = Path(r.out)
        found = sorted(p.name for p in src.iterdir())
        extra = [n for n in found if n != r.capture]
        if extra:
            raise StageError(f"stage '{stage}' wrote {extra[0]!r} beside the folder of capture "
                             f"{r.capture!r} in a per-capture task",
                             fix=f"remove '{stage}' from workflow.pipeline.tasks.PER_CAPTURE")
        if r.capture in found:
            os.replace(src / r.capture, dest / r.capture)
