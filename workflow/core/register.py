"""Register several rectified stereo captures into one metric frame with pycolmap (CPU).

Structure from motion (SIFT features, exhaustive matching, incremental mapping) runs over the
rectified left and right images of every capture. Each capture is one *frame* of a COLMAP
*rig* whose two sensors are the rectified cameras: the left one is the reference sensor, the
right one sits at ``right_from_left = [I | (-B, 0, 0)]`` (rectified cameras differ only by the
baseline ``B`` along x). The mapper keeps the rig and the intrinsics fixed
(``ba_refine_sensor_from_rig = ba_refine_focal_length = ba_refine_principal_point = False``, set
by :func:`workflow.io.colmap_workspace.reconstruct`), so the baseline in mm fixes the scale and
the model comes out metric, in mm.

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

This module holds the rig model, the feature masks' pixels and the maths on the reconstructed
model (poses, errors, checks); the COLMAP workspace (image links, mask files, the database and
the pycolmap calls that read and write them) is :mod:`workflow.io.colmap_workspace`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import RectifiedGeometry
from .options import param

LEFT, RIGHT = "left", "right"


@dataclass(frozen=True)
class RegisterOptions:
    """Feature, matching and mapping options of the registration (YAML ``stages.register``)."""

    max_features: int = param(8192, "most SIFT features per image", min=100)
    # COLMAP's own default (0.02 / 3). Lower gives more, weaker features. On the turntable 0.003,
    # 0.004 and 0.005 each brought every box edge within 0.1 % (edge 2: -0.18 % at this value,
    # with the free poses; motion: turntable takes it to -0.06 %),
    # and 0.002 did not (-0.10 %): the edges move by about 0.1 % with the feature set, a spread
    # rather than a trend, and a value read off the project scored against its truth would be
    # fitted to it, so COLMAP's stays (docs/multiview.md "The SIFT threshold and the poses'
    # weak direction"). (That 0.004 put tests/test_register.py's camera centres 5.3 mm off was
    # the mapper's seed, not the threshold: "Several starts of the mapper".)
    peak_threshold: float = param(0.02 / 3, "SIFT detection threshold on the difference of "
                                  "Gaussians (image scaled to 0-1; lower: more, weaker "
                                  "features)", min=1e-4, max=0.1)
    max_ratio: float = param(0.8, "SIFT ratio test: best / second-best descriptor distance",
                             min=0.1, max=1.0)
    min_num_matches: int = param(15, "fewest verified matches for an image pair to count",
                                 min=5)
    init_min_num_inliers: int = param(100, "fewest inliers of the initial image pair", min=10)
    abs_pose_min_num_inliers: int = param(30, "fewest 2-D/3-D inliers to register an image",
                                          min=6)
    starts: int = param(4, "runs of COLMAP's incremental mapper on the same features, with "
                        "seeds seed, seed + 1, ...; the model with the most registered frames "
                        "and then the lowest mean reprojection error is kept", min=1, max=32)
    num_threads: int = param(1, "threads for SIFT, matching and mapping (1 keeps the result "
                             "deterministic; -1: all cores)", min=-1)
    motion: str = param("free", "free: each capture's pose on its own (COLMAP's model); "
                        "turntable: the captures are one rig turned about one axis (an object "
                        "on a turntable before a fixed rig, or a rig on an orbit around it): "
                        "COLMAP's model is adjusted again with every pose held to that axis "
                        "(4 numbers for the axis, one angle per capture), the points with them; "
                        "poses that are no turntable's get a warning and stay free",
                        choices=("free", "turntable"))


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
    """Result of :func:`registration_from_model`.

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


def image_name(group: int, side: str, capture: str) -> str:
    """Name of a capture's ``side`` view in the model: ``rig<group>/<side>/<capture>.png`` (the
    folder prefix puts it into its rig's sensor)."""
    return f"rig{group}/{side}/{capture}.png"


def geometry_groups(geometries: list[RectifiedGeometry]) -> list[int]:
    """Index of the rig of each capture: captures with equal rectified geometry share one."""
    keys, groups = [], []
    for g in geometries:
        key = tuple(np.round([g.f_px, g.cx_px, g.cy_px, g.cx_right_px, g.baseline_mm], 6)) + \
            tuple(g.image_size)
        if key not in keys:
            keys.append(key)
        groups.append(keys.index(key))
    return groups


def feature_mask(image: np.ndarray, border_px: int = 6) -> np.ndarray:
    """COLMAP feature mask of a rectified view (uint8, 0 = no features): rectification leaves
    black, empty borders whose outline would give features at the same pixels in every capture;
    they are masked out, ``border_px`` beyond the black."""
    import cv2

    kernel = np.ones((2 * border_px + 1, 2 * border_px + 1), np.uint8)
    valid = (image.max(axis=2) > 0).astype(np.uint8) * 255
    return cv2.erode(valid, kernel)


def rig_configs(geometries: list[RectifiedGeometry], groups: list[int]):
    """One pycolmap rig per geometry group: the left rectified camera is the reference sensor,
    the right one sits at ``[I | (-B, 0, 0)]``; images join a rig by their name's prefix
    (:func:`image_name`)."""
    import pycolmap

    configs = []
    for gi in sorted(set(groups)):
        g = geometries[groups.index(gi)]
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


