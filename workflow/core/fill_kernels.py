"""Fast pieces of the plane fill (:mod:`workflow.core.mondrian`, :mod:`workflow.core.fill_trust`)
that give exactly what the plain numpy / scipy code they replace gave (docs/planefill.md, "Speed").

All functions are pure (numpy, no files).
"""

from __future__ import annotations

import numpy as np


def column_median_at(img: np.ndarray, mask: np.ndarray, size: int) -> np.ndarray:
    """``img`` with the pixels in ``mask`` replaced by the median of ``size`` rows around them
    in their column, edge rows repeated: the values of
    ``np.where(mask, scipy.ndimage.median_filter(img, size=(size, 1), mode="nearest"), img)``
    (the window is rows ``y - size // 2 .. y + size - 1 - size // 2`` and the median the
    element of rank ``size // 2``, as scipy takes them), computed at the masked pixels only.
    ``img`` must be finite (scipy's order of NaN is not reproduced)."""
    h = img.shape[0]
    ys, xs = np.nonzero(mask)
    out = img.copy()
    if not len(ys):
        return out
    off = np.arange(size) - size // 2
    rows = np.clip(ys[:, None] + off[None], 0, h - 1)
    vals = img[rows, xs[:, None]]
    out[ys, xs] = np.partition(vals, size // 2, axis=1)[:, size // 2]
    return out
