"""Matching costs, one disparity at a time.

Every cost model turns a rectified pair into a function ``slice(d)`` that returns the cost of
every left pixel ``x`` against the right pixel ``x - d`` (lower is better) as an ``(H, W)``
array. The right image is padded by replication for the search range, so every slice is
full-width; the columns whose partner lies outside the right image, ``[0, lo)`` and ``[hi, W)``
of :func:`valid_columns`, are to be discarded by the caller. Nothing is kept per disparity, so
memory is O(H x W).

Window sums use OpenCV box filters (O(1) per pixel for any window: the integral-image idea of
seed 001). Borders are replicated.
"""

from __future__ import annotations

import cv2
import numpy as np

from .match_options import COSTS  # the costs the models below implement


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


def census_transform(grey: np.ndarray, window_px: int = 5) -> list[np.ndarray]:
    """Census code of each pixel: one bit per window neighbour darker than the centre.

    Parameters
    ----------
    grey : (H, W) uint8.
    window_px : odd side of the census window; ``window_px**2 - 1`` bits.

    Returns
    -------
    The code as ``ceil(bits / 8)`` (H, W) uint8 byte planes, least significant first (XOR and
    popcount on uint8 are SIMD-fast in cv2/numpy).
    """
    r = window_px // 2
    pad = cv2.copyMakeBorder(grey, r, r, r, r, cv2.BORDER_REPLICATE)
    h, w = grey.shape
    n_bits = window_px * window_px - 1
    planes = [np.zeros((h, w), np.uint8) for _ in range((n_bits + 7) // 8)]
    bit = 0
    for dy in range(window_px):
        for dx in range(window_px):
            if dy == r and dx == r:
                continue
            darker = cv2.compare(pad[dy:dy + h, dx:dx + w], grey, cv2.CMP_LT)  # 255 / 0
            plane = planes[bit // 8]
            cv2.bitwise_or(plane, cv2.bitwise_and(darker, 1 << (bit % 8)), dst=plane)
            bit += 1
    return planes


def pad_for_range(image: np.ndarray, min_disp: int, max_disp: int) -> tuple[np.ndarray, int]:
    """Right image padded (replicated) so that columns ``x - d`` exist for every searched ``d``.

    Returns the padded image and the column offset of the original column 0.
    """
    left_pad, right_pad = max(max_disp, 0), max(-min_disp, 0)
    return cv2.copyMakeBorder(image, 0, 0, left_pad, right_pad, cv2.BORDER_REPLICATE), left_pad


class CostModel:
    """Per-pixel or windowed cost of one disparity; see :func:`make_cost`."""

    windowed = False     # True when slice() already sums over the window (ZNCC)
    max_value = None     # largest per-pixel cost of an integer model (None: float costs)

    def __init__(self, left: np.ndarray, right: np.ndarray, d_range: tuple[int, int]):
        self.height, self.width = left.shape[:2]
        self.d_range = d_range

    def _pad(self, right: np.ndarray) -> np.ndarray:
        padded, self.offset = pad_for_range(right, *self.d_range)
        return padded

    def _right(self, image: np.ndarray, d: int, rows: slice) -> np.ndarray:
        """The padded right ``image`` shifted so that column ``x`` holds right column ``x - d``."""
        start = self.offset - d
        return image[rows, start:start + self.width]

    def slice(self, d: int, rows: slice = slice(None)) -> np.ndarray:
        """Cost of disparity ``d`` for the left pixels of ``rows``, ``(len(rows), W)``."""
        raise NotImplementedError


class AbsDiff(CostModel):
    """Absolute difference, summed over colour channels (uint8 grey or uint16 colour)."""

    def __init__(self, left, right, d_range):
        super().__init__(left, right, d_range)
        self.left, self.right = left, self._pad(right)
        self.max_value = 255 * (left.shape[2] if left.ndim == 3 else 1)

    def slice(self, d, rows=slice(None)):
        diff = cv2.absdiff(self.left[rows], self._right(self.right, d, rows))
        if diff.ndim == 3:
            diff = diff.sum(axis=2, dtype=np.uint16)
        return diff


class SquaredDiff(CostModel):
    """Squared difference (float32), summed over colour channels."""

    def __init__(self, left, right, d_range):
        super().__init__(left, right, d_range)
        self.left, self.right = left.astype(np.float32), self._pad(right).astype(np.float32)

    def slice(self, d, rows=slice(None)):
        diff = cv2.subtract(self.left[rows], self._right(self.right, d, rows))
        sq = cv2.multiply(diff, diff)
        if sq.ndim == 3:
            sq = sq.sum(axis=2)
        return sq


class Census(CostModel):
    """Hamming distance of census codes (uint8): robust to gain and offset changes."""

    def __init__(self, left, right, d_range, census_px: int = 5):
        super().__init__(left, right, d_range)
        self.left = census_transform(to_grey(left), census_px)
        self.right = [self._pad(p) for p in census_transform(to_grey(right), census_px)]
        self.max_value = census_px ** 2 - 1

    def slice(self, d, rows=slice(None)):
        acc = None
        for a, b in zip(self.left, self.right):
            bits = np.bitwise_count(cv2.bitwise_xor(a[rows], self._right(b, d, rows)))
            acc = bits if acc is None else cv2.add(acc, bits, dst=acc)
        return acc


class ZNCC(CostModel):
    """``1 - zero-mean normalised cross-correlation`` over a window (float32 in [0, 2]).

    Window means and variances of each image are computed once; per disparity only the window
    sum of the product ``L * R_d`` is new.
    """

    windowed = True

    def __init__(self, left, right, d_range, window_px: int):
        super().__init__(left, right, d_range)
        self.window_px = window_px
        self.left = to_grey(left).astype(np.float32)
        self.right = self._pad(to_grey(right)).astype(np.float32)
        self.mean_l = box(self.left, window_px, normalize=True)
        self.mean_r = box(self.right, window_px, normalize=True)
        eps = 1e-3  # grey levels^2: keeps flat windows finite (they score zncc = 0)
        self.std_l = np.sqrt(np.maximum(box(self.left ** 2, window_px, normalize=True)
                                        - self.mean_l ** 2, 0) + eps)
        self.std_r = np.sqrt(np.maximum(box(self.right ** 2, window_px, normalize=True)
                                        - self.mean_r ** 2, 0) + eps)

    def slice(self, d, rows=slice(None)):
        prod = box(self.left[rows] * self._right(self.right, d, rows), self.window_px,
                   normalize=True)
        cov = prod - self.mean_l[rows] * self._right(self.mean_r, d, rows)
        return 1.0 - cov / (self.std_l[rows] * self._right(self.std_r, d, rows))


def make_cost(name: str, left: np.ndarray, right: np.ndarray, d_range: tuple[int, int], *,
              window_px: int = 7, census_px: int = 5) -> CostModel:
    """The cost model ``name`` (one of :data:`COSTS`) for equal-sized uint8 images.

    ``d_range`` is the searched ``(min_disp, max_disp)``; it sets the right image's padding.
    """
    if name == "sad":
        return AbsDiff(left, right, d_range)
    if name == "ssd":
        return SquaredDiff(left, right, d_range)
    if name == "zncc":
        return ZNCC(left, right, d_range, window_px)
    if name == "census":
        return Census(left, right, d_range, census_px)
    raise ValueError(f"unknown cost {name!r}; choose from {', '.join(COSTS)}")
