"""Exact disparity of a synthetic capture in the rectified left frame, and scores against it.

The synth stage renders depth in the *raw* (distorted) left camera: ``Z`` in mm at every pixel
centre. The matchers see the *rectified* left view. For every rectified pixel (u, v):

1. its ray in the rectified frame is ``K_rect^-1 [u, v, 1]``; in the raw camera frame it is
   ``R1^T`` of that (``R1``: raw -> rectified rotation of ``stereo.yaml``);
2. the ray is projected into the raw image with the raw camera's K and distortion, and the
   rendered depth is sampled there (bilinear in ``1/Z`` where the four neighbours belong to one
   surface, whose ``1/Z`` is then close to linear across a pixel; nearest where they do not);
3. the point ``X = ray * Z / ray_z`` is rotated into the rectified frame and its disparity is
   ``d = f B / Z_rect - doffs`` (Middlebury convention, :class:`RectifiedGeometry`).

Exact for the geometry given; the synth stage's own rig (``truth/rig_true.yaml``) is used for
step 2, so where the calibrated rectification differs from the true rig, the truth is the
disparity of the true surface point along the calibrated ray (the calibration error shows up in
the score, as it should). Checked against an analytic plane in tests/test_truth.py.
"""

from __future__ import annotations

import numpy as np

from .camera import RectifiedGeometry

#: four raw neighbours whose depths differ by more than this share are two surfaces: nearest
SURFACE_JUMP = 0.02


_LOOKUP: dict = {}


