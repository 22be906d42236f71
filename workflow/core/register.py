"""Register several rectified stereo captures into one metric frame with pycolmap (CPU).

Structure from motion (SIFT features, exhaustive matching, incremental mapping) runs over the
rectified left and right images of every capture. Each capture is one *frame* of a COLMAP
*rig* whose two sensors are the rectified cameras: the left one is the reference sensor, the
right one sits at ``right_from_left = [I | (-B, 0, 0)]`` (rectified cameras differ only by the
baseline ``B`` along x). The mapper keeps the rig and the intrinsics fixed
(``ba_refine_sensor_from_rig = ba_refine_focal_length = ba_refine_principal_point = False``),
so the baseline in mm fixes the scale and the model comes out metric, in mm.

Frames
------
``sfm``: the arbitrary world frame of the COLMAP model (mm). The *common frame* of the result is
the original (unrectified) left camera frame of the reference capture (the first capture, in the
given order, that registered): x right, y down, z forward, mm. For a capture ``k`` the result
holds ``common_from_rect`` (4x4), mapping points of its left *rectified* camera frame (the frame
of ``triangulate``'s points) into the common frame.

Pixel convention
----------------
OpenCV puts the centre of the top-left pixel at (0, 0), COLMAP at (0.5, 0.5); the only
conversion is :func:`colmap_pinhole_params`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import RectifiedGeometry

LEFT, RIGHT = "left", "right"


@dataclass(frozen=True)
class StereoCapture:
    """One rectified stereo capture: image files and its ``stereo.yaml`` geometry."""

    name: str
    left: Path
    right: Path
    geometry: RectifiedGeometry


@dataclass(frozen=True)
class RegisterOptions:
    """Options of :func:`register_captures` (see the ``register`` stage for their meaning)."""

    max_features: int = 8192
    max_ratio: float = 0.8
    min_num_matches: int = 15
    init_min_num_inliers: int = 100
    abs_pose_min_num_inliers: int = 30
    seed: int = 0
    num_threads: int = 1


@dataclass
class CaptureRegistration:
    """Registration result of one capture.

    Attributes
    ----------
    name : capture name.
    registered : whether both views of the capture are in the model.
    common_from_rect : (4, 4) float64 or None
        Left rectified camera frame -> common frame (mm).
    reprojection_error_px : mean reprojection error of this capture's observations, px.
    num_observations : 2-D observations of 3-D points in both views.
    baseline_model_mm : distance of the left and right optical centres in the model, mm.
    baseline_check_mm : the right view re-posed on its own (PnP, against 3-D points that other
        captures also see), its distance to the left centre, mm; an independent check of the
        model scale (None when too few such points).
    """

    name: str
    registered: bool
    common_from_rect: np.ndarray | None = None
    reprojection_error_px: float | None = None
    num_observations: int = 0
    baseline_model_mm: float | None = None
    baseline_check_mm: float | None = None


@dataclass
class Registration:
    """Result of :func:`register_captures`.

    Attributes
    ----------
    captures : per capture, in the order given.
    reference : name of the capture whose original left camera frame is the common frame.
    points_mm : (N, 3) float64 sparse 3-D points in the common frame.
    colors : (N, 3) uint8 their RGB colours.
    reprojection_error_px : mean over all observations of the model, px.
    model : the pycolmap.Reconstruction (in the sfm frame), or None.
    """

    captures: list[CaptureRegistration]
    reference: str | None
    points_mm: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    reprojection_error_px: float | None = None
    model: object = None

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.captures if not c.registered]


def colmap_pinhole_params(f_px: float, cx_px: float, cy_px: float) -> list[float]:
    """COLMAP ``PINHOLE`` parameters ``[fx, fy, cx, cy]`` of an OpenCV pinhole camera.

    OpenCV's pixel centres are at integer coordinates, COLMAP's at integer + 0.5, so the
    principal point moves by half a pixel.

    >>> colmap_pinhole_params(800.0, 399.5, 299.5)
    [800.0, 800.0, 400.0, 300.0]
    """
    return [float(f_px), float(f_px), float(cx_px) + 0.5, float(cy_px) + 0.5]


def _image_name(group: int, side: str, capture: str) -> str:
    return f"rig{group}/{side}/{capture}.png"


def _geometry_groups(captures: list[StereoCapture]) -> list[int]:
    """Index of the rig of each capture: captures with equal rectified geometry share one."""
    keys, groups = [], []
    for cap in captures:
        g = cap.geometry
        key = tuple(np.round([g.f_px, g.cx_px, g.cy_px, g.cx_right_px, g.baseline_mm], 6)) + \
            tuple(g.image_size)
        if key not in keys:
            keys.append(key)
        groups.append(keys.index(key))
    return groups


def _write_masks(captures, groups, mask_dir: Path, border_px: int = 6) -> None:
    """COLMAP feature masks: rectification leaves black, empty borders whose outline would give
    features at the same pixels in every capture; they are masked out (0 = no features)."""
    import cv2

    from ..io.images import read_image, write_image

    kernel = np.ones((2 * border_px + 1, 2 * border_px + 1), np.uint8)
    for cap, gi in zip(captures, groups):
        for side, src in ((LEFT, cap.left), (RIGHT, cap.right)):
            valid = (read_image(src).max(axis=2) > 0).astype(np.uint8) * 255
            write_image(mask_dir / (_image_name(gi, side, cap.name) + ".png"),
                        cv2.erode(valid, kernel))


def _rig_configs(captures, groups):
    import pycolmap

    configs = []
    for gi in sorted(set(groups)):
        g = captures[groups.index(gi)].geometry
        w, h = g.image_size

        def camera(cx):
            cam = pycolmap.Camera(model="PINHOLE", width=w, height=h,
                                  params=colmap_pinhole_params(g.f_px, cx, g.cy_px))
            cam.has_prior_focal_length = True
            return cam

        right_from_left = pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([-g.baseline_mm, 0, 0]))
        configs.append(pycolmap.RigConfig(cameras=[
            pycolmap.RigConfigCamera(ref_sensor=True, image_prefix=f"rig{gi}/{LEFT}/",
                                     camera=camera(g.cx_px)),
            pycolmap.RigConfigCamera(image_prefix=f"rig{gi}/{RIGHT}/", camera=camera(g.cx_right_px),
                                     cam_from_rig=right_from_left)]))
    return configs


def _pipeline_options(opt: RegisterOptions):
    import pycolmap

    o = pycolmap.IncrementalPipelineOptions()
    # Calibrated, ideal pinhole cameras on a calibrated rig: nothing of them is refined, so the
    # baseline (mm) fixes the scale of the model.
    o.ba_refine_focal_length = False
    o.ba_refine_principal_point = False
    o.ba_refine_extra_params = False
    o.ba_refine_sensor_from_rig = False
    o.mapper.abs_pose_refine_focal_length = False
    o.mapper.abs_pose_refine_extra_params = False
    o.min_num_matches = opt.min_num_matches
    o.mapper.init_min_num_inliers = opt.init_min_num_inliers
    o.mapper.abs_pose_min_num_inliers = opt.abs_pose_min_num_inliers
    o.min_model_size = 2  # one stereo frame is already a metric model
    o.random_seed = opt.seed
    o.num_threads = opt.num_threads
    return o


def _rigid(m34: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :] = m34
    return T


def _observations(rec, image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xy (N,2) COLMAP px, xyz (N,3) sfm mm, point ids (N,)) of an image's 3-D observations."""
    pts = [p for p in image.points2D if p.has_point3D()]
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64)
    xy = np.array([p.xy for p in pts], dtype=np.float64)
    ids = np.array([p.point3D_id for p in pts], dtype=np.int64)
    xyz = np.array([rec.points3D[i].xyz for i in ids], dtype=np.float64)
    return xy, xyz, ids


