"""Calibration sessions: ``calib/<session>/session.yaml`` read, validated, resolved to image pairs.

A session is a folder holding checkerboard images of one stereo rig and a ``session.yaml``::

    board: {inner_corners: [9, 6], square_mm: 24.23}   # columns x rows of *inner* corners, mm
    left: "left*.jpg"                                   # globs relative to the session folder
    right: "right*.jpg"                                 # paired in sorted order
    synthetic: rig.yaml                                 # optional: rendered by workflow.synth
    options: {max_rms_px: 1.0, min_views: 6}            # optional: CalibrationOptions

Every problem is one :class:`~workflow.core.errors.ConfigError` / :class:`~workflow.core.errors.InputError`
line ``session.yaml:LINE: key: problem (got X); fix``. This module does not import cv2, so
projects validate quickly.
"""

from __future__ import annotations

import fnmatch
import glob
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..core.calibrate import CalibrationOptions
from ..core.checkerboard import BoardParams
from ..core.errors import ConfigError, InputError, did_you_mean
from ..core.options import params_from_mapping
from .yaml_io import load_yaml

TOP_KEYS = ("board", "left", "right", "synthetic", "options", "description")


@dataclass(frozen=True)
class Session:
    """A validated session: board, options and the paired image files (absolute, sorted)."""

    path: Path                      # session.yaml
    board: BoardParams
    options: CalibrationOptions
    left_glob: str
    right_glob: str
    synthetic: Path | None = None
    lines: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def root(self) -> Path:
        return self.path.parent

    @property
    def work_dir(self) -> Path:
        return self.root / "work"

    def relative(self, p: Path) -> Path:
        """``p`` relative to the session folder (may start with ``..``)."""
        return Path(os.path.relpath(p, self.root))

    def pairs(self) -> list[tuple[Path, Path]]:
        """The left/right image pairs present now.

        A synthetic session's images are rendered by the calibrate stage before it asks
        (:mod:`workflow.synth` is a layer above io).

        Raises
        ------
        InputError
            When a glob matches nothing or the two globs match different numbers of files
            (naming the files without a partner).
        """
        left = self._glob("left", self.left_glob)
        right = self._glob("right", self.right_glob)
        if len(left) != len(right):
            self._unpaired(left, right)
        return list(zip(left, right))

    def image_files(self) -> list[Path]:
        """The image files present now (without rendering), for cache keys."""
        return sorted({p for g in (self.left_glob, self.right_glob)
                       for p in map(Path, glob.glob(str(self.root / g))) if p.is_file()})

    def _glob(self, side: str, pattern: str) -> list[Path]:
        files = sorted(p for p in map(Path, glob.glob(str(self.root / pattern))) if p.is_file())
        if not files:
            raise InputError(f"no image matches (got {pattern!r} in {self.root})",
                             path=str(self.path), line=self.lines.get(side), key=side,
                             fix="check the glob; it is relative to the session folder")
        return files

    def _unpaired(self, left: list[Path], right: list[Path]):
        lk = {wildcard_key(self.left_glob, self.relative(p)): p for p in left}
        rk = {wildcard_key(self.right_glob, self.relative(p)): p for p in right}
        missing = [f"{p.name} has no right image" for k, p in sorted(lk.items()) if k not in rk]
        missing += [f"{p.name} has no left image" for k, p in sorted(rk.items()) if k not in lk]
        detail = "; ".join(missing) if missing else "pairing is by sorted order"
        raise InputError(f"{len(left)} left images but {len(right)} right images ({detail})",
                         path=str(self.path), line=self.lines.get("right"), key="right",
                         fix="add the missing images or delete their partners")


def wildcard_key(pattern: str, rel: Path) -> str:
    """The part of a name matched by the wildcards of ``pattern`` ("left*.jpg": left03 -> 03)."""
    rx = re.sub(r"\\\*|\\\?", lambda m: "(.*)" if m.group() == r"\*" else "(.)",
                re.escape(Path(pattern).as_posix()))
    m = re.fullmatch(rx, rel.as_posix())
    if m is None:  # character classes etc.: fall back to the whole name
        return rel.as_posix() if not fnmatch.fnmatch(rel.as_posix(), pattern) else rel.stem
    return "|".join(m.groups())


def _unknown(path: Path, lines: dict, key: str, name, known) -> ConfigError:
    dotted = f"{key}.{name}" if key else str(name)
    return ConfigError(f"unknown key (got {name!r})", path=str(path), line=lines.get(dotted),
                       key=dotted, fix=did_you_mean(name, known))


def load_session(session: str | Path) -> Session:
    """Read and validate a session folder (or its session.yaml).

    Raises
    ------
    ConfigError
        Unknown keys (with a did-you-mean), missing or mistyped values, implausible units.
    """
    session = Path(session)
    path = session / "session.yaml" if session.is_dir() else session
    if not path.exists():  # anything else there (a FIFO, a folder) is refused by load_yaml
        raise ConfigError("calibration session not found", path=str(path),
                          fix="give a folder holding session.yaml (see docs/calibration.md)")
    data, lines = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"must be a mapping (got {data!r})", path=str(path), line=1,
                          fix="write board:, left: and right: keys")
    for k in data:
        if k not in TOP_KEYS:
            raise _unknown(path, lines, "", k, TOP_KEYS)
    for k in ("board", "left", "right"):
        if k not in data:
            raise ConfigError(f"missing key {k!r}", path=str(path), line=1, key=k,
                              fix="see docs/calibration.md for the session.yaml format")
    board = params_from_mapping(BoardParams, data["board"], path=str(path), key="board",
                                lines=lines, base_line=lines.get("board"))
    options = params_from_mapping(CalibrationOptions, data.get("options"), path=str(path),
                                  key="options", lines=lines, base_line=lines.get("options"))
    for k in ("left", "right"):
        if not isinstance(data[k], str) or not data[k].strip():
            raise ConfigError(f"must be a glob string (got {data[k]!r})", path=str(path),
                              line=lines.get(k), key=k, fix='quote it, e.g. "left*.jpg"')
    synthetic = None
    if data.get("synthetic") is not None:
        synthetic = path.parent / str(data["synthetic"])
        if not synthetic.is_file():
            raise ConfigError(f"rig file not found (got {data['synthetic']!r})", path=str(path),
                              line=lines.get("synthetic"), key="synthetic",
                              fix="give a rig YAML relative to the session folder")
    return Session(path.resolve(), board, options, data["left"], data["right"],
                   synthetic.resolve() if synthetic else None, lines)
