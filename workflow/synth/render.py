"""Ray-cast rendering with adaptive supersampling, and the sensor model (gain, gamma, noise).

Algorithm
---------
1. One ray through every pixel centre (cached undistorted grid per camera), first hit over all
   primitives, Lambert + ambient shading with hard shadows from one directional light. This
   gives the truth maps exactly at pixel centres: depth Z (mm along the optical axis) and the
   primitive index.
2. Pixels whose primitive/face differs from any 8-neighbour, or whose gamma-encoded value differs
   from a neighbour by more than ``edge_threshold``, are re-rendered with ``n x n`` stratified
   samples (:func:`sample_offsets`; a box filter over the pixel's footprint) and replaced by
   their mean. Any straight edge that crosses a pixel separates its centre from at
   least one 8-neighbour's centre, so every edge pixel is refined; smooth regions keep the single
   centre sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.workers import parallel_map
from .camera import Camera, pixel_grid
from .primitives import Scene

GAMMA = 2.2
SHADOW_OFFSET_MM = 1e-3  # shadow rays start this far off the surface (avoids self-shadowing)


@dataclass
class View:
    """One rendered view: linear radiance (H x W x 3, RGB), depth Z (mm, inf = background) and
    primitive index (int32, -1 = background) at pixel centres."""

    radiance: np.ndarray
    depth: np.ndarray
    primitive: np.ndarray
    names: list[str]


def _candidates(prim, o: np.ndarray, d: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Indices of rays from one origin ``o`` (1, 3) along ``d`` (``dd`` = |d|^2) that pass
    through the primitive's bounding sphere (a cheap cull)."""
    c, r = prim.bound
    if len(o) == 1:
        oc = c - o[0]
        proj = d @ oc
        lim = oc @ oc - r * r
        if lim <= 0:  # origin inside the bound
            return np.arange(len(d))
        return np.flatnonzero((proj > 0) & (proj * proj >= lim * dd))


