"""Colour segmentation for the plane fill: graph-based segments with blended edge pixels absorbed."""

from __future__ import annotations

import cv2
import numpy as np


def segment_colour(img: np.ndarray, *, k: float = 300.0, min_size: int = 40, sigma: float = 0.5,
                   absorb_passes: int = 3) -> np.ndarray:
    """Segment a BGR image into components of like colour.

    Felzenszwalb-Huttenlocher graph segmentation (``cv2.ximgproc``), then pixels of *thin*
    segments (no pixel whose four neighbours share its label: typically the one-pixel strips of
    blended colour along anti-aliased edges) are moved to the adjacent segment whose mean colour
    is closest to theirs.

    Parameters
    ----------
    img : H x W x 3 uint8 image.
    k : graph-segmentation scale (larger = bigger segments), grey-level units.
    min_size : smallest segment kept by the graph segmentation, pixels.
    sigma : Gaussian pre-smoothing, pixels.
    absorb_passes : how many pixel layers of a thin segment are reassigned.

    Returns
    -------
    labels : H x W int32, consecutive from 0.
    """
    seg = cv2.ximgproc.segmentation.createGraphSegmentation(sigma, k, min_size)
    labels = seg.processImage(img).astype(np.int32)
    imgf = img.astype(np.float32)
    for _ in range(absorb_passes):
        n = int(labels.max()) + 1
        interior = np.ones(labels.shape, dtype=bool)
        interior[1:, :] &= labels[1:, :] == labels[:-1, :]
        interior[:-1, :] &= labels[:-1, :] == labels[1:, :]
        interior[:, 1:] &= labels[:, 1:] == labels[:, :-1]
        interior[:, :-1] &= labels[:, :-1] == labels[:, 1:]
        n_interior = np.bincount(labels[interior], minlength=n)
        area = np.bincount(labels.ravel(), minlength=n)
        thin = n_interior < np.maximum(3, 0.1 * area)
        if not thin[labels].any():
            break
        mean = segment_means(imgf, labels, n)
        pad = np.pad(labels, 1, mode="edge")
        h, w = labels.shape
        best = labels.copy()
        best_cost = np.full(labels.shape, np.inf, dtype=np.float32)
        for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)):
            nb = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            cost = np.linalg.norm(imgf - mean[nb], axis=2)
            ok = ~thin[nb] & (cost < best_cost)
            best[ok] = nb[ok]
            best_cost[ok] = cost[ok]
        move = thin[labels] & np.isfinite(best_cost)
        labels = np.where(move, best, labels)
        _, labels = np.unique(labels, return_inverse=True)
        labels = labels.reshape(h, w).astype(np.int32)
    return labels


def segment_means(imgf: np.ndarray, labels: np.ndarray, n: int | None = None) -> np.ndarray:
    """Mean colour (n x 3 float32) of each label."""
    n = int(labels.max()) + 1 if n is None else n
    lab = labels.ravel()
    cnt = np.maximum(np.bincount(lab, minlength=n), 1)
    flat = imgf.reshape(-1, imgf.shape[-1])
    return np.stack([np.bincount(lab, flat[:, c], minlength=n) / cnt
                     for c in range(flat.shape[1])], axis=1).astype(np.float32)
