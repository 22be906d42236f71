"""Middlebury stereo scenes: discovery and loading for the layouts in ``../shared/data``.

Four layouts are recognised by their file names (each scene is one folder):

=============  ==============================================  =========  =====================
layout         files (left, right, left GT [, right GT])         GT scale   non-occluded mask
=============  ==============================================  =========  =====================
2001 tsukuba   imL.png imR.png truedisp.pgm (+ nonocc.png)       16         ``nonocc.png`` == 255
2001           im2.ppm im6.ppm disp2.pgm disp6.pgm               8          left-right GT check
2003           imL.png imR.png disp2.png disp6.png               4          left-right GT check
2005/2006      view1.png view5.png disp1.png disp5.png           3          left-right GT check
2014 quarter   im0.png im1.png disp0GT.pfm mask0nocc.png         1 (PFM)    ``mask0nocc`` == 255
=============  ==============================================  =========  =====================

In the 8-bit layouts grey level 0 means "no ground truth"; the disparity is ``value / scale``.
Where no official mask exists, a left pixel is non-occluded when the right-view GT at
``x - d`` agrees with its own GT within :data:`LR_GT_TOLERANCE_PX` (a left-right check of the two
ground truths).

The disparity search range of a scene follows from the encoding, not from the GT content: for the
8-bit layouts ``[0, ceil(255 / scale))``; for 2014 ``[0, ndisp)`` from ``calib.txt``. Both are
rounded up to a multiple of 16 (OpenCV's block matchers need it; every method gets the same range).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from .images import read_image, read_pfm
from .middlebury_calib import MiddleburyCalib, read_middlebury_calib

#: Tolerance of the left-right check between left and right GT that derives occlusion masks (px).
LR_GT_TOLERANCE_PX = 1.0

#: Grey-level standard deviation in a 7x7 window below which a pixel counts as untextured.
UNTEXTURED_STD = 2.0


@dataclass(frozen=True)
class SceneFiles:
    """Where one scene's files are and how to read them."""

    name: str          # "<parent folder>/<scene folder>"
    layout: str        # "2001-tsukuba" | "2001" | "2003" | "2005" | "2014"
    folder: Path
    left: Path
    right: Path
    gt_left: Path
    gt_right: Path | None
    scale: float
    mask_nonocc: Path | None
    calib: Path | None


@dataclass(frozen=True)
class Scene:
    """A loaded scene. ``gt`` is float32 px with ``inf`` where unknown."""

    files: SceneFiles
    left: np.ndarray            # uint8 BGR
    right: np.ndarray           # uint8 BGR
    gt: np.ndarray              # (H, W) float32 left-view disparity, inf = unknown
    nonocc: np.ndarray          # (H, W) bool: non-occluded pixels with GT
    min_disp: int
    max_disp: int               # exclusive upper bound of the search, multiple of 16
    calib: MiddleburyCalib | None = None   # calib.txt (2014 only)

    @property
    def name(self) -> str:
        return self.files.name

    @property
    def has_gt(self) -> np.ndarray:
        return np.isfinite(self.gt)


# layout name, left, right, left GT, right GT, scale, mask
_LAYOUTS = (
    ("2014", "im0.png", "im1.png", "disp0GT.pfm", None, 1.0, "mask0nocc.png"),
    ("2001-tsukuba", "imL.png", "imR.png", "truedisp.pgm", None, 16.0, "nonocc.png"),
    ("2001", "im2.ppm", "im6.ppm", "disp2.pgm", "disp6.pgm", 8.0, None),
    ("2003", "imL.png", "imR.png", "disp2.png", "disp6.png", 4.0, None),
    ("2005", "view1.png", "view5.png", "disp1.png", "disp5.png", 3.0, None),
)


def _scene_files(folder: Path) -> SceneFiles | None:
    for layout, left, right, gtl, gtr, scale, mask in _LAYOUTS:
        needed = [left, right, gtl] + ([gtr] if gtr else []) + ([mask] if mask else [])
        if all((folder / n).is_file() for n in needed):
            name = f"{folder.parent.name}/{folder.name}"
            calib = folder / "calib.txt"
            return SceneFiles(name=name, layout=layout, folder=folder, left=folder / left,
                              right=folder / right, gt_left=folder / gtl,
                              gt_right=folder / gtr if gtr else None, scale=scale,
                              mask_nonocc=folder / mask if mask else None,
                              calib=calib if calib.is_file() else None)
    return None


