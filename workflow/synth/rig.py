"""The virtual stereo rig: ``rig.yaml`` (our format) and ``rig_true.yaml`` (cv2.FileStorage).

``rig.yaml``::

    image_size: [1024, 768]            # width, height (px), both cameras
    left:  {fx: 1000, fy: 1000, cx: 511.5, cy: 383.5, dist: [k1, k2, p1, p2, k3]}
    right: {fx: ..., ...}              # may differ slightly from the left camera
    R_rodrigues_deg: [rx, ry, rz]      # right-from-left rotation: Rodrigues vector, length in deg
    T_mm: [-110, 0, 0]                 # X_right = R @ X_left + T (mm)
    noise_sigma: 1.0                   # Gaussian sensor noise, grey levels of 255
    blur_sigma_px: 0.7                 # optical blur (Gaussian PSF sigma, px)
    exposure: [1.0, 0.92]              # linear gain of the left and right camera
    salt_pepper: 0.0                   # fraction of pixels set to 0 or 255
    supersample: 4                     # n x n samples on edge pixels
    seed: 7
    session: {views: 20, distance_mm: [480, 750], max_tilt_deg: 40}   # calibration views

Rodrigues vectors are given in degrees (the vector's length is the rotation angle in degrees),
because that is what a person can read; ``rig_true.yaml`` stores R as a 3x3 matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from .camera import Camera


@dataclass(frozen=True)
class SessionViews:
    """How the calibration views are laid out (see :mod:`workflow.synth.session`)."""

    views: int = 20
    distance_mm: tuple = (480.0, 750.0)
    max_tilt_deg: float = 40.0
    margin_mm: float = 30.0


@dataclass(frozen=True, eq=False)
class Rig:
    """True stereo rig. ``left``/``right`` are cameras at the left camera frame's origin /
    at ``X_right = R @ X_left + T``; poses are set per view with :meth:`cameras`."""

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple
    noise_sigma: float = 1.0
    blur_sigma_px: float = 0.0
    exposure: tuple = (1.0, 1.0)
    salt_pepper: float = 0.0
    supersample: int = 4
    seed: int = 0
    session: SessionViews = SessionViews()
    path: Path | None = None

    def cameras(self, R_world: np.ndarray | None = None, t_world: np.ndarray | None = None):
        """Left and right :class:`Camera` for a left-camera pose ``x_left = R_world @ x + t_world``
        (identity: the scene is given in the left camera frame)."""
        Rw = np.eye(3) if R_world is None else np.asarray(R_world, float)
        tw = np.zeros(3) if t_world is None else np.asarray(t_world, float)
        left = Camera(self.K1, self.D1, self.image_size, Rw, tw)
        right = Camera(self.K2, self.D2, self.image_size, self.R @ Rw, self.R @ tw + self.T)
        return left, right

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.T))


def rodrigues(vec_rad) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (radians), as cv2.Rodrigues."""
    v = np.asarray(vec_rad, dtype=np.float64)
    theta = np.linalg.norm(v)
    if theta < 1e-15:
        return np.eye(3)
    k = v / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _num_list(data, key, n, path):
    val = data.get(key)
    if not isinstance(val, (list, tuple)) or len(val) != n or not all(map(_finite, val)):
        raise ConfigError(f"{key} must be a list of {n} numbers (got {val!r}; finite ones)",
                          path=str(path), fix=f"write e.g. {key}: [{', '.join(['0'] * n)}]")
    return [float(x) for x in val]


def _num(data, key, default, path, *, lo: float | None = None, integer: bool = False):
    """A finite number (``>= lo``; a whole number with ``integer``), or ``default`` if absent."""
    val = data.get(key, default)
    ok = _finite(val) and (lo is None or val >= lo) and (not integer or float(val).is_integer())
    if not ok:
        what = "a whole number" if integer else "a finite number"
        raise ConfigError(f"{key} must be {what}" + (f" >= {lo}" if lo is not None else "")
                          + f" (got {val!r})", path=str(path), fix=f"write e.g. {key}: {default}")
    return int(val) if integer else float(val)


def _camera(data, side, path):
    cam = data.get(side)
    if not isinstance(cam, dict):
        raise ConfigError(f"{side}: missing camera block", path=str(path),
                          fix=f"add {side}: {{fx, fy, cx, cy, dist: [k1, k2, p1, p2, k3]}}")
    if not all(_finite(cam.get(k)) for k in ("fx", "fy", "cx", "cy")) or min(cam["fx"],
                                                                              cam["fy"]) <= 0:
        raise ConfigError(f"{side}: needs finite numbers fx, fy > 0, cx, cy (got {cam!r})",
                          path=str(path), fix="give focal lengths and principal point in pixels")
    fx, fy, cx, cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
    dist = _num_list(cam, "dist", 5, path) if "dist" in cam else [0.0] * 5
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), np.array(dist)