def _raw_lookup(K: np.ndarray, D: np.ndarray, geometry: RectifiedGeometry, raw_shape):
    """Steps 1 and 2's geometry, which holds no depth: the rectified rays, the raw pixel each
    one falls on, and which rays fall inside the raw image, with the bilinear indices and
    weights. One rig gives every capture the same, so it is computed once per geometry and raw
    image size (the last few are kept) instead of once per capture."""
    import cv2

    g = geometry
    K = np.asarray(K, np.float64)
    D = np.asarray(D, np.float64).ravel()
    R1 = np.asarray(g.R1, np.float64)
    key = (g.f_px, g.cx_px, g.cy_px, tuple(g.image_size), R1.tobytes(), K.tobytes(),
           D.tobytes(), tuple(raw_shape))
    hit = _LOOKUP.get(key)
    if hit is not None:
        return hit
    w, h = g.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    ray = g.backproject(u, v, np.ones((h, w))).reshape(-1, 3) @ R1
    ok = ray[:, 2] > 1e-9
    px = np.full((len(ray), 2), -1e9)
    px[ok] = cv2.projectPoints(ray[ok], np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
    H, W = raw_shape
    x0, y0 = np.floor(px[:, 0]), np.floor(px[:, 1])
    inside = ok & (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
    xi, yi = x0[inside].astype(int), y0[inside].astype(int)
    fx, fy = px[inside, 0] - xi, px[inside, 1] - yi
    near = (np.clip(np.rint(px[inside, 1]).astype(int), 0, H - 1),
            np.clip(np.rint(px[inside, 0]).astype(int), 0, W - 1))
    hit = (ray, inside, xi, yi, fx, fy, near)
    for a in (ray, inside, xi, yi, fx, fy) + near:
        a.setflags(write=False)
    if len(_LOOKUP) >= 4:
        _LOOKUP.pop(next(iter(_LOOKUP)))
    _LOOKUP[key] = hit
    return hit


def rectified_truth_depth(depth_raw: np.ndarray, K: np.ndarray, D: np.ndarray,
                          geometry: RectifiedGeometry) -> np.ndarray:
    """Z (mm) in the rectified left frame at every rectified pixel; NaN without a surface."""
    g = geometry
    w, h = g.image_size
    ray, inside, xi, yi, fx, fy, near_rc = _raw_lookup(K, D, g, depth_raw.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / depth_raw.astype(np.float64)          # 0 where no surface (inf)
    corners = np.stack([inv[yi, xi], inv[yi, xi + 1], inv[yi + 1, xi], inv[yi + 1, xi + 1]])
    bil = ((1 - fx) * (1 - fy) * corners[0] + fx * (1 - fy) * corners[1]
           + (1 - fx) * fy * corners[2] + fx * fy * corners[3])
    near = inv[near_rc]
    lo, hi = corners.min(0), corners.max(0)
    one_surface = (lo > 0) & (hi - lo <= SURFACE_JUMP * hi)
    inv_z = np.where(one_surface, bil, near)
    z = np.full(len(ray), np.nan)
    with np.errstate(divide="ignore"):
        z[inside] = np.where(inv_z > 0, 1.0 / inv_z, np.nan)
    z_rect = ((ray * (z / ray[:, 2])[:, None]) @ np.asarray(g.R1, np.float64).T)[:, 2]
    return np.where(np.isfinite(z_rect) & (z_rect > 0), z_rect, np.nan).reshape(h, w)


def rectified_truth_disparity(depth_raw: np.ndarray, K: np.ndarray, D: np.ndarray,
                              geometry: RectifiedGeometry) -> np.ndarray:
    """Exact left-view disparity (float32 px) in the rectified frame; inf without a surface."""
    z = rectified_truth_depth(depth_raw, K, D, geometry)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = geometry.f_px * geometry.baseline_mm / z - geometry.doffs_px
    return np.where(np.isfinite(d), d, np.inf).astype(np.float32)


def visibility(truth: np.ndarray) -> np.ndarray:
    """Per left pixel, what the right camera sees of it by the exact disparity ``truth`` (inf =
    no truth): 0 visible, 1 occluded (a nearer surface to its right takes its place in the right
    view: some ``x' > x`` on the row has ``x' - d(x') <= x - d(x)``), 2 left-border zone
    (``x - d < 0``: left of the right image), -1 no truth. No stereo method can measure the
    occluded and border pixels (they have no partner); a fill can only continue surfaces
    into them."""
    h, w = truth.shape
    has = np.isfinite(truth)
    x = np.arange(w, dtype=np.float64)[None, :]
    r = np.where(has, x - truth, np.inf)
    # the smallest right-view position strictly right of each pixel (inf: none)
    after = np.concatenate([np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1][:, 1:],
                            np.full((h, 1), np.inf)], axis=1)
    vis = np.where(r < 0, 2, np.where(after <= r, 1, 0))
    return np.where(has, vis, -1).astype(np.int8)


def truth_scores(disparity: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """bad-1 and bad-2 (%) of ``disparity`` against ``truth`` (inf = no truth).

    ``bad1``, ``bad2``: over all pixels with truth, a missing estimate counting as bad;
    ``matched_bad1``, ``matched_bad2``: over the pixels with truth and an estimate;
    ``truth_share``: share (%) of pixels with truth; ``matched_share``: share (%) of those with
    an estimate; ``visible_bad2``, ``occluded_bad2``, ``border_bad2``: bad-2 (missing = bad)
    over the pixels the right camera sees, that a nearer surface hides from it and that lie left
    of its image (:func:`visibility`), each over its own pixels, and ``visible_share``,
    ``occluded_share``, ``border_share``: their shares (%) of the pixels with truth (``bad2`` is
    their share-weighted sum); ``matched_mae_px``, ``matched_rms_px``: mean absolute and RMS
    error (px) of the matched pixels whose error is at most 2 px (the sub-pixel accuracy, which
    bad-1 and bad-2 do not see; the larger errors are bad-2's).
    """
    has = np.isfinite(truth)
    est = np.isfinite(disparity) & has
    with np.errstate(invalid="ignore"):
        err = np.abs(np.where(est, disparity, 0.0) - np.where(has, truth, 0.0))
    n, m = max(int(has.sum()), 1), max(int(est.sum()), 1)
    out = {"truth_share": 100.0 * has.mean(), "matched_share": 100.0 * est.sum() / n}
    for t in (1, 2):
        bad = err > t
        out[f"bad{t}"] = 100.0 * float((has & (~est | bad)).sum()) / n
        out[f"matched_bad{t}"] = 100.0 * float((est & bad).sum()) / m
    # the bad-2 split by what the right camera sees (:func:`visibility`): each over its own
    # pixels, and each class's share of the pixels with truth
    vis = visibility(truth)
    for code, name in ((0, "visible"), (1, "occluded"), (2, "border")):
        m = vis == code
        out[f"{name}_share"] = 100.0 * float(m.sum()) / n
        out[f"{name}_bad2"] = 100.0 * float((m & (~est | (err > 2))).sum()) / max(int(m.sum()), 1)
    good = err[est & (err <= 2)].astype(np.float64)
    out["matched_mae_px"] = float(good.mean()) if good.size else float("nan")
    out["matched_rms_px"] = float(np.sqrt(np.mean(good * good))) if good.size else float("nan")
    return {k: round(float(v), 4 if k.endswith("_px") else 3) for k, v in out.items()}


def signed_error(disparity: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``disparity - truth`` (float32); NaN without truth, +inf with truth but no estimate."""
    has = np.isfinite(truth)
    with np.errstate(invalid="ignore"):
        e = np.where(np.isfinite(disparity), disparity - truth, np.inf)
    return np.where(has, e, np.nan).astype(np.float32)