def registration_from_model(names: list[str], geometries: list[RectifiedGeometry],
                            groups: list[int], rec) -> Registration:
    """Per-capture results in the common frame from a reconstruction.

    Parameters
    ----------
    names, geometries : the captures, in the order given to the mapper.
    groups : their rigs (:func:`geometry_groups`).
    rec : the chosen pycolmap.Reconstruction (the largest model), or None when mapping failed.

    Returns
    -------
    Registration
        Poses of the captures with both views in the model, ``registered=False`` for the
        others.
    """
    by_name = {}
    if rec is not None:
        by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    results, sfm_from_rect = [], {}
    for name, gi in zip(names, groups):
        left = by_name.get(image_name(gi, LEFT, name))
        right = by_name.get(image_name(gi, RIGHT, name))
        if left is None or right is None:
            results.append(CaptureRegistration(name, registered=False))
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
        sfm_from_rect[name] = np.linalg.inv(_rigid(left.cam_from_world().matrix()))
        results.append(CaptureRegistration(
            name, registered=True,
            reprojection_error_px=float(err.mean()) if err.size else None,
            num_observations=n_obs,
            baseline_model_mm=float(np.linalg.norm(left.projection_center()
                                                   - right.projection_center())),
            baseline_check_mm=_baseline_check(rec, left, right, frame_ids)))
    reg = Registration(results, reference=None, model=rec)
    if not sfm_from_rect:
        return reg
    ref_i = next(i for i, r in enumerate(results) if r.registered)
    ref = names[ref_i]
    # common = original left camera of the reference capture: X_orig = R1.T @ X_rect.
    orig_from_rect = np.eye(4)
    orig_from_rect[:3, :3] = np.asarray(geometries[ref_i].R1, dtype=np.float64).T
    common_from_sfm = orig_from_rect @ np.linalg.inv(sfm_from_rect[ref])
    for r in results:
        if r.registered:
            r.common_from_rect = common_from_sfm @ sfm_from_rect[r.name]
    reg.reference = ref
    if rec.num_points3D():
        pts = list(rec.points3D.values())
        xyz = np.array([p.xyz for p in pts], dtype=np.float64)
        reg.points_mm = xyz @ common_from_sfm[:3, :3].T + common_from_sfm[:3, 3]
        reg.colors = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
        reg.reprojection_error_px = float(rec.compute_mean_reprojection_error())
    return reg


def turntable_adjust(rec, names: list[str], groups: list[int]) -> dict | str:
    """Hold the reconstruction ``rec`` to one turntable (:func:`workflow.core.turntable.
    turntable_bundle`): every registered capture's left camera becomes the reference's turned
    about one axis, the points move with them, the rig stays; ``rec`` is changed in place.

    Returns a record (``rms_start_px``, ``rms_px``, ``captures``), or a one-line reason when the
    captures are no turntable's (more than one rig, fewer than two captures, or poses off the
    nearest turntable: :func:`workflow.core.turntable.turntable_misfit`); ``rec`` is then
    unchanged."""
    import pycolmap

    from .turntable import turntable_bundle, turntable_misfit

    by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    pairs = [(n, by_name.get(image_name(g, LEFT, n)), by_name.get(image_name(g, RIGHT, n)), g)
             for n, g in zip(names, groups)]
    pairs = [(n, lt, rt, g) for n, lt, rt, g in pairs if lt is not None and rt is not None]
    if len({g for *_, g in pairs}) > 1:
        return "the captures come from more than one rig"
    if len(pairs) < 2:
        return "a turntable needs at least two registered captures"
    sfm_from_rect = [np.linalg.inv(_rigid(lt.cam_from_world().matrix())) for _, lt, _, _ in pairs]
    right_from_left = (_rigid(pairs[0][2].cam_from_world().matrix())
                       @ sfm_from_rect[0])
    ids = sorted(rec.points3D.keys())
    col = {pid: i for i, pid in enumerate(ids)}
    xyz = np.array([rec.points3D[i].xyz for i in ids], dtype=np.float64).reshape(-1, 3)
    why = turntable_misfit(sfm_from_rect, xyz.mean(axis=0) if len(xyz) else np.zeros(3),
                           [n for n, *_ in pairs])
    if why is not None:
        return why
    obs = []
    for k, (_, lt, rt, _) in enumerate(pairs):
        for side, im in ((0, lt), (1, rt)):
            params = list(rec.cameras[im.camera_id].params)
            for p2 in im.points2D:
                if p2.has_point3D():
                    obs.append((k, side, col[p2.point3D_id], *p2.xy, *params))
    model, poses, points, rms0, rms1 = turntable_bundle(sfm_from_rect, right_from_left, xyz,
                                                        np.array(obs), fixed=0)
    for (_, lt, _, _), T in zip(pairs, poses):
        frame = rec.frames[lt.frame_id]
        # the rig's pose from its left camera's: rig_from_world = left_from_rig^-1 @ left_from_world
        left_from_rig = (_rigid(lt.cam_from_world().matrix())
                         @ np.linalg.inv(_rigid(frame.rig_from_world.matrix())))
        rig_from_world = np.linalg.inv(left_from_rig) @ np.linalg.inv(T)
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(rig_from_world[:3, :3]),
                                                rig_from_world[:3, 3])
    for pid, X in zip(ids, points):
        rec.points3D[pid].xyz = X
    rec.update_point_3d_errors()
    return {"rms_start_px": round(rms0, 6), "rms_px": round(rms1, 6),
            "captures": [n for n, *_ in pairs]}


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
