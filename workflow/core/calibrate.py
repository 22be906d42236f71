"""Stereo calibration from checkerboard corners: each camera, then the pair; outlier views;
recommendations (warnings) and hard limits (refusals).

Conventions (OpenCV): ``K`` is the 3x3 camera matrix in px, ``D`` the distortion
``(k1, k2, p1, p2, k3)``; ``R, T`` map a point from the left camera frame to the right one
(``X_right = R @ X_left + T``, i.e. ``cam2_from_cam1``), ``T`` in mm because the board points are
in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import RectifyOptions
from .options import param
from .rectify import Rectification, rectification


@dataclass(frozen=True)
class CalibrationOptions:
    """Options of a calibration session (``options:`` in session.yaml)."""

    # the three recommendations: short of them the calibration is used with a warning (earlier
    # versions refused it); the hard limits are REFUSE_VIEWS and REFUSE_RMS_PX below
    max_rms_px: float = param(1.0, "recommended largest stereo reprojection RMS (px); above it "
                                   "a warning", min=0.01)
    min_views: int = param(6, "recommended fewest accepted stereo views; below it a warning "
                              "(outlier views are dropped only while more remain)", min=3)
    min_coverage: float = param(0.3, "recommended smallest fraction of each image covered by at "
                                     "least one accepted board; below it a warning",
                                min=0.0, max=1.0)
    outlier_factor: float = param(3.0, "a view is an outlier when its RMS exceeds this many "
                                       "times the median view RMS", min=1.0)
    outlier_min_rms_px: float = param(0.5, "views with an RMS below this (px) are never outliers",
                                      min=0.0)
    max_edge_width_px: float = param(5.0, "views whose board edges are wider than this (px, "
                                          "cv2.estimateChessboardSharpness) are rejected as "
                                          "blurred",
                                     min=1.0)
    fix_k3: bool = param(True, "fix the 6th-order radial term k3 at 0 (few views cannot "
                               "constrain it)")
    refine_intrinsics: bool = param(True, "let cv2.stereoCalibrate refine both cameras' "
                                          "intrinsics jointly with R, T (false: keep the "
                                          "single-camera results)")
    detector: str = param("auto", "corner positions: classic (cv2.findChessboardCorners + "
                                  "cornerSubPix), sb (cv2.findChessboardCornersSB) or auto (both; "
                                  "keep the one with the lower stereo RMS)",
                          choices=("auto", "classic", "sb"))


_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
#: Names of the first entries of cv2.calibrateCameraExtended's stdDeviationsIntrinsics.
STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class MonoCalibration:
    K: np.ndarray
    D: np.ndarray
    rms: float
    per_view_rms: np.ndarray          # (N,)
    std: dict[str, float]             # standard deviations of STD_NAMES entries


@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated stereo rig (see the module docstring for conventions)."""

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray                     # (3, 1) mm
    E: np.ndarray
    F: np.ndarray
    image_size: tuple[int, int]       # (width, height)
    rms: float                        # stereo RMS over all used views (px)
    rect: Rectification
    view_names: tuple[str, ...] = ()
    per_view_errors: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2) px
    std1: dict[str, float] = field(default_factory=dict)
    std2: dict[str, float] = field(default_factory=dict)
    rms1: float = float("nan")
    rms2: float = float("nan")

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))


@dataclass(frozen=True)
class RejectedView:
    name: str
    reason: str
    rms_px: float


def calibrate_camera(object_points: list[np.ndarray], image_points: list[np.ndarray],
                     image_size: tuple[int, int], *, fix_k3: bool = True) -> MonoCalibration:
    """Calibrate one camera with cv2.calibrateCameraExtended.

    Parameters
    ----------
    object_points : per view (N, 3) float32 board points (mm).
    image_points : per view (N, 2) float32 corners (px).
    image_size : (width, height).
    """
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, D, _, _, std_int, _, per_view = cv2.calibrateCameraExtended(
        object_points, image_points, image_size, None, None, flags=flags, criteria=_CRITERIA)
    std = {n: float(s) for n, s in zip(STD_NAMES, std_int.ravel())}
    return MonoCalibration(K, D.reshape(1, -1)[:, :5], float(rms), per_view.ravel(), std)