def find_scenes(root: str | os.PathLike) -> list[SceneFiles]:
    """All Middlebury scenes under ``root`` (itself a scene folder or any folder above scenes).

    Raises
    ------
    InputError
        ``root`` is not a folder, or no scene is found under it.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError("not a folder", path=str(root),
                         fix="give a folder holding Middlebury scenes, e.g. ../shared/data")
    folders = [root] + sorted(p for p in root.rglob("*") if p.is_dir())
    scenes = [s for s in (_scene_files(f) for f in folders) if s]
    if not scenes:
        raise InputError("no Middlebury scene found", path=str(root),
                         fix="a scene folder holds e.g. im0.png, im1.png, disp0GT.pfm, "
                             "mask0nocc.png (2014) or view1.png, view5.png, disp1.png, disp5.png "
                             "(2005/2006)")
    return scenes


def _read_gt(path: Path, scale: float) -> np.ndarray:
    if path.suffix.lower() == ".pfm":
        gt = read_pfm(path)
        gt[~np.isfinite(gt)] = np.inf
        return gt
    raw = read_image(path, grey=True).astype(np.float32)
    gt = raw / np.float32(scale)
    gt[raw == 0] = np.inf
    return gt


def occlusion_free_mask(gt_left: np.ndarray, gt_right: np.ndarray,
                        tol_px: float = LR_GT_TOLERANCE_PX) -> np.ndarray:
    """Left pixels whose GT agrees with the right-view GT at ``x - d`` (a left-right GT check).

    Parameters
    ----------
    gt_left, gt_right : (H, W) float32 disparity of the left and right views, ``inf`` = unknown.
    tol_px : largest accepted ``|d_left(x) - d_right(x - d_left(x))|``.

    Returns
    -------
    (H, W) bool, True where the left pixel is visible in the right view (and has GT).
    """
    h, w = gt_left.shape
    ok = np.isfinite(gt_left)
    xs = np.arange(w, dtype=np.float32)[None, :] - np.where(ok, gt_left, 0)
    xr = np.rint(xs).astype(np.int64)
    inside = ok & (xr >= 0) & (xr < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    d_r = np.full((h, w), np.inf, np.float32)
    d_r[inside] = gt_right[rows[inside], xr[inside]]
    agree = np.zeros((h, w), bool)
    both = inside & np.isfinite(d_r)
    agree[both] = np.abs(d_r[both] - gt_left[both]) <= tol_px
    return agree


def untextured_mask(image: np.ndarray, window_px: int = 7,
                    std_max: float = UNTEXTURED_STD) -> np.ndarray:
    """Pixels whose grey-level standard deviation over a ``window_px`` square is < ``std_max``."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    g = grey.astype(np.float32)
    k = (window_px, window_px)
    mean = cv2.boxFilter(g, -1, k, borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.boxFilter(g * g, -1, k, borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0)) < std_max


def _round16(n: float) -> int:
    return int(16 * math.ceil(n / 16))


def load_scene(files: SceneFiles) -> Scene:
    """Read images, GT, the non-occluded mask and the search range of one scene."""
    left = read_image(files.left)
    right = read_image(files.right)
    gt = _read_gt(files.gt_left, files.scale)
    if gt.shape != left.shape[:2] or right.shape != left.shape:
        raise InputError(f"image and GT sizes differ ({left.shape[1]}x{left.shape[0]}, "
                         f"{right.shape[1]}x{right.shape[0]}, GT {gt.shape[1]}x{gt.shape[0]})",
                         path=str(files.folder), fix="check that the scene's files belong together")
    calib = read_middlebury_calib(files.calib) if files.calib else None
    other = (read_image(files.mask_nonocc, grey=True) if files.mask_nonocc is not None else
             _read_gt(files.gt_right, files.scale))
    if other.shape != gt.shape:
        raise InputError(f"size {other.shape[1]}x{other.shape[0]} differs from the images' "
                         f"{gt.shape[1]}x{gt.shape[0]}", path=str(files.mask_nonocc or
                                                               files.gt_right),
                         fix="check that the scene's files belong together")
    if files.mask_nonocc is not None:
        nonocc = (other == 255) & np.isfinite(gt)
    else:
        nonocc = occlusion_free_mask(gt, other)
    if calib is not None and calib.ndisp:
        max_disp = _round16(calib.ndisp)
    else:
        max_disp = _round16(255.0 / files.scale)
    return Scene(files=files, left=left, right=right, gt=gt, nonocc=nonocc, min_disp=0,
                 max_disp=max_disp, calib=calib)
