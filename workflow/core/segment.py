"""Colour segmentation for the plane fill: graph-based segments with blended edge pixels absorbed."""

from __future__ import annotations

import cv2
import numpy as np


def segment_colour(img: np.ndarray, *, k: float = 300.0, min_size: int = 40, sigma: float = 0.5,
                   absorb_passes: int = 3, max_pixels: int = 200_000) -> np.ndarray:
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
    max_pixels : larger images are segmented at half size (``min_size`` scaled accordingly) and
        the labels scaled back, which is four times faster; the edge positions are refined
        from the full-size colours later (:func:`workflow.core.mondrian.scan_edgels`).

    Returns
    -------
    labels : H x W int32, consecutive from 0.
    """
    h, w = img.shape[:2]
    if h * w > max_pixels:
        small = cv2.resize(img, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
        seg = cv2.ximgproc.segmentation.createGraphSegmentation(sigma, k, max(1, min_size // 4))
        labels = cv2.resize(seg.processImage(small).astype(np.int32), (w, h),
                            interpolation=cv2.INTER_NEAREST)
    else:
        seg = cv2.ximgproc.segmentation.createGraphSegmentation(sigma, k, min_size)
        labels = seg.processImage(img).astype(np.int32)
    from .fill_kernels import _NB8, absorb_thin

    # the uint8 colours, which the kernel reads as float32 (a float32 copy: 72 MB at 6 MP)
    imgf = np.ascontiguousarray(img.reshape(h, w, -1))
    labels = np.ascontiguousarray(labels, np.int32)
    pad = np.pad(labels, 1, mode="edge")     # its outer ring keeps the first labels
    for _ in range(absorb_passes):
        pad[1:-1, 1:-1] = labels
        if not absorb_thin(labels, pad, imgf, int(labels.max()) + 1, _NB8):
            break
    # consecutive labels in the order of their values (np.unique's inverse, without the sort)
    present = np.bincount(labels.ravel()) > 0
    return (np.cumsum(present) - 1).astype(np.int32)[labels]


def segment_means(imgf: np.ndarray, labels: np.ndarray, n: int | None = None) -> np.ndarray:
    """Mean colour (n x 3 float32) of each label."""
    from .fill_kernels import label_sums

    lab = labels.ravel()
    top = int(lab.max()) + 1 if lab.size else 0
    n = top if n is None else max(n, top)
    cnt, sums = label_sums(lab, imgf.reshape(-1, imgf.shape[-1]), n)
    return (sums / np.maximum(cnt, 1)[:, None]).astype(np.float32)
