"""The validated project: what stages see as ``ctx.project``.

Built by :func:`workflow.pipeline.config.load_project` from ``project.yaml``. All paths are absolute,
resolved relative to the project file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class CaptureConfig:
    """One stereo capture of the project.

    Either ``left``/``right`` image files (absolute paths), or ``synthetic``: a scene YAML that the
    ``synth`` stage renders into ``work/synth/<name>/``.
    """

    name: str
    left: Path | None = None
    right: Path | None = None
    synthetic: Path | None = None
    line: int | None = None


@dataclass(frozen=True)
class RectifiedInput:
    """Already-rectified input with a Middlebury-style ``calib.txt`` (skips calibrate/rectify)."""

    calib_txt: Path
    line: int | None = None


@dataclass(frozen=True)
class ObjectConfig:
    """A measured object (validated by :mod:`workflow.stages.objects`)."""

    name: str
    type: str
    spec: Any  # a dataclass instance of the type's schema
    line: int | None = None


@dataclass(frozen=True)
class ProjectConfig:
    path: Path                     # the project.yaml
    name: str
    schema_version: int
    calibration: Path | None       # calibration session folder (contains session.yaml)
    rectified: RectifiedInput | None
    captures: tuple[CaptureConfig, ...]
    stage_params: dict[str, Any]   # stage name -> params dataclass instance (effective)
    objects: tuple[ObjectConfig, ...] = ()
    fail_on_check: bool = False
    work: Path | None = None       # output folders (default <project>/work, <project>/report);
    report: Path | None = None     # config.py refuses any that escape the project folder
    lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False)

    @property
    def root(self) -> Path:
        return self.path.parent

    @property
    def work_dir(self) -> Path:
        return self.work or self.root / "work"

    @property
    def report_dir(self) -> Path:
        return self.report or self.root / "report"

    def line(self, key: str) -> int | None:
        """Line number of a dotted key in project.yaml (for error messages)."""
        return self.lines.get(key)
