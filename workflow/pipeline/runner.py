"""Run a project's stages in dependency order, skipping those that are up to date.

Decisions (see docs/getting-started.md for the user's view):

* A stage reruns when its key changes (name, the digests of its code -- the stage module and
  every module it imports, so editing the report does not rerun calibration --, params, upstream
  output digests, project files and runner records it reads, library versions) or when its
  output folder is missing or was modified. Since upstream digests are of *outputs*, a stage that
  reruns with an identical result does not make its downstream rerun.
* Stage order: a topological sort of the declared inputs (:class:`graphlib.TopologicalSorter`);
  among the stages ready at a time the first in registry order goes first.
* Outputs are built in ``work/.tmp/`` and renamed into place only on success; the lock file
  (``work/lock.json``) is updated after the rename, so an interruption at any point leaves either
  the old complete state or a stage that the next run redoes.
* One run at a time per project: an exclusive lock on ``work/.run.lock``
  (:mod:`workflow.io.locks`); a second run is refused at once with the holder's pid.
"""

from __future__ import annotations

import graphlib
import importlib
import logging
import os
import platform
import shutil
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.errors import (ConfigError, LockedError, StageError, WorkflowError, did_you_mean,
                           os_error)
from ..core.options import params_to_dict
from ..io.atomic import atomic_write_json
from ..io.digest import combine
from ..io.locks import Busy, try_lock
from ..stages.base import StageContext, StageSpec, resolve_inputs
from ..stages.project import ProjectConfig
from .cache import DigestCache, explain_change, library_version, stage_key
from .config import inside

log = logging.getLogger("workflow")

#: written into every output folder the runner creates (hidden: not part of the output digest);
#: the runner replaces or removes only folders that hold it (or that it recorded in lock.json)
OWNER_MARK = ".workflow-output"

#: distributions recorded in every manifest
MANIFEST_LIBRARIES = ("numpy", "opencv-contrib-python-headless", "open3d", "pyvista", "vtk",
                      "pycolmap", "pyyaml", "scipy")


def load_specs() -> list[StageSpec]:
    from ..stages import REGISTRY

    return [importlib.import_module(f"workflow.stages.{name}").SPEC for name in REGISTRY]


def _module_name(obj) -> str:
    """The module that defines ``obj``, by its import name also when run as ``python -m``."""
    name = obj.__module__
    if name == "__main__":
        spec = getattr(sys.modules.get("__main__"), "__spec__", None)
        name = spec.name if spec is not None else name
    return name


@dataclass
class PlanItem:
    spec: StageSpec
    deps: dict[str, str]  # input role -> resolved stage name
    selected: bool = True
    forced: bool = False
    status: str = ""  # "run" | "skip" | "excluded"
    reason: str = ""
    seconds: float = 0.0
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    ingredients: dict[str, Any] = field(default_factory=dict)
    key: str = ""


def resolve_order(specs: list[StageSpec], project: ProjectConfig) -> list[PlanItem]:
    """Active stages in topological order of their inputs (ties keep registry order)."""
    active = {s.name: s for s in specs if s.applies is None or s.applies(project)}
    items: dict[str, PlanItem] = {}
    for s in active.values():
        deps, missing = resolve_inputs(s, active)
        if missing:
            raise ConfigError(f"stage '{s.name}' needs '{missing[0]}', which is not active for "
                              "this project", path=str(project.path),
                              fix="check 'calibration' and 'captures' in project.yaml")
        items[s.name] = PlanItem(s, deps)
    rank = {s.name: k for k, s in enumerate(specs)}
    sorter = graphlib.TopologicalSorter({n: set(i.deps.values()) for n, i in items.items()})
    try:
        sorter.prepare()
    except graphlib.CycleError as exc:
        raise ConfigError("stage inputs form a cycle: " + ", ".join(exc.args[1])) from None
    order: list[PlanItem] = []
    ready: list[str] = []
    while sorter.is_active():
        # one at a time, the first ready stage in registry order: the order does not depend on
        # how graphlib hands out a batch of ready stages
        ready = sorted([*ready, *sorter.get_ready()], key=rank.__getitem__)
        name = ready.pop(0)
        order.append(items[name])
        sorter.done(name)
    return order


