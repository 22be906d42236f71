"""Synthetic rigs, scenes and stereo pairs with exact truth, shared by several test modules.

Not collected (no ``test_`` prefix). Everything here is built from first principles (ray-plane
intersections, resampled random textures), never from the code under test, so that a test can
compare the package's result against it. Import as ``from tests.synthetic import ...``.

Pairs
    :func:`slanted_pair` (one slanted plane, exact left disparity ``a x + b y + c``),
    :func:`step_pair` (a fronto-parallel strip before a background, with the occluded mask),
    :func:`textured_plane_pair` (a textured plane through a :class:`RectifiedGeometry`), with
    :func:`plane_disparity` / :func:`tilted_plane` for its exact disparity.
Reference matchers
    :func:`sgbm` (OpenCV SGBM as a stand-in matcher), :func:`matchers` (SGBM and the window
    methods, as used by the benchmark scripts).
"""

from __future__ import annotations

import cv2
import numpy as np

from workflow.core.camera import RectifiedGeometry


# --- pairs with an exact disparity -------------------------------------------------------------

def texture(h: int, w: int, seed: int = 0, blur_px: float = 1.2) -> np.ndarray:
    """Random texture, Gaussian-blurred so that cubic resampling is accurate, in [20, 235]."""
    rng = np.random.RandomState(seed)
    t = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), blur_px)
    t = (t - t.min()) / (t.max() - t.min())
    return (20 + 215 * t).astype(np.float32)