def cast(scene: Scene, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First hit of rays ``o + t d`` from one origin ``o`` (1, 3): (t, primitive index),
    ``inf``/-1 on a miss."""
    best = np.full(len(d), np.inf)
    idx = np.full(len(d), -1, dtype=np.int32)
    dd = np.einsum("ij,ij->i", d, d)
    for k, prim in enumerate(scene.primitives):
        cand = _candidates(prim, o, d, dd)
        if not len(cand):
            continue
        t = prim.hit_t(o, d[cand])
        closer = t < best[cand]
        best[cand[closer]] = t[closer]
        idx[cand[closer]] = k
    return best, idx


def _occluded(scene: Scene, o: np.ndarray, L: np.ndarray, skip: int) -> np.ndarray:
    """Whether rays from points ``o`` (N, 3) towards the unit light direction ``L`` hit any
    primitive but ``skip`` (all primitives are convex or planar, so none shadows itself where
    it faces the light). Culling works in a frame (e1, e2, L): a ray can only hit a primitive
    whose bounding sphere's shadow cylinder contains the point."""
    e1 = np.cross(L, [1.0, 0, 0] if abs(L[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(L, e1)
    a, b, h = o @ e1, o @ e2, o @ L
    hit = np.zeros(len(o), dtype=bool)
    for k, prim in enumerate(scene.primitives):
        if k == skip:
            continue
        c, r = prim.bound
        cand = np.flatnonzero(~hit & (h < c @ L + r) & ((a - c @ e1) ** 2 + (b - c @ e2) ** 2
                                                        <= r * r))
        if len(cand):
            hit[cand] = np.isfinite(prim.hit_t(o[cand], L[None, :]))
    return hit


def shade(scene: Scene, o: np.ndarray, d: np.ndarray, t: np.ndarray, idx: np.ndarray):
    """Radiance (N, 3) and an edge key (primitive * 8 + face) for rays with hits (t, idx)."""
    n = len(t)
    rad = np.empty((n, 3))
    rad[:] = scene.background
    key = np.full(n, -1, dtype=np.int64)
    light = scene.light
    L = light.unit
    o = np.atleast_2d(o)
    d = np.broadcast_to(np.atleast_2d(d), (n, 3))
    counts = np.bincount(idx[idx >= 0], minlength=len(scene.primitives))
    for k in np.flatnonzero(counts):
        sel = np.flatnonzero(idx == k)
        ds = d[sel]
        ps = (o if len(o) == 1 else o[sel]) + t[sel, None] * ds
        normal, albedo, sub = scene.primitives[k].surface(ps, ds)
        flip = np.einsum("ij,ij->i", normal, ds) > 0  # two-sided: face the viewer
        normal = np.where(flip[:, None], -normal, normal)
        lam = np.clip(normal @ L, 0.0, None)
        if light.shadows:
            lit = np.flatnonzero(lam > 0)
            if len(lit):
                start = ps[lit] + SHADOW_OFFSET_MM * normal[lit]
                lam[lit[_occluded(scene, start, L, k)]] = 0.0
        rad[sel] = albedo * (light.ambient + light.diffuse * lam)[:, None]
        key[sel] = k * 8 + sub
    return rad, key


def encode(radiance: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """Linear radiance to display values in [0, 1] (exposure gain, then gamma 1/2.2)."""
    return np.clip(radiance * gain, 0.0, 1.0) ** (1.0 / GAMMA)


def _edge_mask(key: np.ndarray, value: np.ndarray, threshold: float) -> np.ndarray:
    h, w = key.shape
    kp = np.pad(key, 1, mode="edge")
    vp = np.pad(value, 1, mode="edge")
    mask = np.zeros((h, w), dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            kn = kp[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            vn = vp[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
            mask |= (kn != key) | (np.abs(vn - value) > threshold)
    return mask


def sample_offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n x n sub-pixel sample offsets in (-0.5, 0.5), mean 0: one per cell of an n x n grid and
    also one per row and per column of an n^2 x n^2 grid ("n-rooks", the canonical
    multi-jittered pattern without jitter). A regular grid would give an axis-aligned edge only
    n coverage levels (edge positions quantised to 1/n px); this pattern gives n^2."""
    i, j = [a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n))]
    return (i + (j + 0.5) / n) / n - 0.5, (j + (i + 0.5) / n) / n - 0.5


def render_view(scene: Scene, cam: Camera, *, supersample: int = 4, edge_threshold: float = 0.08,
                chunk: int = 1 << 17) -> View:
    """Render ``scene`` through ``cam`` (see the module docstring).

    Parameters
    ----------
    supersample : n, the edge pixels get n x n samples (1 disables refinement).
    edge_threshold : difference of gamma-encoded values (0..1, max over RGB) between neighbours
        that triggers refinement (0.08 ~ 20 grey levels: texture detail below it is
        point-sampled, all geometric and strong texture edges are box-filtered).
    chunk : rays per batch (bounds memory: ~1 kB per ray over all temporaries).
    """
    w, h = cam.size
    gx, gy = pixel_grid(cam)
    gx, gy = gx.ravel(), gy.ravel()
    o = cam.center[None, :]
    n = w * h
    rad = np.empty((n, 3))
    depth = np.empty(n)
    prim = np.empty(n, dtype=np.int32)
    key = np.empty(n, dtype=np.int64)
    for s in range(0, n, chunk):
        d = cam.rays(gx[s:s + chunk], gy[s:s + chunk])
        t, idx = cast(scene, o, d)
        rad[s:s + chunk], key[s:s + chunk] = shade(scene, o, d, t, idx)
        depth[s:s + chunk] = t
        prim[s:s + chunk] = idx
    rad = rad.reshape(h, w, 3)
    if supersample > 1:
        value = encode(rad.astype(np.float32)).max(axis=2)
        ys, xs = np.nonzero(_edge_mask(key.reshape(h, w).astype(np.int32), value, edge_threshold))
        ox, oy = sample_offsets(supersample)
        m = len(ox)
        acc = np.zeros((len(ys), 3))
        per = max(1, chunk // m)
        for s in range(0, len(ys), per):
            py = (ys[s:s + per, None] + oy[None, :]).ravel()
            px = (xs[s:s + per, None] + ox[None, :]).ravel()
            x, y = cam.normalised(px, py, np.repeat(gx[ys[s:s + per] * w + xs[s:s + per]], m),
                                  np.repeat(gy[ys[s:s + per] * w + xs[s:s + per]], m))
            d = cam.rays(x, y)
            t, idx = cast(scene, o, d)
            r, _ = shade(scene, o, d, t, idx)
            acc[s:s + per] = r.reshape(-1, m, 3).mean(axis=1)
        rad[ys, xs] = acc
    return View(rad, depth.reshape(h, w), prim.reshape(h, w), scene.names())


def to_image(radiance: np.ndarray, *, gain: float = 1.0, noise_sigma: float = 0.0,
             salt_pepper: float = 0.0, seed: int | list = 0, blur_sigma: float = 0.0) -> np.ndarray:
    """Camera model: optical blur (Gaussian PSF, ``blur_sigma`` px, on linear radiance, so a
    symmetric PSF moves no edge or corner), gain (exposure), gamma, Gaussian noise (sigma in
    grey levels of 255), rounding, and a fraction ``salt_pepper`` of pixels set to 0 or 255.
    Returns uint8 BGR."""
    import cv2

    rng = np.random.default_rng(seed)
    rad = radiance.astype(np.float32)
    if blur_sigma > 0:
        rad = cv2.GaussianBlur(rad, (0, 0), blur_sigma)
    img = encode(rad, gain) * np.float32(255.0)
    if noise_sigma > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if salt_pepper > 0:
        hit = rng.random(img.shape[:2]) < salt_pepper
        img[hit] = np.where(rng.random(int(hit.sum())) < 0.5, 0, 255)[:, None].astype(np.uint8)
    return np.ascontiguousarray(img[:, :, ::-1])


def write_png(path, img: np.ndarray):
    """Write a PNG atomically with fast settings (zlib level 1, Huffman coding only: sensor
    noise does not compress, level 3 takes 3x longer for 10 % smaller files); deterministic
    bytes."""
    import cv2

    from ..io.atomic import atomic_write_bytes

    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                                         cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY])
    if not ok:
        raise ValueError(f"could not encode {path}")
    return atomic_write_bytes(path, buf.tobytes())


def prepare(cameras) -> None:
    """Work every view of these cameras shares, done once before :func:`parallel_map` forks
    (the workers inherit it instead of each redoing it): the undistorted pixel grids and the
    compiled noise kernel of the procedural textures."""
    from .textures import value_noise

    for cam in cameras:
        pixel_grid(cam)
    value_noise(np.zeros((1, 2)))


__all__ = ["View", "cast", "shade", "encode", "render_view", "to_image", "write_png",
           "prepare", "parallel_map"]