def _stereo(object_points, left, right, image_size, m1: MonoCalibration, m2: MonoCalibration,
            refine: bool, fix_k3: bool):
    flags = cv2.CALIB_USE_INTRINSIC_GUESS if refine else cv2.CALIB_FIX_INTRINSIC
    if refine and fix_k3:
        flags |= cv2.CALIB_FIX_K3
    return cv2.stereoCalibrateExtended(object_points, left, right, m1.K.copy(), m1.D.copy(),
                                       m2.K.copy(), m2.D.copy(), image_size, None, None,
                                       flags=flags, criteria=_CRITERIA)


def calibrate_stereo(names: list[str], left: list[np.ndarray], right: list[np.ndarray],
                     board: np.ndarray, image_size: tuple[int, int],
                     options: CalibrationOptions = CalibrationOptions(), *,
                     alpha: float = RectifyOptions.alpha,
                     ) -> tuple[StereoCalibration, list[RejectedView]]:
    """Calibrate both cameras, then the pair, dropping outlier views one at a time.

    Parameters
    ----------
    names : a name per view (for reports).
    left, right : per view (N, 2) float32 corners in canonical order.
    board : (N, 3) float32 board points (mm), from :func:`~workflow.core.checkerboard.board_points`.
    image_size : (width, height).
    options : outlier and model options (the recommendations are checked by
        :func:`quality_warnings`, the hard limits by :func:`unusable`).
    alpha : free-scaling parameter of the rectification stored with the result.

    Returns
    -------
    (StereoCalibration, rejected views with reasons)

    Notes
    -----
    After each stereo solve the per-view RMS (both images together) is compared with the median;
    the worst view is removed when it exceeds ``outlier_factor`` times the median and
    ``outlier_min_rms_px``, and everything is solved again, while more than ``min_views`` remain.
    """
    names = list(names)
    left, right = list(left), list(right)
    rejected: list[RejectedView] = []
    while True:
        obj = [board] * len(names)
        m1 = calibrate_camera(obj, left, image_size, fix_k3=options.fix_k3)
        m2 = calibrate_camera(obj, right, image_size, fix_k3=options.fix_k3)
        rms, K1, D1, K2, D2, R, T, E, F, _, _, per_view = _stereo(
            obj, left, right, image_size, m1, m2, options.refine_intrinsics, options.fix_k3)
        view_rms = np.sqrt((per_view ** 2).mean(axis=1))
        worst = int(np.argmax(view_rms))
        limit = max(options.outlier_factor * float(np.median(view_rms)), options.outlier_min_rms_px)
        if view_rms[worst] <= limit or len(names) <= options.min_views:
            break
        rejected.append(RejectedView(names[worst], f"outlier: view RMS {view_rms[worst]:.2f} px > "
                                                   f"{limit:.2f} px", float(view_rms[worst])))
        del names[worst], left[worst], right[worst]
    rect = rectification(K1, D1, K2, D2, R, T, image_size, alpha=alpha)
    calib = StereoCalibration(K1, D1.reshape(1, -1), K2, D2.reshape(1, -1), R, T.reshape(3, 1),
                              E, F, tuple(image_size), float(rms), rect, tuple(names),
                              per_view.astype(np.float64), m1.std, m2.std, m1.rms, m2.rms)
    return calib, rejected


