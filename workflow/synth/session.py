"""Synthetic calibration session: checkerboard views rendered through the true rig.

``session.yaml`` (read by the calibration stage) names the board and, with ``synthetic: rig.yaml``,
asks for its images to be rendered on first use by :func:`ensure_session_images`.

Board model: a rectangle of ``(nx + 1) x (ny + 1)`` squares plus a white margin of
``margin_mm`` on every side, printed with :class:`~workflow.synth.textures.Checkerboard`. Board
frame (as cv2.calibrateCamera's object points): origin at the first inner corner, x along the
``nx`` corners of a row, y along the ``ny`` rows, z = 0 on the board.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from ..io.atomic import DIR_MODE
from ..io.locks import locked
from . import RENDER_VERSION
from .primitives import Light, Rect, Scene
from .render import parallel_map, prepare
from .rig import Rig, load_rig, rig_true_text
from .textures import Checkerboard, Noise


@dataclass(frozen=True)
class Board:
    inner_corners: tuple = (9, 6)
    square_mm: float = 25.0
    margin_mm: float = 30.0

    @property
    def size_mm(self) -> tuple:
        nx, ny = self.inner_corners
        return ((nx + 1) * self.square_mm + 2 * self.margin_mm,
                (ny + 1) * self.square_mm + 2 * self.margin_mm)

    def object_points(self) -> np.ndarray:
        """Inner corners in the board frame, row by row (as cv2 detectors order them)."""
        nx, ny = self.inner_corners
        j, i = np.mgrid[0:ny, 0:nx]
        return np.stack([i.ravel(), j.ravel(), np.zeros(nx * ny)], 1) * self.square_mm


def _rot(axis: int, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def board_rect(board: Board, R: np.ndarray, center: np.ndarray) -> Rect:
    """The printed board as a :class:`Rect` with board axes ``R[:, 0]``, ``R[:, 1]``."""
    return Rect(center, R[:, 0], R[:, 1], board.size_mm, Checkerboard(board.inner_corners,
                                                                     board.square_mm), "board")


def board_poses(rig: Rig, board: Board) -> list[tuple[np.ndarray, np.ndarray]]:
    """Deterministic board poses ``(R, t)``: board frame -> left camera (``x_cam = R x + t``).

    View k aims the board centre at a point of a 3 x 3 grid over the image (jittered, cycling),
    at a distance drawn from ``session.distance_mm``, tilted by up to ``max_tilt_deg`` about a
    direction that turns by the golden angle from view to view, rolled by up to 20 deg. A pose
    is kept only if the whole board (margin included) is at least 12 px inside both images.
    """
    sv = rig.session
    rng = np.random.default_rng([rig.seed, 1])
    left, right = rig.cameras()
    w, h = rig.image_size
    nx, ny = board.inner_corners
    grid = [(gx, gy) for gy in (-1, 0, 1) for gx in (-1, 0, 1)]
    half = np.array(board.size_mm) / 2
    outline = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * [*half, 0]
    first = np.array([-(nx - 1) / 2, -(ny - 1) / 2, 0.0]) * board.square_mm  # first corner
    poses = []
    for k in range(sv.views):
        gx, gy = grid[k % 9]
        for attempt in range(400):
            shrink = 1.0 - attempt / 400.0
            target = np.array([w / 2 + shrink * (0.27 * gx * w + rng.uniform(-0.06, 0.06) * w),
                               h / 2 + shrink * (0.25 * gy * h + rng.uniform(-0.06, 0.06) * h)])
            z = rng.uniform(*sv.distance_mm) + attempt * 1.0
            tilt = sv.max_tilt_deg * (0.3 + 0.7 * rng.random()) if k % 5 else 8 * rng.random()
            phi = k * 137.508 + rng.uniform(-20, 20)
            R = _rot(2, phi) @ _rot(0, tilt) @ _rot(2, -phi) @ _rot(2, rng.uniform(-20, 20))
            x, y = left.normalised(target[:1], target[1:])
            center = z * np.array([x[0], y[0], 1.0])
            pts = outline @ R.T + center
            ok = all(np.all(cam.project(pts) >= 12) & np.all(cam.project(pts) < [w - 12, h - 12])
                     and np.all(pts @ cam.R.T[:, 2] + cam.t[2] > 0) for cam in (left, right))
            if ok:
                break
        else:
            raise ConfigError(f"no board pose fits view {k + 1} in both images", path=str(rig.path),
                              fix="increase session.distance_mm or reduce session.max_tilt_deg")
        poses.append((R, center + R @ first))
    return poses


def session_scene(board: Board, R: np.ndarray, t: np.ndarray, seed: int) -> Scene:
    """Board at pose (R, t) (board frame -> left camera) in front of a grey wall at 1.6 m
    (smooth blotches only: no fine texture to detect false corners in, and cheap)."""
    nx, ny = board.inner_corners
    center = t + R @ (np.array([(nx - 1) / 2, (ny - 1) / 2, 0.0]) * board.square_mm)
    wall = Rect.facing([0, 0, 1600.0], [0, 0, -1], (5000, 4000),
                       Noise((0.15, 0.15, 0.16), (0.27, 0.26, 0.25), 150.0, 2, seed), name="wall")
    return Scene([board_rect(board, R, center), wall],
                 Light((-0.35, -0.55, -1.0), ambient=0.4, diffuse=0.7))


def read_session(session_dir: Path) -> tuple[dict, Board]:
    """``session.yaml`` as a dict, and its board (defaults 9 x 6 inner corners, 25 mm)."""
    from ..io.yaml_io import load_yaml

    path = session_dir / "session.yaml"
    if not path.is_file():
        raise ConfigError("session.yaml not found", path=str(path),
                          fix="create it with board: {inner_corners: [9, 6], square_mm: 25.0}")
    data = load_yaml(path)[0] or {}
    b = data.get("board") or {}
    try:
        board = Board(tuple(int(v) for v in b.get("inner_corners", (9, 6))),
                      float(b.get("square_mm", 25.0)))
    except (TypeError, ValueError):
        raise ConfigError(f"board: bad inner_corners/square_mm (got {b!r})", path=str(path),
                          fix="write board: {inner_corners: [9, 6], square_mm: 25.0}") from None
    return data, board


def _stamp(rig_path: Path, board: Board) -> str:
    h = hashlib.sha256(rig_path.read_bytes())
    h.update(repr((board, RENDER_VERSION)).encode())
    return h.hexdigest()


def _render_board_view(rig: Rig, board: Board, k: int, R: np.ndarray, t: np.ndarray,
                       out_dir: Path) -> dict:
    import cv2

    from .render import render_view, to_image, write_png

    scene = session_scene(board, R, t, rig.seed)
    rec = {"view": k}
    for side, cam, gain in zip(("left", "right"), rig.cameras(), rig.exposure):
        view = render_view(scene, cam, supersample=rig.supersample)
        img = to_image(view.radiance, gain=gain, noise_sigma=rig.noise_sigma,
                       salt_pepper=rig.salt_pepper, seed=[rig.seed, k, side == "right"],
                       blur_sigma=rig.blur_sigma_px)
        write_png(out_dir / f"{side}_{k:02d}.png", img)
        Rc, tc = cam.R @ R, cam.R @ t + cam.t
        rec[side] = {"rvec": cv2.Rodrigues(Rc)[0].ravel().tolist(), "tvec": tc.tolist()}
    return rec


def render_session(rig: Rig, board: Board, out_dir: Path, progress=None,
                   workers: int | None = None) -> list[dict]:
    """Render all views into ``out_dir`` (left_XX.png, right_XX.png, XX from 01) with
    ``workers`` processes (default: up to 2, one per core); returns the true board pose of each
    view in both cameras (rvec in rad, tvec in mm, as cv2). Output does not depend on
    ``workers``: every view has its own noise seed."""
    poses = board_poses(rig, board)
    jobs = [(rig, board, k, R, t, out_dir) for k, (R, t) in enumerate(poses, start=1)]
    prepare(rig.cameras())
    return parallel_map(_render_board_view, jobs, workers, progress)


def ensure_session_images(session_dir: str | os.PathLike, progress=None) -> None:
    """Render a synthetic session's images if any is missing or stale (no-op otherwise).

    Acts only when ``session.yaml`` has ``synthetic: rig.yaml``. Writes ``images/left_XX.png``,
    ``images/right_XX.png``, ``images/board_poses.json`` (true board pose per view) and
    ``images/.stamp``, all at once: rendered into a temporary folder under ``work/`` and renamed
    into place while holding ``work/synth.lock``, so concurrent callers render once. Also writes
    ``rig_true.yaml`` beside ``session.yaml`` when its content differs.
    """
    session_dir = Path(session_dir)
    data, board = read_session(session_dir)
    if not data.get("synthetic"):
        return
    rig_path = (session_dir / str(data["synthetic"])).resolve()
    rig = load_rig(rig_path)
    board = Board(board.inner_corners, board.square_mm, rig.session.margin_mm)
    images = session_dir / "images"
    names = [f"{s}_{k:02d}.png" for k in range(1, rig.session.views + 1) for s in ("left", "right")]
    stamp = _stamp(rig_path, board)

    def complete() -> bool:
        st = images / ".stamp"
        return (st.is_file() and st.read_text() == stamp
                and all((images / n).is_file() for n in names))

    truth = session_dir / "rig_true.yaml"
    text = rig_true_text(rig)
    if complete() and truth.is_file() and truth.read_text() == text:
        return
    work = session_dir / "work"
    # the render pool forks while the lock is held: the workers do not inherit it (io.locks)
    with locked(work / "synth.lock", f"rendering the images of {session_dir}"):
        if not (truth.is_file() and truth.read_text() == text):
            from ..io.atomic import atomic_write_text
            atomic_write_text(truth, text)
        if complete():
            return
        if images.exists() and not (images / ".stamp").is_file() and any(images.iterdir()):
            raise ConfigError(f"{images} holds files that were not rendered here (no .stamp); "
                              "rendering would replace them", path=str(session_dir /
                                                                      "session.yaml"),
                              key="synthetic", fix="move them away, or remove 'synthetic:' "
                              "for a session of real photos")
        for left in [*work.glob("synth-images-*"), *work.glob("synth-old-*")]:
            shutil.rmtree(left, ignore_errors=True)  # of a killed render (made under this lock)
        tmp = Path(tempfile.mkdtemp(prefix="synth-images-", dir=work))
        os.chmod(tmp, DIR_MODE)  # mkdtemp's 0700 would hide the images from other users
        try:
            views = render_session(rig, board, tmp, progress)
            (tmp / "board_poses.json").write_text(json.dumps(
                {"board": {"inner_corners": list(board.inner_corners),
                           "square_mm": board.square_mm, "margin_mm": board.margin_mm},
                 "frame": "board frame -> camera frame (x_cam = R(rvec) x_board + tvec), mm",
                 "views": views}, indent=1) + "\n")
            (tmp / ".stamp").write_text(stamp)
            old = None
            if images.exists():
                old = Path(tempfile.mkdtemp(prefix="synth-old-", dir=work))
                os.replace(images, old / "images")
            os.replace(tmp, images)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