class _Spinner:
    """Elapsed-time line on a terminal while a stage without its own progress runs."""

    def __init__(self, text: str, enabled: bool):
        self.text, self.enabled = text, enabled and sys.stderr.isatty()
        self.stop = threading.Event()
        self.thread = None

    def __enter__(self):
        if self.enabled:
            t0 = time.monotonic()

            def spin():
                while not self.stop.wait(1.0):
                    sys.stderr.write(f"\r  {self.text} ... {time.monotonic() - t0:5.0f}s")
                    sys.stderr.flush()
            self.thread = threading.Thread(target=spin, daemon=True)
            self.thread.start()
        return self

    def __exit__(self, *exc):
        if self.thread:
            self.stop.set()
            self.thread.join()
            sys.stderr.write("\r\033[K")
        return False


class Runner:
    """Plan and execute a project's stages.

    Parameters
    ----------
    project : validated project.
    from_, until, only : stage selection (names).
    force : ``True`` for all selected stages, or a set of stage names.
    """

    def __init__(self, project: ProjectConfig, *, from_: str | None = None,
                 until: str | None = None, only: str | None = None,
                 force: bool | set[str] = False, quiet: bool = False,
                 specs: list[StageSpec] | None = None, executor=None):
        self.project = project
        self.quiet = quiet
        # None: every stage runs in this process, as ever; else an object whose
        # run_stage(job) -> (folder, metrics, warnings, workers) runs it elsewhere
        # (workflow.pipeline.batch.DaskExecutor: per-capture tasks on a Dask cluster)
        self.executor = executor
        self.run_id = f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}"
        self.items = resolve_order(specs if specs is not None else load_specs(), project)
        names = [i.spec.name for i in self.items]
        for opt, val in (("--from", from_), ("--until", until), ("--only", only)):
            if val is not None and val not in names:
                raise ConfigError(f"{opt}: no active stage named {val!r}",
                                  fix=did_you_mean(val, names, listing="active stages: "))
        if isinstance(force, set):
            for f in force:
                if f not in names:
                    raise ConfigError(f"--force: no active stage named {f!r}",
                                      fix=did_you_mean(f, names, listing="active stages: "))
        lo = names.index(from_) if from_ else 0
        hi = names.index(until) if until else len(names) - 1
        for k, item in enumerate(self.items):
            item.selected = (item.spec.name == only) if only else (lo <= k <= hi)
            item.forced = item.selected and (force is True or (isinstance(force, set)
                                                                and item.spec.name in force))
        if from_ and until and lo > hi:  # nothing selected: refuse rather than do nothing
            raise ConfigError(f"--from {from_} comes after --until {until}: no stage selected",
                              fix="order: " + " > ".join(names))
        self._code: dict[str, dict[str, str]] = {}
        self.work = project.work_dir
        self.digests = DigestCache(self.work / ".digests.json")
        self.lock_path = self.work / "lock.json"
        self.lock = self._read_lock()

    # ----- state -------------------------------------------------------------------------
    def _read_lock(self) -> dict:
        import json

        try:
            data = json.loads(self.lock_path.read_text())
        except (OSError, ValueError):
            return {}
        if not isinstance(data, dict):  # damaged: as if nothing had run (every stage reruns)
            return {}
        return {k: v for k, v in data.items() if isinstance(v, dict)}

    def output_dir(self, spec: StageSpec) -> Path:
        if spec.output_root == "report":
            out = self.project.report_dir
            if not inside(out, self.project.root) or out.resolve() == self.project.root.resolve():
                raise ConfigError(f"report folder {out} resolves to {out.resolve()}, outside the "
                                  "project", path=str(self.project.path), key="output.report",
                                  fix=f"remove the symlink {out}")
            return out
        out = self.work / spec.name
        if not inside(out, self.work):
            raise ConfigError(f"stage output {out} escapes the work folder {self.work}")
        return out

    def ingredients(self, item: PlanItem) -> dict[str, Any]:
        spec = item.spec
        params = self.project.stage_params.get(spec.name)
        files = self._files(spec)
        inputs = {name: self.digests.folder(self.output_dir(self._item(name).spec))
                  for name in item.deps.values()}
        out = {
            "stage": spec.name,
            "code": self.code_digest(spec),
            "params": params_to_dict(params) if params is not None else {},
            "inputs": inputs,
            "files": files,
            "libraries": {d: library_version(d) for d in spec.libraries},
        }
        if spec.records:
            out["records"] = self.records(spec)
        return out

    def code_digest(self, spec: StageSpec) -> dict[str, str]:
        """``{module: digest}`` of the stage's code: its module, every module of the package that
        it imports (directly or not, found statically) and ``workflow.stages.base``.

        Any change there reruns the stage (a changed default inside a method, a bug fix), so a
        cached result always comes from this code; a change anywhere else does not.
        """
        if spec.name not in self._code:
            modules = {_module_name(f) for f in (spec.run, spec.files, spec.applies, spec.params)
                       if f is not None}
            self._code[spec.name] = self.digests.code(
                tuple(sorted(modules | {"workflow.stages.base"})))
        return self._code[spec.name]

    def records(self, spec: StageSpec) -> dict[str, Any]:
        """What the stage reads of the runner's files (``spec.records``), as hashed into its key.

        ``lock.json``: every other stage's key, output digest and warnings (its own record is
        left out: it changes when the stage runs). ``manifest.json``: tool, Python, platform and
        library versions. Times (seconds, when a stage finished, the command line) are left out
        on purpose: they change on every run, and a report that reran on every run would never
        be up to date; a report shows the times of the run that made it.
        """
        out: dict[str, Any] = {}
        for name in spec.records:
            if name == "lock.json":
                out[name] = {k: [r.get("key"), r.get("output"), r.get("warnings", [])]
                             for k, r in sorted(self.lock.items())
                             if k != spec.name and isinstance(r, dict)}
            elif name == "manifest.json":
                out[name] = self._environment()
            else:
                raise ConfigError(f"stage '{spec.name}' declares the unknown runner record "
                                  f"{name!r}", fix="use 'lock.json' or 'manifest.json'")
        return out

    def _files(self, spec: StageSpec) -> dict[str, str | None]:
        """Digests of the project files a stage reads, keyed by path relative to the project."""
        if spec.files is None:
            return {}
        params = self.project.stage_params.get(spec.name)
        return {os.path.relpath(p, self.project.root): self.digests.path(Path(p))
                for p in spec.files(self.project, params)}

    def _item(self, name: str) -> PlanItem:
        return next(i for i in self.items if i.spec.name == name)

    def decide(self, item: PlanItem, upstream_pending: set[str]) -> tuple[bool, str]:
        """Whether ``item`` must run, and why (a user-facing reason)."""
        name = item.spec.name
        stale_inputs = [d for d in item.deps.values() if d in upstream_pending]
        if item.forced:
            return True, "forced"
        rec = self.lock.get(name)
        item.ingredients = self.ingredients(item)
        item.key = stage_key(item.ingredients)
        if stale_inputs:
            return True, "input will be rebuilt: " + ", ".join(stale_inputs)
        if item.spec.records and upstream_pending:  # (status: their records will change)
            return True, "runner records will change: " + ", ".join(sorted(upstream_pending))
        if rec is None:
            return True, "never run"
        if rec.get("key") != item.key:
            return True, explain_change(rec.get("ingredients"), item.ingredients) or "key changed"
        out = self.output_dir(item.spec)
        digest = self.digests.folder(out)
        if digest is None:
            return True, "output missing"
        if digest != rec.get("output"):
            return True, "output modified since last run"
        return False, "up to date"

    # ----- planning (status / dry-run) ---------------------------------------------------
    def plan(self) -> list[PlanItem]:
        pending: set[str] = set()
        for item in self.items:
            if not item.selected:
                item.status, item.reason = "excluded", "not selected"
                continue
            run, reason = self.decide(item, pending)
            item.status, item.reason = ("run" if run else "skip"), reason
            if run:
                pending.add(item.spec.name)
        self.digests.save()
        return self.items

    # ----- execution -------------------------------------------------------------------
    def owned(self, spec: StageSpec, folder: Path) -> bool:
        """Whether ``folder`` (a stage's output path) is the runner's to replace or remove: it
        holds :data:`OWNER_MARK`, is empty, or is exactly the output recorded in lock.json (made
        by a version that wrote no mark). Anything else may be a user's folder."""
        if folder.is_symlink() or not folder.is_dir():
            return False
        if (folder / OWNER_MARK).is_file() or not any(folder.iterdir()):
            return True
        rec = self.lock.get(spec.name)
        return isinstance(rec, dict) and rec.get("output") == self.digests.folder(folder)

    def _refuse_foreign(self, spec: StageSpec, folder: Path) -> None:
        if (folder.exists() or folder.is_symlink()) and not self.owned(spec, folder):
            kind = "a symlink" if folder.is_symlink() else (
                "a folder" if folder.is_dir() else "a file")
            raise ConfigError(f"output of stage '{spec.name}' would replace {folder}, {kind} "
                              f"that workflow did not create (no {OWNER_MARK} in it)",
                              path=str(self.project.path), key=f"output.{spec.output_root}",
                              fix="move it away (or delete it yourself), or choose another "
                              "output folder in project.yaml")

    def acquire(self):
        """The project's run lock (``work/.run.lock``, holding this pid); release with close().
        Refused (one line) when work/ or report/ became a symlink out of the project after the
        check, or when the work folder cannot be written."""
        for k, folder in (("work", self.work), ("report", self.project.report_dir)):
            if not inside(folder, self.project.root):
                raise ConfigError(f"{k} folder {folder} resolves to {folder.resolve()}, outside "
                                  "the project", path=str(self.project.path), key=f"output.{k}",
                                  fix=f"remove the symlink {folder}")
        try:
            return try_lock(self.work / ".run.lock")
        except Busy as busy:
            raise LockedError(f"another workflow run (pid {busy.holder}) is working on this "
                              "project", path=str(self.project.path),
                              fix="wait for it to finish, or stop it, then run again") from None
        except OSError as exc:
            raise os_error(exc, self.work, "the work folder") from None

    def run(self) -> list[PlanItem]:
        lock_fh = self.acquire()
        handler = None
        try:
            tmp_root = self.work / ".tmp"
            shutil.rmtree(tmp_root, ignore_errors=True)  # leftovers of interrupted runs
            tmp_root.mkdir(parents=True)
            started = time.time()
            handler = self._log_file()
            for item in self.items:
                if not item.selected:
                    item.status, item.reason = "excluded", "not selected"
                    missing = self.lock.get(item.spec.name) is None
                    if missing and any(i.selected and item.spec.name in i.deps.values()
                                       for i in self.items):
                        raise ConfigError(f"stage '{item.spec.name}' has never run but a selected "
                                          "stage needs it", path=str(self.project.path),
                                          fix="run without --only/--from first")
                    continue
                run, reason = self.decide(item, set())
                if not run:
                    item.status, item.reason = "skip", reason
                    rec = self.lock.get(item.spec.name, {})
                    item.metrics = rec.get("metrics", {})
                    item.warnings = rec.get("warnings", [])
                    log.info("%s: %s", item.spec.name, reason)
                    continue
                item.status, item.reason = "run", reason
                log.info("%s: %s", item.spec.name, reason)
                self.write_manifest(started)  # so a stage (report) sees this run's manifest
                self._execute(item, tmp_root)
            self.write_manifest(started)
            return self.items
        finally:
            self.digests.save()
            lock_fh.close()
            if handler is not None:  # (several projects run in one process: workflow batch)
                log.removeHandler(handler)
                handler.close()

    def _execute(self, item: PlanItem, tmp_root: Path) -> None:
        spec = item.spec
        if not item.ingredients:
            item.ingredients = self.ingredients(item)
            item.key = stage_key(item.ingredients)
        self._refuse_foreign(spec, self.output_dir(spec))  # before any work is done
        t0 = time.monotonic()
        if self.executor is None:
            tmp, workers = self._run_here(item, tmp_root), []
        else:
            tmp, workers = self._run_elsewhere(item, tmp_root)
        item.seconds = time.monotonic() - t0
        # A stage may create project files it reads (synthetic calibration images rendered on
        # first use): record those as they are now, so the next run does not see them "change".
        before = item.ingredients["files"]
        after = self._files(spec)
        created = {k: v for k, v in after.items() if before.get(k) is None}
        if created:
            item.ingredients["files"] = {**before, **created}
            item.key = stage_key(item.ingredients)
        final = self.output_dir(spec)
        old = tmp_root / f"{spec.name}.old.{os.getpid()}"
        self._refuse_foreign(spec, final)
        (tmp / OWNER_MARK).write_text("made by 'workflow run': replaced on every run of stage "
                                      f"'{spec.name}'; do not keep files here\n")
        if final.exists():
            os.replace(final, old)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
        self.lock[spec.name] = {
            "key": item.key, "ingredients": item.ingredients,
            "output": self.digests.folder(final), "seconds": round(item.seconds, 3),
            "metrics": item.metrics, "warnings": item.warnings,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "run": self.run_id, **({"workers": workers} if workers else {}),
        }
        atomic_write_json(self.lock_path, self.lock)
        self.digests.save()
        log.info("%s: done in %.1f s", spec.name, item.seconds)

    def _run_here(self, item: PlanItem, tmp_root: Path) -> Path:
        """Run a stage in this process into a new folder under ``tmp_root``."""
        spec = item.spec
        tmp = tmp_root / f"{spec.name}.{os.getpid()}"
        tmp.mkdir(parents=True)
        ctx = StageContext(spec=spec, project=self.project,
                           params=self.project.stage_params.get(spec.name),
                           inputs={n: self.output_dir(self._item(n).spec)
                                   for n in item.deps.values()},
                           out=tmp, log=log, quiet=self.quiet, resolved=dict(item.deps))
        try:
            with _Spinner(spec.name, not self.quiet):
                spec.run(ctx)
        except WorkflowError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            exc.stage = spec.name
            raise
        except KeyboardInterrupt:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        except Exception as exc:  # a bug or an unexpected failure: log it in full
            shutil.rmtree(tmp, ignore_errors=True)
            log.debug("stage %s failed:\n%s", spec.name, traceback.format_exc())
            if isinstance(exc, OSError) and exc.errno is not None:  # disk full, read-only, ...
                err = os_error(exc, what=f"stage '{spec.name}' failed", cls=StageError)
            else:
                err = StageError(f"stage '{spec.name}' failed: {exc.__class__.__name__}: {exc}",
                                 fix=f"details in {self.work / 'workflow.log'}")
            err.stage = spec.name
            raise err from None
        item.metrics, item.warnings = ctx.metrics, ctx.warnings
        return tmp

    def _run_elsewhere(self, item: PlanItem, tmp_root: Path) -> tuple[Path, list[str]]:
        """Run a stage through the executor; its warnings are logged here."""
        from .tasks import StageJob

        spec = item.spec
        job = StageJob(stage=spec.name, project=self.project,
                       params=self.project.stage_params.get(spec.name),
                       inputs={n: str(self.output_dir(self._item(n).spec))
                               for n in item.deps.values()},
                       resolved=dict(item.deps), tmp_root=str(tmp_root))
        try:
            tmp, item.metrics, item.warnings, workers = self.executor.run_stage(job)
        except WorkflowError as exc:
            if getattr(exc, "details", None):
                log.debug("stage %s failed:\n%s", spec.name, exc.details)
            exc.stage = spec.name
            raise
        for w in item.warnings:
            log.warning("%s: %s: %s", self.project.name, spec.name, w)
        return Path(tmp), workers

    def _log_file(self) -> logging.Handler | None:
        """Log this run into ``work/workflow.log``: the records of this thread only (the batch
        runs one project per thread); the new handler, ``None`` when one was there already."""
        path = self.work / "workflow.log"
        for h in log.handlers:
            if isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path:
                return None
        fh = logging.FileHandler(path)
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        thread = threading.get_ident()
        fh.addFilter(lambda record: record.thread == thread)
        log.addHandler(fh)
        return fh

    def write_manifest(self, started: float) -> Path:
        stages = []
        for item in self.items:
            rec = self.lock.get(item.spec.name, {})
            code = (rec.get("ingredients") or item.ingredients).get("code")
            stages.append({
                "name": item.spec.name, "code": combine(code) if isinstance(code, dict) else code,
                "status": item.status,
                "reason": item.reason, "key": rec.get("key"),
                "params": (rec.get("ingredients") or item.ingredients).get("params"),
                "inputs": (rec.get("ingredients") or item.ingredients).get("inputs"),
                "files": (rec.get("ingredients") or item.ingredients).get("files"),
                "output": rec.get("output"), "seconds": rec.get("seconds"),
                "seconds_this_run": round(item.seconds, 3),
                "metrics": rec.get("metrics", {}), "warnings": rec.get("warnings", []),
                "run": rec.get("run"), **({"workers": rec["workers"]} if "workers" in rec else {}),
            })
        manifest = {
            **self._environment(),
            "project": {"name": self.project.name, "path": str(self.project.path)},
            "command": sys.argv, "run": self.run_id,
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
            "seconds": round(time.time() - started, 3),
            "stages": stages,
        }
        return atomic_write_json(self.work / "manifest.json", manifest)

    @staticmethod
    def _environment() -> dict[str, Any]:
        return {"tool": {"name": "workflow", "version": __version__},
                "python": platform.python_version(), "platform": platform.platform(),
                "libraries": {d: library_version(d) for d in MANIFEST_LIBRARIES}}

    def clean(self, stage: str | None = None) -> list[Path]:
        """Remove the outputs of one stage (or all) and their lock entries."""
        lock_fh = self.acquire()
        try:
            removed = []
            chosen = [i for i in self.items if stage is None or i.spec.name == stage]
            for item in chosen:  # refuse before removing anything
                self._refuse_foreign(item.spec, self.output_dir(item.spec))
            for item in chosen:
                out = self.output_dir(item.spec)
                if out.exists():
                    shutil.rmtree(out)
                    removed.append(out)
                self.lock.pop(item.spec.name, None)
            atomic_write_json(self.lock_path, self.lock)
            return removed
        finally:
            lock_fh.close()
