"""Tolerant reader of Middlebury-style ``calib.txt`` files (already-rectified stereo pairs).

The format (Middlebury 2014, also used by ETH3D two-view) is ``key=value`` per line::

    cam0=[1004.821 0 323.033; 0 1004.821 240.899; 0 0 1]
    cam1=[1004.821 0 392.829; 0 1004.821 240.899; 0 0 1]
    doffs=69.796
    baseline=342.789          # mm
    width=699
    height=476
    ndisp=83

Tolerated: spaces around ``=`` and inside brackets, commas instead of spaces, blank lines, ``#``
comments, Windows line ends, unknown keys (kept in ``extra``). ``doffs`` defaults to
``cam1 cx - cam0 cx`` when missing; a given ``doffs`` that disagrees with the matrices by more
than 0.01 px is an error, as are differing focal lengths or ``cy`` (the pair is then not rectified).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.camera import RectifiedGeometry
from ..core.errors import InputError

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass(frozen=True)
class MiddleburyCalib:
    cam0: np.ndarray            # 3x3
    cam1: np.ndarray            # 3x3
    baseline_mm: float
    doffs_px: float
    width: int | None = None
    height: int | None = None
    ndisp: int | None = None
    extra: dict = field(default_factory=dict)

    def geometry(self, image_size: tuple[int, int] | None = None) -> RectifiedGeometry:
        """The pair's ``stereo.yaml`` geometry (left camera = ``cam0``; R1 = identity).

        ``image_size`` (width, height) is used when the file gives no width/height.
        """
        size = (self.width, self.height) if self.width and self.height else image_size
        if size is None:
            raise ValueError("image size unknown: calib.txt has no width/height")
        cx = float(self.cam0[0, 2])
        return RectifiedGeometry(f_px=float(self.cam0[0, 0]), cx_px=cx,
                                 cy_px=float(self.cam0[1, 2]), cx_right_px=cx + self.doffs_px,
                                 baseline_mm=self.baseline_mm,
                                 image_size=(int(size[0]), int(size[1])))


def read_middlebury_calib(path: str | os.PathLike) -> MiddleburyCalib:
    """Parse a ``calib.txt``.

    Raises
    ------
    InputError
        One line with the file, the line number and the fix, for a missing file, a missing
        ``cam0``/``cam1``/``baseline``, a malformed matrix or number, or an unrectified pair.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("calib.txt not found", path=str(path), fix="check calibration.calib_txt")
    values: dict[str, tuple[str, int]] = {}
    for no, raw in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z_]\w*)\s*[=:]\s*(.*)", line)
        if not m:
            raise InputError(f"not a 'key=value' line (got {raw.strip()!r})", path=str(path),
                             line=no, fix="write one key=value per line, as Middlebury does")
        values[m.group(1).lower()] = (m.group(2).strip(), no)

    def number(key: str, default=None, cast=float):
        if key not in values:
            if default is not None or key in ("doffs", "width", "height", "ndisp"):
                return default
            raise InputError(f"missing {key}", path=str(path),
                             fix=f"add a line '{key}=...' ({'mm' if key == 'baseline' else 'px'})")
        text, no = values[key]
        if not re.fullmatch(_NUM, text):
            raise InputError(f"{key} must be a number (got {text!r})", path=str(path), line=no,
                             fix=f"write {key}=NUMBER")
        return cast(float(text))

    def matrix(key: str) -> np.ndarray:
        if key not in values:
            raise InputError(f"missing {key}", path=str(path),
                             fix=f"add '{key}=[f 0 cx; 0 f cy; 0 0 1]'")
        text, no = values[key]
        nums = re.findall(_NUM, text)
        if len(nums) != 9:
            raise InputError(f"{key} must be a 3x3 matrix, {len(nums)} numbers found "
                             f"(got {text!r})", path=str(path), line=no,
                             fix="write it as [f 0 cx; 0 f cy; 0 0 1]")
        return np.array(nums, dtype=np.float64).reshape(3, 3)

    cam0, cam1 = matrix("cam0"), matrix("cam1")
    baseline = number("baseline")
    if baseline <= 0:
        raise InputError(f"baseline must be > 0 mm (got {baseline:g})", path=str(path),
                         line=values["baseline"][1], fix="give the baseline in millimetres")
    if abs(cam0[0, 0] - cam1[0, 0]) > 1e-3 * cam0[0, 0] or abs(cam0[1, 2] - cam1[1, 2]) > 0.01:
        raise InputError("cam0 and cam1 differ in f or cy: the pair is not rectified",
                         path=str(path), line=values["cam1"][1],
                         fix="rectify the images first or calibrate with a checkerboard session")
    doffs = number("doffs")
    derived = float(cam1[0, 2] - cam0[0, 2])
    if doffs is None:
        doffs = derived
    elif abs(doffs - derived) > 0.01:
        raise InputError(f"doffs {doffs:g} disagrees with cam1 cx - cam0 cx = {derived:g}",
                         path=str(path), line=values["doffs"][1],
                         fix="correct doffs or the principal points")
    known = {"cam0", "cam1", "baseline", "doffs", "width", "height", "ndisp"}
    extra = {k: v for k, (v, _) in values.items() if k not in known}
    return MiddleburyCalib(cam0, cam1, float(baseline), float(doffs), number("width", cast=int),
                           number("height", cast=int), number("ndisp", cast=int), extra)
