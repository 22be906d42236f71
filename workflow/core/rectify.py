"""Stereo rectification: transforms, remapping, triangulation of corners, and a row-alignment check.

After rectification both views share the camera ``P1 = [f 0 cx 0; 0 f cy 0; 0 0 1 0]``,
``P2 = [f 0 cx2 f*Tx; ...]`` with ``Tx = -baseline``: a scene point appears on the same row in both
images and its disparity is ``x_left - x_right``. With ``zero_disparity`` (cv2.CALIB_ZERO_DISPARITY)
``cx2 == cx``; otherwise OpenCV may shift ``cx2`` to use more of the image, and ``doffs = cx2 - cx``
enters the depth (``Z = f * B / (d + doffs)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import RectifiedGeometry, RectifyOptions
from .fit.robust import MAD_TO_SIGMA


@dataclass(frozen=True)
class Rectification:
    """Output of cv2.stereoRectify for one rig (left camera ``1``, right ``2``)."""

    R1: np.ndarray  # rect1_from_cam1
    R2: np.ndarray  # rect2_from_cam2
    P1: np.ndarray  # (3, 4)
    P2: np.ndarray  # (3, 4)
    Q: np.ndarray   # (4, 4)
    alpha: float
    image_size: tuple[int, int]

    def geometry(self) -> RectifiedGeometry:
        """The ``stereo.yaml`` contract view of this rectification (mm, px)."""
        f = float(self.P1[0, 0])
        return RectifiedGeometry(f_px=f, cx_px=float(self.P1[0, 2]), cy_px=float(self.P1[1, 2]),
                                 cx_right_px=float(self.P2[0, 2]),
                                 baseline_mm=float(-self.P2[0, 3] / self.P2[0, 0]),
                                 image_size=tuple(int(v) for v in self.image_size), R1=self.R1)


def rectification(K1, D1, K2, D2, R, T, image_size: tuple[int, int], *,
                  alpha: float = RectifyOptions.alpha,
                  zero_disparity: bool = RectifyOptions.zero_disparity) -> Rectification:
    """cv2.stereoRectify for a calibrated rig.

    Parameters
    ----------
    alpha : 0 keeps only valid pixels (no black borders, some of the view is cropped), 1 keeps every
        source pixel (black borders), values between interpolate; -1 is OpenCV's default scaling.
    zero_disparity : make both principal points equal (points at infinity have disparity 0).
    """
    flags = cv2.CALIB_ZERO_DISPARITY if zero_disparity else 0
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, tuple(image_size), R, T,
                                                flags=flags, alpha=alpha)
    if P2[0, 3] > 0:  # right camera to the left of the left one: disparities would be negative
        raise ValueError("the right camera is left of the left camera (T_x > 0); swap left and "
                         "right images")
    return Rectification(R1, R2, P1, P2, Q, float(alpha), tuple(int(v) for v in image_size))


def rectify_maps(K, D, R_rect, P, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-point remap tables for one camera (cv2.initUndistortRectifyMap, CV_16SC2)."""
    return cv2.initUndistortRectifyMap(K, D, R_rect, P, tuple(image_size), cv2.CV_16SC2)


#: OpenCV's flag of each ``RectifyOptions.interpolation`` choice
INTERPOLATION = {"lanczos4": cv2.INTER_LANCZOS4, "cubic": cv2.INTER_CUBIC,
                 "linear": cv2.INTER_LINEAR}


def remap_view(image: np.ndarray, maps, interpolation: str = "linear") -> np.ndarray:
    """One raw view resampled through its :func:`rectify_maps` tables (``interpolation``: a key
    of :data:`INTERPOLATION`; black outside the source image, as before)."""
    return cv2.remap(image, *maps, INTERPOLATION[interpolation])


