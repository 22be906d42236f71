"""The stage protocol.

A stage is a module ``workflow/stages/<name>.py`` that defines ``SPEC = StageSpec(...)``. The
runner (``workflow/runner.py``) orders stages by their declared inputs, computes each stage's
cache key, and calls ``SPEC.run(ctx)`` with a :class:`StageContext` whose ``out`` is an empty
temporary folder. Everything the stage produces goes into ``ctx.out``; on success the runner moves
it atomically to ``<project>/work/<name>/`` (or ``<project>/report/`` for ``output_root="report"``).

Rules for stage modules
-----------------------
* Import only the standard library, numpy and ``workflow`` light modules at module level; import
  cv2/open3d/pyvista/pycolmap inside ``run``, so ``workflow check`` stays fast.
* Read inputs only from ``ctx.inputs[...]`` (upstream stage folders) and from the files returned
  by ``SPEC.files(project, params)`` (they are hashed into the cache key). Never read another
  stage's folder by guessing its path.
* Write only into ``ctx.out``. Record numbers with ``ctx.metric(name, value)`` and problems the user
  should see with ``ctx.warn(message)``. Raise :class:`workflow.core.errors.WorkflowError` subclasses
  for bad input (one line, file + problem + fix).
* Bump ``version`` whenever the meaning or format of the outputs changes.
"""

from __future__ import annotations

import logging
import sys
import time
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
    version : bump when outputs change meaning; part of the cache key.
    run : ``run(ctx: StageContext) -> None``.
    params : frozen dataclass of parameters (see :mod:`workflow.core.options`); YAML ``stages.<name>``.
    inputs : upstream stage tokens. ``"calibrate"`` is required; ``"synth?"`` is optional (used
        when that stage is active for the project); ``"planefill|match"`` takes the first active.
        ``ctx.inputs`` maps the *resolved* stage name to its output folder.
    files : ``files(project, params) -> list[Path]`` of project files the stage reads; hashed.
    libraries : pip distribution names whose versions enter the cache key.
    applies : ``applies(project) -> bool``; an inactive stage is skipped silently.
    output_root : ``"work"`` or ``"report"``.
    description : one line for ``workflow status`` and the docs.
    """

    name: str
    version: str
    run: Callable[["StageContext"], None]
    params: type = NoParams
    inputs: tuple[str, ...] = ()
    files: Callable[[Any, Any], list[Path]] | None = None
    libraries: tuple[str, ...] = ("numpy",)
    applies: Callable[[Any], bool] | None = None
    output_root: str = "work"
    description: str = ""


@dataclass
class StageContext:
    """What a running stage gets from the runner."""

    spec: StageSpec
    project: Any  # workflow.pipeline.config.ProjectConfig
    params: Any
    inputs: dict[str, Path]
    out: Path
    log: logging.Logger
    quiet: bool = False
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def metric(self, name: str, value: Any) -> None:
        """Record a metric (number, string or small JSON-able structure) for the manifest."""
        self.metrics[name] = value

    def warn(self, message: str) -> None:
        """Record a warning; it is logged now and repeated in the run summary and manifest."""
        self.warnings.append(message)
        self.log.warning("%s: %s", self.spec.name, message)

    def input(self, name: str) -> Path:
        """Output folder of the upstream stage ``name`` (KeyError with a clear message)."""
        try:
            return self.inputs[name]
        except KeyError:
            raise KeyError(f"stage {self.spec.name} has no input {name!r}; "
                           f"it has {sorted(self.inputs)}") from None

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
