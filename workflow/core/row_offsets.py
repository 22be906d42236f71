"""Rows that do not line up: the residual vertical disparity of a rectified pair, and its correction.

A rectified pair puts a scene point on the same row of both views. A calibration that is a
little off (a rig that moved since its checkerboard session, a lens that breathes, Middlebury
2014's "imperfect" pairs) leaves the right view's content shifted by ``dy`` rows, by a field that
is close to affine over the image (a small rotation about the baseline shifts every row alike, a
roll about the optical axis shifts them in proportion to ``x``, a focal length mismatch in
proportion to ``y``). Census windows compare pixels row for row: at 0.5 px of ``dy`` the default
matcher's non-occluded bad-2 on quarter-size Middlebury pairs grows by a half, at 1 px it
collapses (three to six times), while OpenCV's SGBM, whose cost is a horizontal gradient, loses
far less (docs/matching.md, "Rows that do not line up").

:func:`measure` reads the field from the matcher's own result: in square blocks of the left
view around confident matches with structure across the rows, the zero-mean SSD between the
left block and the right view at ``x - d`` is evaluated at vertical offsets of the right view
in quarter pixels, and from the lowest a Gauss-Newton fit of the row and the column offset
together refines it; blocks whose row offset the fit does not determine under the camera noise
are left out (:func:`block_offsets`); an affine field ``dy = a + b x' +
c y'`` (``x'``, ``y'`` the position relative to the image centre, in image widths and heights)
is fitted to the blocks by least squares, trimmed at 2.5 robust sigmas. :func:`shift_rows`
resamples the right view by the field (Lanczos), so that its rows line up with the left ones.
The stereo methods built on the semi-global matcher (``workflow.core.stereo_methods``) match
again on the corrected pair where the field's RMS over the image is at least
``row_correction_px`` (docs/matching.md).

Pure numpy/OpenCV, no files.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Vertical offsets tried per block (px): quarter pixels over +-4 px (a quarter-size Middlebury
#: pair offset by 3 px is lined up in three rounds; by 4 px only in part).
OFFSETS = np.arange(-16, 17, dtype=np.float32) / 4
#: Interpolation of the right view, in the measurement and the correction: Lanczos (8 x 8). On a
#: band-limited texture (periods 8-40 px) cubic interpolation's own error moved the measured
#: offsets by up to 0.11 px, Lanczos' by 0.02 (tests/test_row_offsets.py's pairs).
INTERP = cv2.INTER_LANCZOS4


@dataclass(frozen=True)
class RowField:
    """Affine field of the right view's vertical offset (px) against the left view's rows.

    ``coef``: ``(a, b, c)`` of ``dy = a + b (x - w/2) / w + c (y - h/2) / h`` (px), where the
    right view shows at row ``y + dy`` what the left view shows at row ``y``; ``blocks``: how
    many blocks the fit kept; ``sigma_px``: the robust scatter of those blocks about the field;
    ``shape``: the image's ``(h, w)``.
    """

    coef: tuple[float, float, float]
    blocks: int
    sigma_px: float
    shape: tuple[int, int]

    @property
    def rms_px(self) -> float:
        """The field's RMS over the image (what a correction moves the rows by): with ``x'``,
        ``y'`` uniform on [-1/2, 1/2], ``sqrt(a^2 + (b^2 + c^2) / 12)``."""
        a, b, c = self.coef
        return float(np.sqrt(a * a + (b * b + c * c) / 12.0))

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The field (px, float32) at pixel positions ``x``, ``y``."""
        h, w = self.shape
        a, b, c = self.coef
        return (a + b * (x - w / 2) / w + c * (y - h / 2) / h).astype(np.float32)

    def as_dict(self) -> dict:
        """JSON form (``coef_px`` at full float precision: :func:`from_dict` rebuilds the same
        field, so the plane fill resamples the right view exactly as the matcher did)."""
        return {"coef_px": [float(v) for v in self.coef], "blocks": self.blocks,
                "sigma_px": float(self.sigma_px), "rms_px": float(self.rms_px),
                "shape": [int(v) for v in self.shape]}

    def plus(self, other: "RowField") -> "RowField":
        """This field and ``other`` (measured after correcting by this one) together."""
        coef = tuple(a + b for a, b in zip(self.coef, other.coef))
        return RowField(coef, other.blocks, other.sigma_px, self.shape)

    @classmethod
    def from_dict(cls, d: dict) -> "RowField":
        """The field :meth:`as_dict` wrote."""
        return cls(tuple(float(v) for v in d["coef_px"]), int(d["blocks"]), float(d["sigma_px"]),
                   tuple(int(v) for v in d["shape"]))


def block_offsets(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                  confidence: np.ndarray | None, *, block_px: int = 11, min_conf: float = 0.3,
                  min_share: float = 0.7, max_span_px: float = 3.0, max_blocks: int = 600,
                  max_candidates: int = 4096, lk_steps: int = 6,
                  max_sigma_px: float = 0.1) -> np.ndarray:
    """``(x, y, dy)`` rows of blocks whose vertical offset is measurable (float64, N x 3).

    Blocks tile the left view (on images of more than ``max_candidates`` blocks only every s-th
    row and column of them, s chosen to leave about that many); a block is a candidate when at
    least ``min_share`` of its pixels
    are matched with confidence ``min_conf`` or more and their disparities span at most
    ``max_span_px`` (no depth edge inside); the ``max_blocks`` candidates with the most structure
    across the rows (mean |vertical step|) are measured. Over a block's matched pixels the
    zero-mean SSD between the left block and the right view at ``x - d`` (each pixel's own
    disparity) and ``y + dy`` is taken at the ``dy`` of :data:`OFFSETS`, and from the lowest a
    Gauss-Newton fit of ``(dx, dy)`` together refines it (``lk_steps`` steps, :data:`INTERP`).
    A block is kept when its offset is determined: the fit's standard error of ``dy`` under the
    camera noise of both views (``sgm.noise_sigma``, at least half a grey level for the
    rounding), ``sqrt(2 sigma^2 [(J^T J)^-1]_yy)``, is at most ``max_sigma_px``. That rejects
    blocks without structure across the rows and those with one edge direction only (the
    aperture problem), for any contrast.
    """
    if lk_steps < 1:
        raise ValueError(f"lk_steps must be at least 1 (got {lk_steps})")
    from .costs import to_grey

    gl = to_grey(left)
    gr = to_grey(right).astype(np.float32)       # sampled at sub-pixel positions; the left only at pixels
    h, w = gl.shape
    b = block_px
    nby, nbx = h // b, w // b
    if nby == 0 or nbx == 0:
        return np.zeros((0, 3))
    # the candidate blocks: every one on small images, every s-th row and column of blocks on
    # large ones (about max_candidates), gathered into compact arrays, so that the tests below
    # read a ninth of a 6 MP image, not all of it
    s = max(1, int(np.sqrt(nby * nbx / max_candidates)))
    by, bx = np.arange(0, nby, s), np.arange(0, nbx, s)
    rows = (by[:, None] * b + np.arange(b)).ravel()
    cols = (bx[:, None] * b + np.arange(b)).ravel()
    sel = np.ix_(rows, cols)

    def tiles(a):
        return a.reshape(len(by), b, len(bx), b).swapaxes(1, 2)

    disp = disparity[sel]
    good = np.isfinite(disp)
    if confidence is not None:
        good &= confidence[sel] >= min_conf
    dt, mt = tiles(disp), tiles(good)
    share = mt.mean(axis=(2, 3))
    # |vertical step| in whole grey levels
    below = np.ix_(np.minimum(rows + 1, h - 1), cols)
    gy = np.abs(gl[below].astype(np.int16) - gl[sel].astype(np.int16))
    energy = tiles(gy).mean(axis=(2, 3))
    ci, cj = np.nonzero((share >= min_share) & (energy > 0))
    if len(ci):
        blk, on = dt[ci, cj].reshape(len(ci), -1), mt[ci, cj].reshape(len(ci), -1)
        span = np.where(on, blk, -np.inf).max(axis=1) - np.where(on, blk, np.inf).min(axis=1)
        ci, cj = ci[span <= max_span_px], cj[span <= max_span_px]
    if len(ci) > max_blocks:
        keep = np.sort(np.argsort(-energy[ci, cj], kind="stable")[:max_blocks])
        ci, cj = ci[keep], cj[keep]
    if len(ci) == 0:
        return np.zeros((0, 3))
    iy, ix = by[ci], bx[cj]
    yy, xx = np.mgrid[0:b, 0:b].astype(np.float32)
    py = (iy[:, None, None] * b + yy[None]).astype(np.float32)          # N x b x b
    px = (ix[:, None, None] * b + xx[None]).astype(np.float32)
    m = mt[ci, cj].astype(np.float32)
    n = m.sum(axis=(1, 2))
    dd = np.where(mt[ci, cj], dt[ci, cj], 0).astype(np.float32)
    lv = gl[py.astype(np.intp), px.astype(np.intp)].astype(np.float32)
    lv = (lv - (lv * m).sum(axis=(1, 2), keepdims=True) / n[:, None, None]) * m
    mx = (px - dd).reshape(len(iy), -1)
    costs = np.empty((len(OFFSETS), len(iy)), np.float64)
    for k, off in enumerate(OFFSETS):
        rv = cv2.remap(gr, mx, (py + off).reshape(len(iy), -1), cv2.INTER_CUBIC,
                       borderMode=cv2.BORDER_REPLICATE).reshape(py.shape)
        rv = (rv - (rv * m).sum(axis=(1, 2), keepdims=True) / n[:, None, None]) * m
        costs[k] = ((lv - rv) ** 2).sum(axis=(1, 2)) / n
    k = np.argmin(costs, axis=0)
    inner = (k > 0) & (k < len(OFFSETS) - 1)
    dy = OFFSETS[k].astype(np.float64)
    dx = np.zeros(len(iy))
    # Gauss-Newton on (dx, dy) from the search's offset: the matcher's x is off where the rows
    # are (along oblique structure a row offset looks like a column offset), so the row offset
    # is only right together with the column offset that goes with it. The right view is sampled
    # one pixel wider than the block, for its central differences.
    ok = inner.copy()
    e0, e1 = np.mgrid[-1:b + 1, -1:b + 1].astype(np.float32)
    wy = (iy[:, None, None] * b + e0[None]).astype(np.float32)
    wx = (ix[:, None, None] * b + e1[None]
          - np.pad(dd, ((0, 0), (1, 1), (1, 1)), mode="edge")).astype(np.float32)
    shp = (len(iy), (b + 2) * (b + 2))
    inside = (slice(None), slice(1, -1), slice(1, -1))
    for _ in range(lk_steps):
        big = cv2.remap(gr, (wx - dx[:, None, None].astype(np.float32)).reshape(shp),
                        (wy + dy[:, None, None].astype(np.float32)).reshape(shp),
                        INTERP, borderMode=cv2.BORDER_REPLICATE).reshape(wy.shape)
        rv = big[inside]
        gx = 0.5 * (big[:, 1:-1, 2:] - big[:, 1:-1, :-2]) * m
        gy_ = 0.5 * (big[:, 2:, 1:-1] - big[:, :-2, 1:-1]) * m
        rv = (rv - (rv * m).sum(axis=(1, 2), keepdims=True) / n[:, None, None]) * m
        r = lv - rv
        # r = L - R(x - d - dx, y + dy): dr/d(dx) = +Rx, dr/d(dy) = -Ry
        gx = gx - (gx * m).sum(axis=(1, 2), keepdims=True) / n[:, None, None] * m
        gy_ = gy_ - (gy_ * m).sum(axis=(1, 2), keepdims=True) / n[:, None, None] * m
        a11 = (gx * gx).sum(axis=(1, 2))
        a12 = -(gx * gy_).sum(axis=(1, 2))
        a22 = (gy_ * gy_).sum(axis=(1, 2))
        b1 = (gx * r).sum(axis=(1, 2))
        b2 = -(gy_ * r).sum(axis=(1, 2))
        det = a11 * a22 - a12 * a12
        with np.errstate(invalid="ignore", divide="ignore"):
            sx = -(a22 * b1 - a12 * b2) / det
            sy = -(a11 * b2 - a12 * b1) / det
        ok &= np.isfinite(sx) & (det > 0)
        dx += np.clip(np.where(ok, sx, 0), -0.5, 0.5)
        dy += np.clip(np.where(ok, sy, 0), -0.5, 0.5)
    # the standard error of dy: residual variance 2 sigma^2 (noise in both views) times the
    # yy entry of the inverse normal matrix, a11 / det
    from .sgm import noise_sigma

    sigma = max(noise_sigma(np.ascontiguousarray(gl[::4])), 0.5)   # every 4th row: the
    # noise operator runs along the rows
    with np.errstate(invalid="ignore", divide="ignore"):
        sdy = np.sqrt(2 * sigma * sigma * a11 / det)
    ok &= (np.abs(dx) <= 2) & (np.abs(dy) <= OFFSETS[-1]) & (sdy <= max_sigma_px)
    cx = ix * b + (b - 1) / 2
    cy = iy * b + (b - 1) / 2
    return np.stack([cx[ok], cy[ok], dy[ok]], axis=1).astype(np.float64)


def fit_field(blocks: np.ndarray, shape: tuple[int, int], *, trim_sigmas: float = 2.5,
              rounds: int = 10, min_blocks: int = 20) -> RowField | None:
    """Affine :class:`RowField` through block offsets ``(x, y, dy)``, trimmed least squares;
    None with fewer than ``min_blocks`` blocks (kept ones, after the trimming)."""
    if len(blocks) < min_blocks:
        return None
    h, w = shape
    A = np.stack([np.ones(len(blocks)), (blocks[:, 0] - w / 2) / w,
                  (blocks[:, 1] - h / 2) / h], axis=1)
    dy = blocks[:, 2]
    keep = np.ones(len(dy), bool)
    sigma = 0.0
    for _ in range(rounds):
        coef = np.linalg.lstsq(A[keep], dy[keep], rcond=None)[0]
        r = dy - A @ coef
        sigma = 1.4826 * float(np.median(np.abs(r[keep]))) + 1e-3
        new = np.abs(r) <= trim_sigmas * sigma
        if new.sum() < min_blocks:
            return None
        if (new == keep).all():
            break
        keep = new
    coef = tuple(float(v) for v in coef)
    return RowField(coef, int(keep.sum()), sigma, (h, w))


def measure(left, right, disparity, confidence, **kw) -> RowField | None:
    """The pair's :class:`RowField` from a matcher's result (:func:`block_offsets`,
    :func:`fit_field`); None where too few blocks are measurable."""
    return fit_field(block_offsets(left, right, disparity, confidence, **kw),
                     disparity.shape[:2])


def shift_rows(right: np.ndarray, field: RowField) -> np.ndarray:
    """The right view resampled (:data:`INTERP`) so that its row ``y`` shows what was at
    ``y + dy``."""
    h, w = right.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return cv2.remap(right, xx, yy + field.at(xx, yy), INTERP, borderMode=cv2.BORDER_REPLICATE)