def rectify_pair(left: np.ndarray, right: np.ndarray, K1, D1, K2, D2,
                 rect: Rectification, interpolation: str = "linear",
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Remap a raw image pair into the rectified views (:func:`remap_view`)."""
    size = rect.image_size
    if left.shape[1::-1] != tuple(size) or right.shape[1::-1] != tuple(size):
        raise ValueError(f"image size {left.shape[1]}x{left.shape[0]} / {right.shape[1]}x"
                         f"{right.shape[0]} differs from the calibration's {size[0]}x{size[1]}")
    m1 = rectify_maps(K1, D1, rect.R1, rect.P1, size)
    m2 = rectify_maps(K2, D2, rect.R2, rect.P2, size)
    return remap_view(left, m1, interpolation), remap_view(right, m2, interpolation)


def rectified_points(points_left: np.ndarray, points_right: np.ndarray, K1, D1, K2, D2,
                     rect: Rectification) -> tuple[np.ndarray, np.ndarray]:
    """Raw (distorted) pixel positions mapped into the rectified left and right images.

    Returns
    -------
    (N, 2), (N, 2) float64; matching points should share their y (row).
    """
    ul = cv2.undistortPoints(points_left.reshape(-1, 1, 2).astype(np.float64), K1, D1,
                             R=rect.R1, P=rect.P1)
    ur = cv2.undistortPoints(points_right.reshape(-1, 1, 2).astype(np.float64), K2, D2,
                             R=rect.R2, P=rect.P2)
    return ul.reshape(-1, 2), ur.reshape(-1, 2)


def triangulate_corners(points_left: np.ndarray, points_right: np.ndarray, K1, D1, K2, D2,
                        rect: Rectification) -> np.ndarray:
    """Triangulate matching raw-image points into the left rectified camera frame.

    Parameters
    ----------
    points_left, points_right : (N, 2) raw (distorted) pixel coordinates.

    Returns
    -------
    (N, 3) float64 points in mm.
    """
    ul, ur = rectified_points(points_left, points_right, K1, D1, K2, D2, rect)
    X = cv2.triangulatePoints(rect.P1, rect.P2, ul.T, ur.T)
    return (X[:3] / X[3]).T


@dataclass(frozen=True)
class RowAlignment:
    """Vertical offsets |dy| of feature matches between two rectified images (px)."""

    n_matches: int
    mean_abs_dy_px: float
    median_abs_dy_px: float
    max_abs_dy_px: float

    def as_dict(self) -> dict:
        return {"n_matches": self.n_matches, "mean_abs_dy_px": self.mean_abs_dy_px,
                "median_abs_dy_px": self.median_abs_dy_px, "max_abs_dy_px": self.max_abs_dy_px}


def _refined_dy(gl: np.ndarray, gr: np.ndarray, pl: np.ndarray, pr: np.ndarray, half: int = 7,
                search: int = 2, min_ncc: float = 0.9) -> np.ndarray:
    """Vertical offsets of matches refined by normalised cross-correlation (NaN where unusable).

    A (2 half + 1)^2 patch around each left point is located in a +-``search`` px window around the
    right point; the row of the correlation peak is refined by a parabola through its neighbours.
    Loops over matches (a few hundred), not pixels.
    """
    glf, grf = gl.astype(np.float32), gr.astype(np.float32)
    side, win = 2 * half + 1, 2 * (half + search) + 1
    dy = np.full(len(pl), np.nan)
    for k, ((xl, yl), (xr, yr)) in enumerate(zip(pl, pr)):
        tpl = cv2.getRectSubPix(glf, (side, side), (float(xl), float(yl)))
        if tpl.std() < 4.0:  # untextured: no reliable peak
            continue
        res = cv2.matchTemplate(cv2.getRectSubPix(grf, (win, win), (float(xr), float(yr))), tpl,
                                cv2.TM_CCOEFF_NORMED)
        iy, ix = np.unravel_index(int(res.argmax()), res.shape)
        if res[iy, ix] < min_ncc or not (0 < iy < res.shape[0] - 1 and 0 < ix < res.shape[1] - 1):
            continue
        a, b, c = res[iy - 1, ix], res[iy, ix], res[iy + 1, ix]
        dy[k] = yl - (yr + iy - search + 0.5 * (a - c) / (a - 2 * b + c))
    return dy


def row_alignment(left: np.ndarray, right: np.ndarray, *, ratio: float = 0.7,
                  outlier_mads: float = 5.0, min_outlier_px: float = 0.5,
                  max_features: int = 4000) -> RowAlignment:
    """Measure how well rows line up: |dy| of feature matches between rectified images.

    Parameters
    ----------
    left, right : rectified images (grey or BGR uint8).
    ratio : Lowe's ratio test threshold for SIFT matches, which must also be mutual nearest
        neighbours.
    outlier_mads, min_outlier_px : false matches are dropped when their dy lies further than
        ``max(outlier_mads * MAD_TO_SIGMA * MAD, min_outlier_px)`` from the median dy (the
        robust sigma of :data:`workflow.core.fit.robust.MAD_TO_SIGMA`). The filter is centred on
        the median, not on 0, so a misaligned pair still shows its full |dy|.
    max_features : SIFT keypoints per image.

    Returns
    -------
    RowAlignment (NaN statistics when fewer than 8 matches survive).

    Notes
    -----
    SIFT keypoints alone localise to about 0.07 px (median), so the mean |dy| of a perfect
    rectification would read 0.1 px; each match's dy is therefore refined by normalised
    cross-correlation of 15 x 15 patches (:func:`_refined_dy`): on the demo scene the true rig
    then reads 0.078 px.
    """
    gl = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY) if left.ndim == 3 else left
    gr = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY) if right.ndim == 3 else right
    sift = cv2.SIFT_create(nfeatures=max_features)
    kl, dl = sift.detectAndCompute(gl, None)
    kr, dr = sift.detectAndCompute(gr, None)
    nan = RowAlignment(0, float("nan"), float("nan"), float("nan"))
    if dl is None or dr is None or len(kl) < 8 or len(kr) < 8:
        return nan
    bf = cv2.BFMatcher(cv2.NORM_L2)
    back = {m[0].queryIdx: m[0].trainIdx for m in bf.knnMatch(dr, dl, k=1) if m}
    good = [m[0] for m in bf.knnMatch(dl, dr, k=2) if len(m) == 2
            and m[0].distance < ratio * m[1].distance and back.get(m[0].trainIdx) == m[0].queryIdx]
    pl = np.float64([kl[m.queryIdx].pt for m in good]).reshape(-1, 2)
    pr = np.float64([kr[m.trainIdx].pt for m in good]).reshape(-1, 2)
    dy = _refined_dy(gl, gr, pl, pr)
    dy = dy[np.isfinite(dy)]
    if len(dy) < 8:
        return nan
    med = np.median(dy)
    spread = max(outlier_mads * MAD_TO_SIGMA * np.median(np.abs(dy - med)), min_outlier_px)
    dy = np.abs(dy[np.abs(dy - med) <= spread])
    return RowAlignment(len(dy), float(dy.mean()), float(np.median(dy)), float(dy.max()))
