"""Calibration figures as BGR images: the per-view reprojection error chart and the board coverage
of each camera (``reprojection_errors.png``, ``coverage.png`` of the ``calibrate`` stage).

Drawn pixel by pixel with OpenCV (imported inside the functions); the stage writes them.
"""

from __future__ import annotations

import numpy as np


def _text(img, s, org, scale=0.45, colour=(40, 40, 40)):
    import cv2

    cv2.putText(img, s, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def reprojection_chart(names: list[str], per_view: np.ndarray, rms: float,
                       rejected: list[tuple[str, float]] = (), height: int = 360) -> np.ndarray:
    """Bar chart of the per-view RMS (left and right bars per view) as a BGR image.

    Parameters
    ----------
    names : view names of the used views.
    per_view : (N, 2) RMS of each used view in the left and right image (px).
    rms : overall stereo RMS (drawn as a dashed line).
    rejected : (name, RMS px) of views dropped as outliers, drawn in red.
    """
    import cv2

    items = [(n, float(a), float(b), False) for n, (a, b) in zip(names, per_view)]
    items += [(n, e, e, True) for n, e in rejected]
    bar, gap, left_m, bottom_m, top_m = 9, 12, 56, 70, 48
    width = left_m + len(items) * (2 * bar + gap) + 20
    width = max(width, 640)
    img = np.full((height, width, 3), 255, np.uint8)
    vmax = max([max(a, b) for _, a, b, _ in items] + [rms, 1e-3]) * 1.15
    ph = height - bottom_m - top_m
    y_of = lambda v: int(round(height - bottom_m - v / vmax * ph))  # noqa: E731
    step = 10 ** np.floor(np.log10(vmax / 2))
    for t in np.arange(0, vmax, step if vmax / step <= 8 else 2 * step):
        y = y_of(t)
        cv2.line(img, (left_m, y), (width - 10, y), (225, 225, 225), 1)
        _text(img, f"{t:.2f}", (8, y + 4), 0.4)
    cv2.line(img, (left_m, height - bottom_m), (width - 10, height - bottom_m), (0, 0, 0), 1)
    cv2.line(img, (left_m, top_m), (left_m, height - bottom_m), (0, 0, 0), 1)
    for i, (n, a, b, rej) in enumerate(items):
        x = left_m + 8 + i * (2 * bar + gap)
        ca, cb = ((60, 60, 220), (60, 60, 220)) if rej else ((200, 120, 30), (40, 160, 60))
        cv2.rectangle(img, (x, y_of(a)), (x + bar - 1, y_of(0)), ca, -1)
        cv2.rectangle(img, (x + bar, y_of(b)), (x + 2 * bar - 1, y_of(0)), cb, -1)
        label = np.full((14, 90, 3), 255, np.uint8)
        _text(label, n[:12], (1, 11), 0.38)
        label = cv2.rotate(label, cv2.ROTATE_90_CLOCKWISE)
        y0 = height - bottom_m + 3
        sub = img[y0:y0 + min(label.shape[0], height - y0), x + bar - 7:x + bar + 7]
        sub[:] = np.minimum(sub, label[:sub.shape[0], :sub.shape[1]])
    y = y_of(rms)
    for x0 in range(left_m, width - 10, 10):
        cv2.line(img, (x0, y), (min(x0 + 5, width - 10), y), (0, 0, 0), 1)
    _text(img, "reprojection RMS per view (px)", (left_m, 16), 0.45)
    x0 = left_m
    for colour, label in (((200, 120, 30), "left"), ((40, 160, 60), "right"),
                          ((60, 60, 220), "rejected outlier"), (None, f"stereo RMS {rms:.3f}")):
        if colour is None:
            cv2.line(img, (x0, 30), (x0 + 4, 30), (0, 0, 0), 1)
            cv2.line(img, (x0 + 8, 30), (x0 + 12, 30), (0, 0, 0), 1)
        else:
            cv2.rectangle(img, (x0, 25), (x0 + 11, 35), colour, -1)
        _text(img, label, (x0 + 16, 35), 0.4)
        x0 += 30 + 8 * len(label)
    return img


def coverage_image(background: np.ndarray, corners: list[np.ndarray]) -> np.ndarray:
    """All accepted corners (and their board outlines) drawn over a dimmed image of one camera.

    Parameters
    ----------
    background : (H, W) or (H, W, 3) uint8 image of the camera.
    corners : per view (N, 2) corners.
    """
    import cv2

    img = background if background.ndim == 3 else cv2.cvtColor(background, cv2.COLOR_GRAY2BGR)
    img = (img.astype(np.float32) * 0.45 + 255 * 0.35).astype(np.uint8)
    fill = np.zeros(img.shape[:2], np.uint8)
    for c in corners:
        cv2.fillConvexPoly(fill, cv2.convexHull(np.rint(c).astype(np.int32)), 1)
    img[fill > 0] = (0.7 * img[fill > 0] + 0.3 * np.array([80, 200, 80])).astype(np.uint8)
    rng = np.random.default_rng(0)
    for c in corners:
        colour = tuple(int(v) for v in rng.integers(0, 200, 3))
        for x, y in np.rint(c).astype(int):
            cv2.circle(img, (int(x), int(y)), 2, colour, -1, cv2.LINE_AA)
    return img
