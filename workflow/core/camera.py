"""The rectified stereo camera model: one ideal pinhole camera for the left view and a baseline.

The conventions (disparity, depth, frames) are those of ``stereo.yaml``, written and read by
:mod:`workflow.io.rectified`. :class:`RectifyOptions` choose that camera for a calibrated rig
(:func:`workflow.core.rectify.rectification`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .options import param


@dataclass(frozen=True)
class RectifyOptions:
    """How cv2.stereoRectify places the rectified cameras (YAML ``stages.rectify``)."""

    alpha: float = param(0.0, "cv2.stereoRectify free scaling: 0 = no black borders (crops), "
                              "1 = keep all source pixels, -1 = OpenCV default", min=-1.0, max=1.0)
    zero_disparity: bool = param(True, "make the principal points of both rectified views equal")
    interpolation: str = param("linear", "how the raw images are resampled into the rectified "
                               "views: linear (bilinear), cubic or lanczos4 (8 x 8 windowed sinc; "
                               "sub-pixel matches on the turntable's box top 0.73 -> 0.68 mm RMS, "
                               "but a different registration: docs/multiview.md, \"Why the "
                               "refined matches are off on the box faces\")",
                               choices=("linear", "cubic", "lanczos4"))


@dataclass(frozen=True)
class RectifiedGeometry:
    f_px: float
    cx_px: float
    cy_px: float
    cx_right_px: float
    baseline_mm: float
    image_size: tuple[int, int]  # (width, height)
    R1: np.ndarray = field(default_factory=lambda: np.eye(3))

    @property
    def doffs_px(self) -> float:
        return self.cx_right_px - self.cx_px

    @property
    def Q(self) -> np.ndarray:
        """OpenCV-style Q with doffs folded in: W = (d + doffs) / B."""
        f, cx, cy, B = self.f_px, self.cx_px, self.cy_px, self.baseline_mm
        return np.array([[1, 0, 0, -cx],
                         [0, 1, 0, -cy],
                         [0, 0, 0, f],
                         [0, 0, 1.0 / B, self.doffs_px / B]], dtype=np.float64)

    def backproject(self, u, v, z_mm) -> np.ndarray:
        """Points (..., 3) in mm, in the left rectified camera frame, of left pixels at column
        ``u``, row ``v`` (OpenCV pixel centres) and depth ``z_mm``::

            X = (u - cx) Z / f,   Y = (v - cy) Z / f,   Z = z

        (evaluated in this order, so every caller gets the same bits). ``u``, ``v`` and
        ``z_mm`` are arrays or numbers that broadcast; ``z_mm = 1`` gives the ray directions with
        unit Z.
        """
        x = (u - self.cx_px) * z_mm / self.f_px
        y = (v - self.cy_px) * z_mm / self.f_px
        return np.stack(np.broadcast_arrays(x, y, z_mm), axis=-1)

    def depth_mm(self, disparity: np.ndarray) -> np.ndarray:
        """Z in mm for a disparity map (non-finite where the disparity is unknown)."""
        d = np.asarray(disparity, dtype=np.float64) + self.doffs_px
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.f_px * self.baseline_mm / d
        z[~np.isfinite(disparity) | (d <= 0)] = np.nan
        return z

