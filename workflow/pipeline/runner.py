"""Run a project's stages in dependency order, skipping those that are up to date.

Decisions (see docs/getting-started.md for the user's view):

* A stage reruns when its key changes (name, version, params, upstream output digests, project
  files it reads, library versions) or when its output folder is missing or was modified. Since
  upstream digests are of *outputs*, a stage that reruns with an identical result does not make its
  downstream rerun.
* Outputs are built in ``work/.tmp/`` and renamed into place only on success; the lock file
  (``work/lock.json``) is updated after the rename, so an interruption at any point leaves either
  the old complete state or a stage that the next run redoes.
* One run at a time per project: an exclusive ``flock`` on ``work/.run.lock``; a second run is
  refused at once with the holder's pid.
"""

from __future__ import annotations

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
from ..core.errors import ConfigError, LockedError, StageError, WorkflowError, os_error
from ..core.options import params_to_dict
from ..io.atomic import atomic_write_json
from ..io.lockwait import try_lock
from ..stages.base import StageContext, StageSpec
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


@dataclass
class PlanItem:
    spec: StageSpec
    deps: dict[str, str]  # declared token -> resolved stage name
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
        deps = {}
        for tok in s.inputs:
            optional = tok.endswith("?")
            alts = tok.rstrip("?").split("|")
            hit = next((a for a in alts if a in active), None)
            if hit is None:
                if optional:
                    continue
                raise ConfigError(f"stage '{s.name}' needs '{tok}', which is not active for this "
                                  "project", path=str(project.path),
                                  fix="check 'calibration' and 'captures' in project.yaml")
            deps[tok.rstrip("?")] = hit
        items[s.name] = PlanItem(s, deps)
    order: list[PlanItem] = []
    done: set[str] = set()
    pending = [s.name for s in specs if s.name in items]
    while pending:
        for name in pending:
            if all(d in done for d in items[name].deps.values()):
                order.append(items[name])
                done.add(name)
                pending.remove(name)
                break
        else:
            raise ConfigError("stage inputs form a cycle: " + ", ".join(pending))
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
                 specs: list[StageSpec] | None = None):
        self.project = project
        self.quiet = quiet
        self.items = resolve_order(specs if specs is not None else load_specs(), project)
        names = [i.spec.name for i in self.items]
        for opt, val in (("--from", from_), ("--until", until), ("--only", only)):
            if val is not None and val not in names:
                import difflib

                close = difflib.get_close_matches(val, names, n=1)
                raise ConfigError(f"{opt}: no active stage named {val!r}",
                                  fix=(f"did you mean '{close[0]}'?" if close else
                                       "active stages: " + ", ".join(names)))
        if isinstance(force, set):
            for f in force:
                if f not in names:
                    raise ConfigError(f"--force: no active stage named {f!r}",
                                      fix="active stages: " + ", ".join(names))
        lo = names.index(from_) if from_ else 0
        hi = names.index(until) if until else len(names) - 1
        for k, item in enumerate(self.items):
            item.selected = (item.spec.name == only) if only else (lo <= k <= hi)
            item.forced = item.selected and (force is True or (isinstance(force, set)
                                                                and item.spec.name in force))
        if from_ and until and lo > hi:  # nothing selected: refuse rather than do nothing
            raise ConfigError(f"--from {from_} comes after --until {until}: no stage selected",
                              fix="order: " + " > ".join(names))
        self._code: str | None = None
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
        return {
            "stage": spec.name,
            "version": spec.version,
            "code": self.code_digest(),
            "params": params_to_dict(params) if params is not None else {},
            "inputs": inputs,
            "files": files,
            "libraries": {d: library_version(d) for d in spec.libraries},
        }

    def code_digest(self) -> str:
        """Digest of the workflow package's source: any code change reruns the stages.

        Stage versions mark intended changes of meaning; this catches everything else (a changed
        default inside a method, a bug fix), so a cached result always comes from this code.
        """
        if self._code is None:
            import hashlib

            pkg = Path(__file__).resolve().parents[1]
            h = hashlib.sha256()
            for p in sorted(pkg.rglob("*.py")):
                h.update(p.relative_to(pkg).as_posix().encode() + b"\0")
                h.update(self.digests.file(p).encode())
            self._code = f"{__version__}:{h.hexdigest()[:16]}"
        return self._code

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
        for k, folder in (("work", self.work), ("report", self.project.report_dir)):
            if not inside(folder, self.project.root):  # a symlink made after the check
                raise ConfigError(f"{k} folder {folder} resolves to {folder.resolve()}, outside "
                                  "the project", path=str(self.project.path), key=f"output.{k}",
                                  fix=f"remove the symlink {folder}")
        try:
            self.work.mkdir(parents=True, exist_ok=True)
            fh, holder = try_lock(self.work / ".run.lock", notice=log.warning)
        except OSError as exc:
            raise os_error(exc, self.work, "the work folder") from None
        if fh is None:
            raise LockedError(f"another workflow run (pid {holder.split()[0]}) is working on this "
                              "project", path=str(self.project.path),
                              fix="wait for it to finish, or stop it, then run again")
        return fh

    def run(self) -> list[PlanItem]:
        lock_fh = self.acquire()
        try:
            tmp_root = self.work / ".tmp"
            shutil.rmtree(tmp_root, ignore_errors=True)  # leftovers of interrupted runs
            tmp_root.mkdir(parents=True)
            started = time.time()
            self._log_file()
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

    def _execute(self, item: PlanItem, tmp_root: Path) -> None:
        spec = item.spec
        if not item.ingredients:
            item.ingredients = self.ingredients(item)
            item.key = stage_key(item.ingredients)
        self._refuse_foreign(spec, self.output_dir(spec))  # before any work is done
        tmp = tmp_root / f"{spec.name}.{os.getpid()}"
        tmp.mkdir(parents=True)
        ctx = StageContext(spec=spec, project=self.project,
                           params=self.project.stage_params.get(spec.name),
                           inputs={n: self.output_dir(self._item(n).spec)
                                   for n in item.deps.values()},
                           out=tmp, log=log, quiet=self.quiet)
        t0 = time.monotonic()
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
        item.seconds = time.monotonic() - t0
        item.metrics, item.warnings = ctx.metrics, ctx.warnings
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
        }
        atomic_write_json(self.lock_path, self.lock)
        self.digests.save()
        log.info("%s: done in %.1f s", spec.name, item.seconds)

    def _log_file(self) -> None:
        path = self.work / "workflow.log"
        for h in log.handlers:
            if isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path:
                return
        fh = logging.FileHandler(path)
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(fh)

    def write_manifest(self, started: float) -> Path:
        stages = []
        for item in self.items:
            rec = self.lock.get(item.spec.name, {})
            stages.append({
                "name": item.spec.name, "version": item.spec.version, "status": item.status,
                "reason": item.reason, "key": rec.get("key"),
                "params": (rec.get("ingredients") or item.ingredients).get("params"),
                "inputs": (rec.get("ingredients") or item.ingredients).get("inputs"),
                "files": (rec.get("ingredients") or item.ingredients).get("files"),
                "output": rec.get("output"), "seconds": rec.get("seconds"),
                "seconds_this_run": round(item.seconds, 3),
                "metrics": rec.get("metrics", {}), "warnings": rec.get("warnings", []),
            })
        manifest = {
            "tool": {"name": "workflow", "version": __version__},
            "python": platform.python_version(), "platform": platform.platform(),
            "libraries": {d: library_version(d) for d in MANIFEST_LIBRARIES},
            "project": {"name": self.project.name, "path": str(self.project.path)},
            "command": sys.argv,
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
            "seconds": round(time.time() - started, 3),
            "stages": stages,
        }
        return atomic_write_json(self.work / "manifest.json", manifest)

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
