"""The stage protocol.

A stage is a module ``workflow/stages/<name>.py`` that defines ``SPEC = StageSpec(...)``. The
runner (``workflow/pipeline/runner.py``) orders stages by their declared inputs, computes each stage's
cache key, and calls ``SPEC.run(ctx)`` with a :class:`StageContext` whose ``out`` is an empty
temporary folder. Everything the stage produces goes into ``ctx.out``; on success the runner moves
it atomically to ``<project>/work/<name>/`` (or ``<project>/report/`` for ``output_root="report"``).

Rules for stage modules
-----------------------
* Import only the standard library, numpy and ``workflow`` light modules at module level; import
  cv2/open3d/pyvista/pycolmap inside ``run``, so ``workflow check`` stays fast.
* Read inputs only through ``ctx.input(role)`` / ``ctx.optional(role)`` (upstream stage
  folders, by the role names of ``SPEC.inputs``), from the files returned by
  ``SPEC.files(project, params)`` and from the runner files named in ``SPEC.records`` (all are
  hashed into the cache key). Never read another stage's folder by guessing its path.
* Write only into ``ctx.out``. Record numbers with ``ctx.metric(name, value)`` and problems the user
  should see with ``ctx.warn(message)``. Raise :class:`workflow.core.errors.WorkflowError` subclasses
  for bad input (one line, file + problem + fix).
* There is no version to bump: the cache key holds the digest of the stage module and of every
  module it imports (:mod:`workflow.io.digest`), so any change of the code reruns the stage.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from ..core.options import NoParams


@dataclass(frozen=True)
class StageSpec:
    """Declaration of one stage.

    Attributes
    ----------
    name : registry name, also the output folder name.
    run : ``run(ctx: StageContext) -> None``.
    params : frozen dataclass of parameters (see :mod:`workflow.core.options`); YAML ``stages.<name>``.
    inputs : upstream stages, one token per role (see :class:`Input`): ``"calibrate"`` is
        required; ``"synth?"`` is optional (used when that stage is active for the project);
        ``"disparity=planefill|match"`` is the role ``disparity``, filled by the first active of
        the stages named. The runner resolves them once: ``ctx.input("disparity")`` is the folder,
        ``ctx.resolved["disparity"]`` the stage chosen.
    files : ``files(project, params) -> list[Path]`` of project files the stage reads; hashed.
    records : runner files in ``work/`` the stage reads (``"lock.json"``, ``"manifest.json"``);
        the runner hashes what in them describes results (not times) into the key, see
        :meth:`workflow.pipeline.runner.Runner.records`. Read them with ``ctx.record(name)``.
    libraries : pip distribution names whose versions enter the cache key.
    applies : ``applies(project) -> bool``; an inactive stage is skipped silently.
    output_root : ``"work"`` or ``"report"``.
    description : one line for ``workflow status`` and the docs.
    """

    name: str
    run: Callable[["StageContext"], None]
    params: type = NoParams
    inputs: tuple[str, ...] = ()
    files: Callable[[Any, Any], list[Path]] | None = None
    records: tuple[str, ...] = ()
    libraries: tuple[str, ...] = ("numpy",)
    applies: Callable[[Any], bool] | None = None
    output_root: str = "work"
    description: str = ""


@dataclass(frozen=True)
class Input:
    """One declared input: a role and the stages that can fill it, in order of preference.

    Token syntax: ``[role=]stage[|stage...][?]``; ``"rectify"`` is the role ``rectify`` filled by
    that stage, ``"images=denoise|rectify"`` the role ``images`` filled by ``denoise`` when it is
    active, else by ``rectify``; a trailing ``?`` makes the input optional. A token with
    alternatives must name its role (the stage code asks for the role, never for a stage).
    """

    role: str
    stages: tuple[str, ...]
    optional: bool = False

    @classmethod
    def parse(cls, token: str) -> Input:
        optional = token.endswith("?")
        body = token[:-1] if optional else token
        role, sep, alts = body.rpartition("=")
        stages = tuple(alts.split("|"))
        if not sep and len(stages) > 1:
            raise ValueError(f"input {token!r} offers alternatives: name its role, "
                             f"'ROLE={body}'")
        return cls(role if sep else stages[0], stages, optional)


def resolve_inputs(spec: StageSpec, available: Collection[str]) -> tuple[dict[str, str],
                                                                          list[str]]:
    """``({role: stage chosen}, [tokens of required inputs none of whose stages is available])``.

    Optional inputs with no available stage are left out of the mapping.
    """
    chosen, missing = {}, []
    for token in spec.inputs:
        inp = Input.parse(token)
        hit = next((s for s in inp.stages if s in available), None)
        if hit is not None:
            chosen[inp.role] = hit
        elif not inp.optional:
            missing.append(token)
    return chosen, missing


@dataclass
class StageContext:
    """What a running stage gets from the runner.

    ``inputs`` maps upstream *stage names* to their output folders and ``resolved`` the roles
    of ``spec.inputs`` to those names (the runner's choice). Built without ``resolved`` (tests),
    the roles are resolved over the stages given in ``inputs``.
    """

    spec: StageSpec
    project: Any  # workflow.pipeline.config.ProjectConfig
    params: Any
    inputs: dict[str, Path]
    out: Path
    log: logging.Logger
    quiet: bool = False
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    resolved: dict[str, str] | None = None

    def __post_init__(self):
        if self.resolved is None:
            self.resolved = resolve_inputs(self.spec, self.inputs)[0]

    def metric(self, name: str, value: Any) -> None:
        """Record a metric (number, string or small JSON-able structure) for the manifest."""
        self.metrics[name] = value

    def warn(self, message: str) -> None:
        """Record a warning; it is logged now and repeated in the run summary and manifest."""
        self.warnings.append(message)
        self.log.warning("%s: %s", self.spec.name, message)

    def input(self, role: str) -> Path:
        """Output folder of the stage that fills ``role`` (KeyError with a clear message)."""
        folder = self.optional(role)
        if folder is None:
            raise KeyError(f"stage {self.spec.name} has no input {role!r}; "
                           f"it has {sorted(self.resolved)}")
        return folder

    def optional(self, role: str) -> Path | None:
        """Output folder for an optional input's ``role``, ``None`` when no stage fills it."""
        stage = self.resolved.get(role)
        return self.inputs.get(stage) if stage is not None else None

    def record(self, name: str) -> Any:
        """A runner file declared in ``spec.records`` (parsed JSON; ``None`` when absent)."""
        if name not in self.spec.records:
            raise KeyError(f"stage {self.spec.name} reads {name!r} without declaring it in "
                           "SPEC.records (so it is not in the cache key)")
        try:
            return json.loads((Path(self.project.work_dir) / name).read_text())
        except (OSError, ValueError):
            return None

    def progress(self, items: Iterable, total: int | None = None, desc: str = "") -> Iterator:
        """Iterate ``items`` showing ``desc k/N`` and elapsed time on stderr."""
        return Progress(items, total=total, desc=desc or self.spec.name, quiet=self.quiet)


class Progress:
    """A minimal progress bar (stderr; redraws in place on a terminal, else one line per 10 %)."""

    def __init__(self, items: Iterable, total: int | None = None, desc: str = "",
                 quiet: bool = False):
        self.items = items
        self.total = total if total is not None else (len(items) if hasattr(items, "__len__") else None)
        self.desc = desc
        self.quiet = quiet
        self.tty = sys.stderr.isatty()

    def _show(self, k: int, t0: float, final: bool = False) -> None:
        if self.quiet:
            return
        el = time.monotonic() - t0
        if self.total:
            frac = k / self.total
            bar = "#" * int(frac * 20)
            text = f"  {self.desc} [{bar:<20}] {k}/{self.total} {el:6.1f}s"
        else:
            text = f"  {self.desc} {k} {el:6.1f}s"
        if self.tty:
            sys.stderr.write("\r" + text + ("\n" if final else ""))
            sys.stderr.flush()
        elif final or (self.total and k and (k * 10 // self.total) != ((k - 1) * 10 // self.total)):
            sys.stderr.write(text + "\n")

    def __iter__(self):
        t0 = time.monotonic()
        k = 0
        self._show(0, t0)
        for item in self.items:
            yield item
            k += 1
            self._show(k, t0, final=(self.total is not None and k == self.total))
        if self.total is None:
            self._show(k, t0, final=True)