def _project(camera_params, cam_from_world: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy = camera_params
    pc = xyz @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    return np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], axis=1)


def _baseline_check(rec, left, right, frame_image_ids: set[int]) -> float | None:
    """Re-pose the right view with PnP on points other captures also see; its baseline, mm."""
    import pycolmap

    xy, xyz, ids = _observations(rec, right)
    keep = [any(el.image_id not in frame_image_ids for el in rec.points3D[i].track.elements)
            for i in ids]
    keep = np.array(keep, dtype=bool)
    if keep.sum() < 12:
        return None
    est = pycolmap.estimate_and_refine_absolute_pose(xy[keep], xyz[keep], right.camera)
    if est is None:
        return None
    cam_from_world = _rigid(est["cam_from_world"].matrix())
    centre = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    return float(np.linalg.norm(centre - left.projection_center()))


def register_captures(captures: list[StereoCapture], workspace: str | os.PathLike,
                      options: RegisterOptions | None = None) -> Registration:
    """Register rectified stereo captures into one metric frame.

    Parameters
    ----------
    captures : the captures (at least one); rectified images and their geometry.
    workspace : an empty folder for the COLMAP database, image links and models (can be removed
        afterwards).
    options : feature, matching and mapping options.

    Returns
    -------
    Registration
        Poses of the captures that registered (the largest model), ``registered=False`` for the
        others.
    """
    import pycolmap

    opt = options or RegisterOptions()
    ws = Path(workspace)
    image_dir = ws / "images"
    groups = _geometry_groups(captures)
    for cap, gi in zip(captures, groups):
        for side, src in ((LEFT, cap.left), (RIGHT, cap.right)):
            dst = image_dir / _image_name(gi, side, cap.name)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(Path(src).resolve())
    _write_masks(captures, groups, ws / "masks")
    db_path = ws / "database.db"
    pycolmap.set_random_seed(opt.seed)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = opt.num_threads
    extraction.sift.max_num_features = opt.max_features
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.mask_path = str(ws / "masks")
    pycolmap.extract_features(db_path, image_dir, camera_mode=pycolmap.CameraMode.PER_FOLDER,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    db = pycolmap.Database.open(db_path)
    try:
        pycolmap.apply_rig_config(_rig_configs(captures, groups), db)
    finally:
        db.close()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = opt.num_threads
    matching.sift.max_ratio = opt.max_ratio
    pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
    models_dir = ws / "sparse"
    models_dir.mkdir(exist_ok=True)
    models = pycolmap.incremental_mapping(db_path, image_dir, models_dir,
                                          options=_pipeline_options(opt))
    rec = max(models.values(), key=lambda r: (r.num_reg_frames(), r.num_points3D()), default=None)
    return _collect(captures, groups, rec)


def _collect(captures, groups, rec) -> Registration:
    """Turn the chosen reconstruction into per-capture results in the common frame."""
    by_name = {}
    if rec is not None:
        by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    results, sfm_from_rect = [], {}
    for cap, gi in zip(captures, groups):
        left = by_name.get(_image_name(gi, LEFT, cap.name))
        right = by_name.get(_image_name(gi, RIGHT, cap.name))
        if left is None or right is None:
            results.append(CaptureRegistration(cap.name, registered=False))
            continue
        errs, n_obs = [], 0
        for im in (left, right):
            xy, xyz, _ = _observations(rec, im)
            if len(xy):
                proj = _project(im.camera.params, _rigid(im.cam_from_world().matrix()), xyz)
                errs.append(np.linalg.norm(proj - xy, axis=1))
            n_obs += len(xy)
        err = np.concatenate(errs) if errs else np.zeros(0)
        frame_ids = {left.image_id, right.image_id}
        sfm_from_rect[cap.name] = np.linalg.inv(_rigid(left.cam_from_world().matrix()))
        results.append(CaptureRegistration(
            cap.name, registered=True,
            reprojection_error_px=float(err.mean()) if err.size else None,
            num_observations=n_obs,
            baseline_model_mm=float(np.linalg.norm(left.projection_center()
                                                   - right.projection_center())),
            baseline_check_mm=_baseline_check(rec, left, right, frame_ids)))
    reg = Registration(results, reference=None, model=rec)
    if not sfm_from_rect:
        return reg
    ref_i = next(i for i, r in enumerate(results) if r.registered)
    ref = captures[ref_i]
    # common = original left camera of the reference capture: X_orig = R1.T @ X_rect.
    orig_from_rect = np.eye(4)
    orig_from_rect[:3, :3] = np.asarray(ref.geometry.R1, dtype=np.float64).T
    common_from_sfm = orig_from_rect @ np.linalg.inv(sfm_from_rect[ref.name])
    for r in results:
        if r.registered:
            r.common_from_rect = common_from_sfm @ sfm_from_rect[r.name]
    reg.reference = ref.name
    if rec.num_points3D():
        pts = list(rec.points3D.values())
        xyz = np.array([p.xyz for p in pts], dtype=np.float64)
        reg.points_mm = xyz @ common_from_sfm[:3, :3].T + common_from_sfm[:3, 3]
        reg.colors = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
        reg.reprojection_error_px = float(rec.compute_mean_reprojection_error())
    return reg


def similarity_fit(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : (N, 3) float64 corresponding points, N >= 3 and not collinear.

    Returns
    -------
    s : float scale, R : (3, 3) rotation, t : (3,) translation.

    >>> p = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> s, R, t = similarity_fit(p, 2 * p + 1)
    >>> round(s, 9), np.round(t, 9).tolist()
    (2.0, [1.0, 1.0, 1.0])
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(xd.T @ xs / len(src))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (xs ** 2).sum(1).mean())
    return s, R, mu_d - s * R @ mu_s
