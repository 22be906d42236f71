"""Matching costs, one disparity at a time.

Every cost model turns a rectified pair into a function ``slice(d)`` that returns the window
cost of the left pixels ``x`` in ``[lo, hi)`` against the right pixels ``x - d`` (lower is
better), as an ``(H, hi - lo)`` array. Nothing is kept per disparity, so memory is O(H x W).

Window sums use OpenCV box filters (O(1) per pixel for any window: the integral-image idea of
seed 001). Borders are replicated.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Costs the models below implement.
COSTS = ("sad", "ssd", "zncc", "census")


def to_grey(image: np.ndarray) -> np.ndarray:
    """uint8 grey of a BGR or grey image."""
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def valid_columns(width: int, d: int) -> tuple[int, int]:
    """Left columns ``[lo, hi)`` whose right partner ``x - d`` lies inside the image."""
    return max(0, d), min(width, width + d)


def box(image: np.ndarray, window_px: int, ddepth: int = -1, normalize: bool = False) -> np.ndarray:
    """Window sum (or mean with ``normalize``) over a ``window_px`` square, replicated border."""
    return cv2.boxFilter(image, ddepth, (window_px, window_px), normalize=normalize,
                         borderType=cv2.BORDER_REPLICATE)


def census_transform(grey: np.ndarray, window_px: int = 5) -> np.ndarray:
    """Census code of each pixel: one bit per window neighbour darker than the centre.

    Parameters
    ----------
    grey : (H, W) uint8.
    window_px : odd side of the census window; ``window_px**2 - 1`` bits (<= 63).

    Returns
    -------
    (H, W) uint32 codes (uint64 for a 7 x 7 window).
    """
    r = window_px // 2
    pad = cv2.copyMakeBorder(grey, r, r, r, r, cv2.BORDER_REPLICATE)
    h, w = grey.shape
    dtype = np.uint32 if window_px ** 2 - 1 <= 32 else np.uint64
    code = np.zeros((h, w), dtype)
    bit = 0
    for dy in range(window_px):
        for dx in range(window_px):
            if dy == r and dx == r:
                continue
            code |= (pad[dy:dy + h, dx:dx + w] < grey).astype(dtype) << dtype(bit)
            bit += 1
    return code


class CostModel:
    """Per-pixel or windowed cost of one disparity; see :func:`make_cost`."""

    windowed = False     # True when slice() already sums over the window (ZNCC)
    max_value = None     # largest per-pixel cost of an integer model (None: float costs)

    def __init__(self, left: np.ndarray, right: np.ndarray):
        self.height, self.width = left.shape[:2]

    def slice(self, d: int, rows: slice = slice(None)) -> tuple[int, int, np.ndarray]:
        """``(lo, hi, cost)`` for disparity ``d``; ``cost`` is ``(len(rows), hi - lo)``."""
        raise NotImplementedError


class AbsDiff(CostModel):
    """Absolute difference, summed over colour channels (uint8 grey or uint16 colour)."""

    def __init__(self, left, right):
        super().__init__(left, right)
        self.left, self.right = left, right
        self.max_value = 255 * (left.shape[2] if left.ndim == 3 else 1)

    def slice(self, d, rows=slice(None)):
        lo, hi = valid_columns(self.width, d)
        diff = cv2.absdiff(self.left[rows, lo:hi], self.right[rows, lo - d:hi - d])
        if diff.ndim == 3:
            diff = diff.sum(axis=2, dtype=np.uint16)
        return lo, hi, diff


class SquaredDiff(CostModel):
    """Squared difference (float32), summed over colour channels."""

    def __init__(self, left, right):
        super().__init__(left, right)
        self.left, self.right = left.astype(np.float32), right.astype(np.float32)

    def slice(self, d, rows=slice(None)):
        lo, hi = valid_columns(self.width, d)
        diff = cv2.subtract(self.left[rows, lo:hi], self.right[rows, lo - d:hi - d])
        sq = cv2.multiply(diff, diff)
        if sq.ndim == 3:
            sq = sq.sum(axis=2)
        return lo, hi, sq


class Census(CostModel):
    """Hamming distance of census codes (uint8): robust to gain and offset changes."""

    def __init__(self, left, right, census_px: int = 5):
        super().__init__(left, right)
        self.left = census_transform(to_grey(left), census_px)
        self.right = census_transform(to_grey(right), census_px)
        self.max_value = census_px ** 2 - 1

    def slice(self, d, rows=slice(None)):
        lo, hi = valid_columns(self.width, d)
        a, b = self.left[rows, lo:hi], self.right[rows, lo - d:hi - d]
        if a.dtype == np.uint32:  # cv2's SIMD xor on the int32 view; bit patterns are unchanged
            x = cv2.bitwise_xor(a.view(np.int32), b.view(np.int32)).view(np.uint32)
        else:
            x = a ^ b
        return lo, hi, np.bitwise_count(x)


class ZNCC(CostModel):
    """``1 - zero-mean normalised cross-correlation`` over a window (float32 in [0, 2]).

    Window means and variances of each image are computed once; per disparity only the window
    sum of the product ``L * R_d`` is new.
    """

    windowed = True

    def __init__(self, left, right, window_px: int):
        super().__init__(left, right)
        self.window_px = window_px
        self.left = to_grey(left).astype(np.float32)
        self.right = to_grey(right).astype(np.float32)
        self.mean_l = box(self.left, window_px, normalize=True)
        self.mean_r = box(self.right, window_px, normalize=True)
        eps = 1e-3  # grey levels^2: keeps flat windows finite (they score zncc = 0)
        self.std_l = np.sqrt(np.maximum(box(self.left ** 2, window_px, normalize=True)
                                        - self.mean_l ** 2, 0) + eps)
        self.std_r = np.sqrt(np.maximum(box(self.right ** 2, window_px, normalize=True)
                                        - self.mean_r ** 2, 0) + eps)

    def slice(self, d, rows=slice(None)):
        lo, hi = valid_columns(self.width, d)
        lsl, rsl = (rows, slice(lo, hi)), (rows, slice(lo - d, hi - d))
        prod = box(self.left[lsl] * self.right[rsl], self.window_px, normalize=True)
        cov = prod - self.mean_l[lsl] * self.mean_r[rsl]
        return lo, hi, 1.0 - cov / (self.std_l[lsl] * self.std_r[rsl])


def make_cost(name: str, left: np.ndarray, right: np.ndarray, *, window_px: int = 7,
              census_px: int = 5) -> CostModel:
    """The cost model ``name`` (one of :data:`COSTS`) for a pair of equal-sized uint8 images."""
    if name == "sad":
        return AbsDiff(left, right)
    if name == "ssd":
        return SquaredDiff(left, right)
    if name == "zncc":
        return ZNCC(left, right, window_px)
    if name == "census":
        return Census(left, right, census_px)
    raise ValueError(f"unknown cost {name!r}; choose from {', '.join(COSTS)}")