def load_rig(path: str | Path) -> Rig:
    """Read ``rig.yaml`` (see the module docstring); ConfigError on bad content."""
    from ..io.yaml_io import load_yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError("rig file not found", path=str(path),
                          fix="check the path (relative to the file that names it)")
    data, _ = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError("must be a mapping", path=str(path), fix="see docs/synthetic.md")
    known = {"image_size", "left", "right", "R_rodrigues_deg", "T_mm", "noise_sigma",
             "blur_sigma_px", "exposure", "salt_pepper", "supersample", "seed", "session"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r}", path=str(path),
                          fix="known keys: " + ", ".join(sorted(known)))
    w, h = _num_list(data, "image_size", 2, path)
    if min(w, h) < 16 or max(w, h) > 16384 or not (w.is_integer() and h.is_integer()):
        raise ConfigError(f"image_size must be two whole numbers of pixels, 16 to 16384 (got "
                          f"{data['image_size']!r})", path=str(path),
                          fix="write e.g. image_size: [1024, 768]")
    K1, D1 = _camera(data, "left", path)
    K2, D2 = _camera(data, "right", path)
    rvec = np.radians(_num_list(data, "R_rodrigues_deg", 3, path)) if "R_rodrigues_deg" in data \
        else np.zeros(3)
    T = np.array(_num_list(data, "T_mm", 3, path))
    exposure = tuple(_num_list(data, "exposure", 2, path)) if "exposure" in data else (1.0, 1.0)
    sv = data.get("session") or {}
    if not isinstance(sv, dict):
        raise ConfigError("session must be a mapping", path=str(path),
                          fix="write session: {views: 20}")
    session = SessionViews(
        views=_num(sv, "views", 20, path, integer=True),
        distance_mm=tuple(_num_list(sv, "distance_mm", 2, path)) if "distance_mm" in sv
        else SessionViews.distance_mm,
        max_tilt_deg=_num(sv, "max_tilt_deg", SessionViews.max_tilt_deg, path, lo=0.0),
        margin_mm=_num(sv, "margin_mm", SessionViews.margin_mm, path, lo=0.0))
    if not 0 < session.distance_mm[0] <= session.distance_mm[1]:
        raise ConfigError(f"session.distance_mm must be [near, far] with 0 < near <= far (got "
                          f"{list(session.distance_mm)})", path=str(path),
                          fix="write e.g. distance_mm: [480, 750]")
    if session.views < 3:
        raise ConfigError(f"session.views must be >= 3 (got {session.views})", path=str(path),
                          fix="use about 20 views")
    rig = Rig(K1, D1, K2, D2, rodrigues(rvec), T, (int(w), int(h)),
              noise_sigma=_num(data, "noise_sigma", 1.0, path, lo=0.0),
              blur_sigma_px=_num(data, "blur_sigma_px", 0.0, path, lo=0.0), exposure=exposure,
              salt_pepper=_num(data, "salt_pepper", 0.0, path, lo=0.0),
              supersample=_num(data, "supersample", 4, path, lo=1, integer=True),
              seed=_num(data, "seed", 0, path, lo=0, integer=True),
              session=session, path=path)
    if rig.baseline_mm <= 0:
        raise ConfigError("T_mm must not be zero", path=str(path), fix="give the baseline, e.g. "
                          "T_mm: [-110, 0, 0]")
    return rig


def rig_true_text(rig: Rig) -> str:
    """``rig_true.yaml`` content in cv2.FileStorage YAML (K1 D1 K2 D2 R T image_size); written
    by OpenCV itself so that readers parse it exactly as a calibration output."""
    import cv2

    fs = cv2.FileStorage("rig_true.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("K1", rig.K1)
    fs.write("D1", rig.D1.reshape(1, 5))
    fs.write("K2", rig.K2)
    fs.write("D2", rig.D2.reshape(1, 5))
    fs.write("R", rig.R)
    fs.write("T", rig.T.reshape(3, 1))
    fs.write("image_size", np.array(rig.image_size, dtype=np.int32).reshape(1, 2))
    return fs.releaseAndGetString()


def write_rig_true(path: str | Path, rig: Rig) -> Path:
    """Write :func:`rig_true_text` atomically."""
    from ..io.atomic import atomic_write_text

    return atomic_write_text(path, rig_true_text(rig))