def slanted_pair(h=120, w=160, a=0.05, b=0.03, c=8.0, seed=0):
    """Left/right BGR uint8 views of one slanted plane and its exact left disparity."""
    tex = texture(h, w + 64, seed)  # extra columns: the right view samples x up to w + d
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    left = tex[:, :w]
    src_x = (xs + b * ys + c) / (1 - a)
    right = cv2.remap(tex, src_x, ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    disp = (a * xs + b * ys + c).astype(np.float32)
    return bgr(left), bgr(right), disp


def bgr(grey: np.ndarray) -> np.ndarray:
    """Grey float image -> BGR uint8 (rounded, clipped)."""
    return cv2.cvtColor(np.clip(np.rint(grey), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def step_pair(h=100, w=160, d_back=4, d_front=14, x0=70, x1=120, seed=1):
    """A fronto-parallel foreground strip ``x0 <= x < x1`` (left view) before a background plane.

    Returns left, right (BGR uint8), the exact left disparity and the mask of left pixels that
    are hidden in the right view (background just left of the strip).
    """
    back = texture(h, w + 64, seed)
    front = texture(h, w + 64, seed + 1)
    xs = np.arange(w)
    left = np.where((xs >= x0) & (xs < x1), front[:, :w], back[:, :w])
    # right view: the strip moves to x0 - d_front .. x1 - d_front, the background by d_back
    right = back[:, d_back:d_back + w].copy()
    cols = (xs >= x0 - d_front) & (xs < x1 - d_front)
    right[:, cols] = front[:, xs[cols] + d_front]
    disp = np.where((xs >= x0) & (xs < x1), d_front, d_back).astype(np.float32)
    disp = np.broadcast_to(disp, (h, w)).copy()
    # background left pixels whose right position x - d_back falls behind the strip
    hidden = (xs < x0) & (xs - d_back >= x0 - d_front)
    return bgr(left), bgr(right), disp, np.broadcast_to(hidden, (h, w))


def rotation(axis, deg):
    """3x3 rotation by ``deg`` degrees about ``axis``."""
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def plane_disparity(g: RectifiedGeometry, normal, dist_mm):
    """Exact left disparity of the plane n . X = dist_mm (rectified frame) at pixel centres."""
    rows, cols = np.mgrid[0:g.image_size[1], 0:g.image_size[0]]
    rays = np.stack([(cols - g.cx_px) / g.f_px, (rows - g.cy_px) / g.f_px,
                     np.ones(rows.shape)], axis=-1)
    z = dist_mm / (rays @ normal)  # Z of the ray (x, y, 1) * Z on the plane
    return g.f_px * g.baseline_mm / z - g.doffs_px


def tilted_plane(z_mm=1000.0):
    """``(n, dist)`` of the plane ``n . X = dist`` through (0, 0, z_mm), tilted 25 degrees."""
    n = rotation([1, 0.5, 0], 25) @ np.array([0.0, 0.0, 1.0])
    return n, z_mm * n[2]  # the plane through (0, 0, z_mm)


def textured_plane_pair(g: RectifiedGeometry, normal, dist_mm, seed=0):
    """Render a rectified pair of a textured plane (2x2 supersampled), BGR uint8."""
    rng = np.random.RandomState(seed)
    tex = cv2.GaussianBlur(rng.rand(1024, 1024).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    e1 = np.cross([0.0, 1.0, 0.0], normal)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    w, h = g.image_size
    views = []
    for centre_x, cx in ((0.0, g.cx_px), (g.baseline_mm, g.cx_right_px)):
        acc = np.zeros((h, w), np.float32)
        for dy in (-0.25, 0.25):
            for dx in (-0.25, 0.25):
                rows, cols = np.mgrid[0:h, 0:w]
                ray = np.stack([(cols + dx - cx) / g.f_px, (rows + dy - g.cy_px) / g.f_px,
                                np.ones((h, w))], axis=-1)
                o = np.array([centre_x, 0.0, 0.0])
                p = o + ray * ((dist_mm - o @ normal) / (ray @ normal))[..., None]
                u = (p @ e1 + 512).astype(np.float32)  # 1 mm per texel
                v = (p @ e2 + 512).astype(np.float32)
                acc += cv2.remap(tex, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP) / 4
        views.append(cv2.cvtColor(np.clip(acc + 0.5, 0, 255).astype(np.uint8),
                                  cv2.COLOR_GRAY2BGR))
    return views


# --- reference matchers ------------------------------------------------------------------------

def sgbm(left, right, min_disp, num_disp):
    """OpenCV SGBM (stand-in matcher): float32 disparity, inf where invalid."""
    m = cv2.StereoSGBM.create(minDisparity=min_disp, numDisparities=num_disp, blockSize=5,
                              P1=8 * 25, P2=32 * 25, uniquenessRatio=10, disp12MaxDiff=1,
                              mode=cv2.STEREO_SGBM_MODE_SGBM)
    d = m.compute(left, right).astype(np.float32) / 16.0
    d[d < min_disp] = np.inf
    return d


def matchers() -> dict:
    """``{name: fn(left, right, lo, hi) -> disparity}``: SGBM (baseline) and the ``window``
    method without and with its scanline fill (``window-scanfill``)."""
    from workflow.core.stereo_methods import METHODS

    def method(name):
        return lambda left, right, lo, hi: METHODS[name](left, right, lo, hi).disparity

    out = {"sgbm": lambda left, right, lo, hi: sgbm(left, right, lo, hi - lo)}
    out.update({name: method(name) for name in ("window", "window-scanfill") if name in METHODS})
    return out


def small_rig_yaml(width: int, height: int, fx: float, views: int) -> str:
    """A synthetic rig file (workflow.synth.rig format) small enough to render in seconds: the
    demo rig's distortion, rotation and baseline, focal length ``fx`` at ``width x height``."""
    w2, h2 = width / 2, height / 2
    left = (f"{{fx: {fx}, fy: {fx - 0.5}, cx: {w2 + 1.2}, cy: {h2 - 1.3}, "
            "dist: [-0.16, 0.09, 0.0006, -0.0004, -0.02]}")
    right = (f"{{fx: {fx - 2.0}, fy: {fx - 1.6}, cx: {w2 - 1.1}, cy: {h2 + 1.3}, "
             "dist: [-0.15, 0.08, -0.0003, 0.0005, -0.015]}")
    return (f"\nimage_size: [{width}, {height}]\nleft:  {left}\nright: {right}\n"
            "R_rodrigues_deg: [0.35, -1.1, 0.25]\nT_mm: [-110.0, 0.6, -1.2]\nnoise_sigma: 1.0\n"
            f"exposure: [1.0, 0.93]\nseed: 3\nsession: {{views: {views}}}\n")
