"""Checkerboard corner detection with a per-image verdict and a canonical corner order.

A board is described by its *inner* corners, ``(columns, rows)``, e.g. ``(9, 6)`` for a board of
10 x 7 squares. Corners come back as ``(N, 2) float32`` image coordinates (x = column), in row-major
board order: corner ``k`` is board point ``(k % columns, k // columns)``, matching
:func:`board_points`. :func:`detect_board` and :func:`board_spacing` measure a detected board's
square size (the measure stage's ``checkerboard`` objects).

Canonical order (the 180-degree ambiguity)
------------------------------------------
OpenCV's detectors may return the grid starting at either end, so the same physical corner can be
number 0 in the left view and number N-1 in the right view, which silently ruins a stereo
calibration. :func:`canonical_order` fixes the order from the board itself:

1. *Handedness*: the grid is reordered so that the board x axis (along a row) crossed with the board
   y axis (down the columns) points away from the camera, as for a board seen from the front.
   This removes mirrored orderings.
2. *Colour*: when ``columns + rows`` is odd the board is not symmetric under a 180-degree turn (the
   square inside the first 2x2 corners and the one inside the last 2x2 differ in colour), so the
   order is chosen such that the first inner square is dark. This holds in every view, whatever the
   board's rotation.
3. *Symmetric boards* (``columns + rows`` even) carry no such cue; the first corner is then the one
   nearer the image's top-left corner. Views of a stereo rig see the board at nearly the same angle,
   so the rule agrees between them unless the board is held near 45 degrees; prefer an asymmetric
   board.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .options import param


@dataclass(frozen=True)
class BoardParams:
    """The checkerboard of a session (``board:`` in session.yaml)."""

    inner_corners: tuple[int, ...] = param(None, "columns x rows of inner corners (a board of "
                                                 "10 x 7 squares has 9 x 6)", min=2, length=2)
    square_mm: float = param(None, "side of one square in millimetres", min=0.0)

    def check(self):
        if self.square_mm is None or self.inner_corners is None:
            key = "square_mm" if self.square_mm is None else "inner_corners"
            return key, "missing", "give board: {inner_corners: [COLUMNS, ROWS], square_mm: MM}"
        if self.square_mm < 1.0:
            v = self.square_mm
            return ("square_mm", f"{v:g} mm is implausibly small (got {v!r})",
                    f"square_mm is in millimetres: {v:g} m = {v * 1000:g} mm, "
                    f"{v:g} cm = {v * 10:g} mm")
        if self.square_mm > 1000.0:
            return ("square_mm",
                    f"{self.square_mm:g} mm is implausibly large (got {self.square_mm!r})",
                    "square_mm is in millimetres (a 25 mm square: square_mm: 25)")
        return None


#: Edge width (px, 10 %-90 % rise, cv2.estimateChessboardSharpness) above which a view is rejected
#: as blurred. Sharp 640x480 images measure 2-3.5 px; at 5 px corner noise doubles.
MAX_EDGE_WIDTH_PX = 5.0


@dataclass(frozen=True)
class Detection:
    """Outcome of corner detection in one image.

    Attributes
    ----------
    corners : (N, 2) float32 in canonical order, or None when rejected.
    reason : None when accepted, else one short phrase ("board not found", "partial board: ...",
        "blur: ...").
    sharpness_px : mean edge width at the corners (smaller is sharper), when corners were found.
    """

    corners: np.ndarray | None
    reason: str | None = None
    sharpness_px: float | None = None

    @property
    def accepted(self) -> bool:
        return self.reason is None


def board_points(inner_corners: tuple[int, int], square_mm: float) -> np.ndarray:
    """Board corner coordinates in the board frame (mm, z = 0), row-major.

    Returns
    -------
    (columns * rows, 3) float32
    """
    cols, rows = inner_corners
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    pts = np.stack([jj.ravel(), ii.ravel(), np.zeros(cols * rows)], axis=1) * float(square_mm)
    pts[:, 2] = 0.0
    return pts.astype(np.float32)


def _square_darkness_sign(gray: np.ndarray, grid: np.ndarray) -> float:
    """Positive when the inner squares with even (i + j) are darker than the odd ones."""
    # (rows - 1, cols - 1, 2) centres of the inner squares
    centres = 0.25 * (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:])
    h, w = gray.shape
    xs = np.clip(np.rint(centres[..., 0]).astype(int), 0, w - 1)
    ys = np.clip(np.rint(centres[..., 1]).astype(int), 0, h - 1)
    vals = gray[ys, xs].astype(np.float64)
    ii, jj = np.indices(vals.shape)
    even = (ii + jj) % 2 == 0
    return float(vals[~even].mean() - vals[even].mean())


def canonical_order(corners: np.ndarray, gray: np.ndarray,
                    inner_corners: tuple[int, int]) -> np.ndarray:
    """Reorder detected corners into the canonical board order (see the module docstring).

    Parameters
    ----------
    corners : (N, 2) or (N, 1, 2) float32, row-major for ``inner_corners`` as OpenCV returns them.
    gray : (H, W) uint8 image the corners were found in.
    inner_corners : (columns, rows).

    Returns
    -------
    (N, 2) float32
    """
    cols, rows = inner_corners
    grid = np.asarray(corners, dtype=np.float32).reshape(rows, cols, 2)
    dx = grid[0, -1] - grid[0, 0]
    dy = grid[-1, 0] - grid[0, 0]
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:  # mirrored: board z axis would point at the camera
        grid = grid[::-1]
    if (cols + rows) % 2 == 1:
        if _square_darkness_sign(gray, grid) < 0:
            grid = grid[::-1, ::-1]
    elif grid[-1, -1].sum() < grid[0, 0].sum():
        grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid.reshape(-1, 2))


def _refine(gray: np.ndarray, corners: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """cv2.cornerSubPix with a half-window of 0.3 x the smallest corner spacing, in [3, 10] px.

    A fixed window is too large for distant boards (it reaches the next corner) and too small for
    near ones; on the OpenCV sample set this rule gives a stereo RMS of 0.20 px against 0.22 px for
    the best fixed window (5) and 0.30 px for the common 11.
    """
    grid = corners.reshape(size[1], size[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=2).min(),
                  np.linalg.norm(np.diff(grid, axis=0), axis=2).min())
    half = int(np.clip(round(0.3 * spacing), 3, 10))
    return cv2.cornerSubPix(gray, corners, (half, half), (-1, -1),
                            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-3))


def _find(gray: np.ndarray, size: tuple[int, int], fast: bool = False) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, c = cv2.findChessboardCorners(gray, size, flags | (cv2.CALIB_CB_FAST_CHECK if fast else 0))
    if ok:
        return c if fast else _refine(gray, c, size)
    if fast:
        return None
    ok, c = cv2.findChessboardCornersSB(gray, size, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
                                        | cv2.CALIB_CB_NORMALIZE_IMAGE)
    return c if ok else None


def detect_corners(gray: np.ndarray, inner_corners: tuple[int, int], *,
                   max_edge_width_px: float = MAX_EDGE_WIDTH_PX) -> Detection:
    """Find the board's inner corners in one grey image and judge the view.

    Parameters
    ----------
    gray : (H, W) uint8.
    inner_corners : (columns, rows) of inner corners.
    max_edge_width_px : views whose mean corner edge width exceeds this are rejected as blurred.

    Returns
    -------
    Detection
        Accepted with corners in canonical order, or rejected with a reason: "board not found",
        "partial board: ..." (a smaller part of the grid is visible) or "blur: ...".

    Notes
    -----
    The classic cv2.findChessboardCorners with cv2.cornerSubPix first (fast, and on the OpenCV
    sample set more accurate than the sector-based detector: stereo RMS 0.20 against 0.27 px),
    then cv2.findChessboardCornersSB (slow, but finds boards in blur and noise) where it fails.
    """
    cols, rows = inner_corners
    found = _find(gray, (cols, rows))
    if found is None:
        for part in ((cols - 1, rows), (cols, rows - 1)):
            if min(part) >= 3 and _find(gray, part, fast=True) is not None:
                return Detection(None, f"partial board: only {part[0]}x{part[1]} of the "
                                       f"{cols}x{rows} corners visible")
        return Detection(None, "board not found")
    corners = canonical_order(found, gray, inner_corners)
    sharp = float(cv2.estimateChessboardSharpness(gray, (cols, rows),
                                                  corners.reshape(-1, 1, 2))[0][0])
    if sharp > max_edge_width_px:
        return Detection(None, f"blur: edge width {sharp:.1f} px > {max_edge_width_px:g} px",
                         sharpness_px=sharp)
    return Detection(corners, None, sharpness_px=sharp)


def sector_corners(gray: np.ndarray, inner_corners: tuple[int, int],
                   near: np.ndarray) -> np.ndarray | None:
    """Corners from cv2.findChessboardCornersSB (CALIB_CB_ACCURACY), in canonical order.

    Parameters
    ----------
    near : (N, 2) corners of the same image from :func:`detect_corners`; the result must agree
        with them within 2 px (else None), which also guards the corner order.

    Returns
    -------
    (N, 2) float32 or None when the detector fails or disagrees.
    """
    ok, c = cv2.findChessboardCornersSB(gray, tuple(inner_corners),
                                        cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    c = canonical_order(c, gray, inner_corners)
    return c if np.abs(c - near).max() < 2.0 else None


# ------------------------------------------------------------------- measuring a board (measure)

@dataclass(frozen=True)
class BoardSpacing:
    mean_mm: float
    std_mm: float
    count: int          # neighbouring-corner pairs
    distances: np.ndarray


def board_spacing(corners_3d: np.ndarray) -> BoardSpacing:
    """Distances between neighbouring corners of a ``(rows, cols, 3)`` grid of 3D corners."""
    g = np.asarray(corners_3d, dtype=np.float64)
    d = np.concatenate([np.linalg.norm(np.diff(g, axis=0), axis=2).ravel(),
                        np.linalg.norm(np.diff(g, axis=1), axis=2).ravel()])
    d = d[np.isfinite(d)]
    return BoardSpacing(float(d.mean()), float(d.std(ddof=1)) if d.size > 1 else 0.0, d.size, d)


def detect_board(grey: np.ndarray, inner_corners: tuple[int, int]
                 ) -> tuple[np.ndarray | None, str | None]:
    """Inner corners ``(rows, cols, 2)`` (pixels) of a chessboard, or ``(None, reason)``.

    ``inner_corners`` is ``(cols, rows)``; detection, sub-pixel refinement and the canonical
    corner order are those of calibration (:func:`detect_corners`).
    """
    cols, rows = inner_corners
    det = detect_corners(grey, (cols, rows))
    if det.corners is None:
        return None, det.reason
    return np.asarray(det.corners, np.float64).reshape(rows, cols, 2), None


def pair_board_corners(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Right-image corners reordered to match the left ones (detectors may start at either end).

    In a rectified pair matching corners share a row, so the order with the smaller mean row
    difference wins.
    """
    flipped = right[::-1, ::-1]
    dy = lambda r: np.abs(left[..., 1] - r[..., 1]).mean()  # noqa: E731
    return right if dy(right) <= dy(flipped) else flipped