def coverage(corners: list[np.ndarray], image_size: tuple[int, int], cell_px: int = 4) -> float:
    """Fraction of the image covered by the convex hull of at least one board view.

    Computed on a raster of ``cell_px``-pixel cells.
    """
    w, h = image_size
    mask = np.zeros((-(-h // cell_px), -(-w // cell_px)), np.uint8)
    for c in corners:
        hull = cv2.convexHull(np.rint(c / cell_px).astype(np.int32).reshape(-1, 1, 2))
        cv2.fillConvexPoly(mask, hull, 1)
    return float(mask.mean())


#: Fewest accepted stereo views a calibration is made from at all: Zhang's method needs three
#: views of a plane for the camera matrix (each view's homography gives two constraints on it).
REFUSE_VIEWS = 3
#: Largest stereo RMS (px) a calibration is used with. Correct corners on a flat board fit to
#: 0.1-0.3 px; an RMS of several px means the model does not describe the rig (a moving or bent
#: board, wrongly ordered corners), and rows of the rectified pair can then be off by as much,
#: more than the half side of the matchers' smallest window (the 5 px census: 2 px).
REFUSE_RMS_PX = 3.0


def quality_warnings(calib: StereoCalibration, coverage_lr: tuple[float, float],
                     options: CalibrationOptions) -> list[tuple[str, str, str]]:
    """Recommendations the calibration misses, as ``(options key, problem, fix)``; empty when
    it meets them all. The calibration is still used (:func:`unusable` says when not)."""
    problems = []
    n = len(calib.view_names)
    if n < options.min_views:
        problems.append(("min_views", f"only {n} stereo views used (recommended >= "
                                      f"{options.min_views})",
                         "add views where the whole board is sharp in both images"))
    if calib.rms > options.max_rms_px:
        problems.append(("max_rms_px", f"stereo RMS {calib.rms:.2f} px (recommended <= "
                                       f"{options.max_rms_px:g} px)",
                         "remove blurred or moving-board views, check the board is flat and "
                         "board.inner_corners is right"))
    for side, cov in zip(("left", "right"), coverage_lr):
        if cov < options.min_coverage:
            shown = math.floor(1000 * cov) / 10     # rounded down: 29.96 % is not "30.0 %"
            problems.append(("min_coverage", f"boards cover {shown:.1f} % of the {side} image "
                                             f"(recommended >= {100 * options.min_coverage:g} %)",
                             "add views with the board near the image corners and edges"))
    return problems


def view_fix(reason: str) -> str:
    """What to do about a view left out for ``reason`` (a detection verdict or an outlier)."""
    for cue, fix in (("outlier", "check that the board was still and flat in this view, or "
                                 "delete the pair"),
                     ("blur", "retake the view with the board still and in focus"),
                     ("partial", "keep the whole board inside both images"),
                     ("not found", "keep the whole board visible and evenly lit in both images, "
                                   "or delete the pair")):
        if cue in reason:
            return fix
    return "retake or delete the pair"


def unusable(calib: StereoCalibration) -> list[tuple[str, str, str]]:
    """Why the calibration cannot be used, as ``(options key or "", problem, fix)``; empty when
    it can (the limits :data:`REFUSE_VIEWS`, :data:`REFUSE_RMS_PX`, finite numbers)."""
    problems = []
    n = len(calib.view_names)
    if n < REFUSE_VIEWS:
        problems.append(("min_views", f"only {n} stereo views used; a calibration needs at least "
                                      f"{REFUSE_VIEWS}",
                         "add views where the whole board is sharp in both images"))
    numbers = [calib.K1, calib.D1, calib.K2, calib.D2, calib.R, calib.T, calib.rect.P1,
               calib.rect.P2]
    if not all(np.all(np.isfinite(a)) for a in numbers) or not calib.baseline_mm > 0:
        problems.append(("", f"the solution is degenerate (baseline {calib.baseline_mm:g} mm, "
                             f"non-finite or zero values)",
                         "take views at several distances and tilts, with the board filling "
                         "more of the images"))
    elif calib.rms > REFUSE_RMS_PX:
        problems.append(("max_rms_px", f"stereo RMS {calib.rms:.2f} px; above {REFUSE_RMS_PX:g} "
                                       f"px a calibration is not used",
                         "remove blurred or moving-board views, check the board is flat and "
                         "board.inner_corners is right"))
    return problems
