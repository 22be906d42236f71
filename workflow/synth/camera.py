"""A pinhole camera with OpenCV's 5-coefficient distortion, and its exact inverse for ray casting.

Convention (OpenCV): pixel (u, v) has its centre at integer coordinates; a sample at pixel offset
(du, dv) in (-0.5, 0.5) lies inside that pixel. ``u = fx * x_d + cx`` where ``(x_d, y_d)`` is the
distorted normalised point of the camera-frame point ``(X/Z, Y/Z)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np


def distort(x: np.ndarray, y: np.ndarray, dist) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's radial-tangential model (k1, k2, p1, p2, k3) on normalised coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def undistort(xd: np.ndarray, yd: np.ndarray, dist, iterations: int = 30, tol: float = 1e-13,
              x0: np.ndarray | None = None, y0: np.ndarray | None = None):
    """Invert :func:`distort` by Newton's method (analytic Jacobian) to ``tol`` (normalised).

    ``tol`` = 1e-13 is ~1e-10 px at f = 1000 px; convergence is quadratic, typically 4-6
    iterations from ``(x0, y0) = (xd, yd)`` (the default start) for moderate distortion, 2-3
    from a nearby solution.
    """
    k1, k2, p1, p2, k3 = dist
    x = xd.copy() if x0 is None else np.array(x0, dtype=np.float64)
    y = yd.copy() if y0 is None else np.array(y0, dtype=np.float64)
    for _ in range(iterations):
        fx_, fy_ = distort(x, y, dist)
        ex, ey = fx_ - xd, fy_ - yd
        if max(np.abs(ex).max(initial=0), np.abs(ey).max(initial=0)) < tol:
            break
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dr = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))  # d radial / d(x) = dr * x
        a = radial + x * x * dr + 2 * p1 * y + 6 * p2 * x
        b = x * y * dr + 2 * p1 * x + 2 * p2 * y
        c = x * y * dr + 2 * p1 * x + 2 * p2 * y
        d = radial + y * y * dr + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * c
        x = x - (d * ex - b * ey) / det
        y = y - (-c * ex + a * ey) / det
    return x, y


@dataclass(frozen=True, eq=False)
class Camera:
    """Intrinsics ``K`` (3x3), distortion ``dist`` (k1 k2 p1 p2 k3), ``size`` = (width, height) px,
    and pose ``x_cam = R @ x_scene + t`` (mm)."""

    K: np.ndarray
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    size: tuple = (640, 480)
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64))
        object.__setattr__(self, "dist", tuple(float(v) for v in np.ravel(self.dist)[:5]))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).ravel())
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))

    @property
    def center(self) -> np.ndarray:
        """Optical centre in the scene frame."""
        return -self.R.T @ self.t

    def with_pose(self, R, t) -> "Camera":
        return Camera(self.K, self.dist, self.size, R, t)

    def normalised(self, u: np.ndarray, v: np.ndarray, x0: np.ndarray | None = None,
                   y0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates (x, y) = (X/Z, Y/Z) of pixel positions (u, v);
        ``x0, y0``: optional start values for the Newton iteration (e.g. a neighbour's)."""
        K = self.K
        yd = (v - K[1, 2]) / K[1, 1]
        xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
        if not any(self.dist):
            return xd, yd
        return undistort(xd, yd, self.dist, x0=x0, y0=y0)

    def rays(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Scene-frame ray directions (N, 3) with camera-frame z = 1 (so ray t = depth Z)."""
        R = self.R  # scene direction = R.T @ (x, y, 1)
        return x[:, None] * R[0] + y[:, None] * R[1] + R[2]

    def project(self, X: np.ndarray) -> np.ndarray:
        """Pixel positions (N, 2) of scene points (N, 3) (same model as cv2.projectPoints)."""
        Xc = np.asarray(X, dtype=np.float64) @ self.R.T + self.t
        x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
        xd, yd = distort(x, y, self.dist) if any(self.dist) else (x, y)
        K = self.K
        return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], 1)


@lru_cache(maxsize=4)
def _pixel_grid_cached(key: bytes, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    K_dist = np.frombuffer(key, dtype=np.float64)
    cam = Camera(K_dist[:9].reshape(3, 3), tuple(K_dist[9:]), (w, h))
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = cam.normalised(u.ravel(), v.ravel())
    x.setflags(write=False)
    y.setflags(write=False)
    return x.reshape(h, w), y.reshape(h, w)


def pixel_grid(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates of every pixel centre (H x W each); cached per
    intrinsics, since all views of one camera share them."""
    key = np.concatenate([cam.K.ravel(), np.asarray(cam.dist, dtype=np.float64)]).tobytes()
    return _pixel_grid_cached(key, *cam.size)
