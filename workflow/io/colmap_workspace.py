"""The COLMAP workspace of the ``register`` stage and the pycolmap calls that read and write it.

Layout of the workspace folder (it can be removed afterwards)::

    images/rig<g>/<left|right>/<capture>.png   links to the rectified views
    masks/rig<g>/<left|right>/<capture>.png.png feature masks (COLMAP's naming: image name + .png)
    database.db                                features, matches, the rigs
    sparse/<k>/                                the models of incremental mapping

Structure from motion runs here (SIFT extraction, exhaustive matching, incremental mapping, all
on the CPU); the rig model, the masks' pixels and everything computed from the reconstruction
are in :mod:`workflow.core.register`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..core.camera import RectifiedGeometry
from ..core.register import LEFT, RIGHT, RegisterOptions, feature_mask, image_name, rig_configs
from .images import read_image, write_image


@dataclass(frozen=True)
class StereoCapture:
    """One rectified stereo capture: image files and its ``stereo.yaml`` geometry."""

    name: str
    left: Path
    right: Path
    geometry: RectifiedGeometry


def link_images(captures: list[StereoCapture], groups: list[int], image_dir: Path) -> None:
    """Symlink each capture's views into ``image_dir`` under their model names."""
    for cap, gi in zip(captures, groups):
        for side, src in ((LEFT, cap.left), (RIGHT, cap.right)):
            dst = image_dir / image_name(gi, side, cap.name)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(Path(src).resolve())


def write_masks(captures: list[StereoCapture], groups: list[int], mask_dir: Path) -> None:
    """A feature mask (:func:`workflow.core.register.feature_mask`) for every view."""
    for cap, gi in zip(captures, groups):
        for side, src in ((LEFT, cap.left), (RIGHT, cap.right)):
            write_image(mask_dir / (image_name(gi, side, cap.name) + ".png"),
                        feature_mask(read_image(src)))


def _pipeline_options(opt: RegisterOptions, seed: int):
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
    o.random_seed = seed
    o.num_threads = opt.num_threads
    return o


def reconstruct(captures: list[StereoCapture], groups: list[int],
                workspace: str | os.PathLike, options: RegisterOptions = RegisterOptions(), *,
                seed: int = 0):
    """Structure from motion over all views in an empty ``workspace`` folder.

    Parameters
    ----------
    captures : the captures (at least one); rectified images and their geometry.
    groups : the rig of each capture (:func:`workflow.core.register.geometry_groups`).
    workspace : an empty folder for the image links, masks, database and models.
    options : feature, matching and mapping options.
    seed : COLMAP's random seed (fixed, with ``num_threads: 1``, for repeatable results).

    Returns
    -------
    The largest pycolmap.Reconstruction (most registered frames, then points), or None.
    """
    import pycolmap

    ws = Path(workspace)
    image_dir = ws / "images"
    link_images(captures, groups, image_dir)
    write_masks(captures, groups, ws / "masks")
    db_path = ws / "database.db"
    pycolmap.set_random_seed(seed)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.num_threads
    extraction.sift.max_num_features = options.max_features
    extraction.sift.peak_threshold = options.peak_threshold
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.mask_path = str(ws / "masks")
    pycolmap.extract_features(db_path, image_dir, camera_mode=pycolmap.CameraMode.PER_FOLDER,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    db = pycolmap.Database.open(db_path)
    try:
        pycolmap.apply_rig_config(rig_configs([c.geometry for c in captures], groups), db)
    finally:
        db.close()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.num_threads
    matching.sift.max_ratio = options.max_ratio
    pycolmap.match_exhaustive(db_path, matching_options=matching, device=pycolmap.Device.cpu)
    # The incremental mapper's random choices (RANSAC samples, and so the order in which
    # points are triangulated and filtered) end in different minima of the same bundle
    # adjustment: on tests/test_register.py's orbit four seeds gave camera centres 0.4 to 9.9 mm
    # off the truth, each fully converged, and the lower the model's mean reprojection error
    # the nearer the truth (docs/multiview.md "Several starts of the mapper"). So the mapper
    # runs ``starts`` times (seeds seed, seed + 1, ...) on the same features and matches and the
    # model that explains them best is kept.
    models = []
    for k in range(options.starts):
        models_dir = ws / f"sparse{k}"
        models_dir.mkdir(exist_ok=True)
        if k:   # the first run as before: the global generator as extraction and matching left it
            pycolmap.set_random_seed(seed + k)
        models += pycolmap.incremental_mapping(db_path, image_dir, models_dir,
                                               options=_pipeline_options(options,
                                                                         seed + k)).values()
    return best_model(models)


def best_model(models):
    """The model that registers the most frames and, among those, has the lowest mean
    reprojection error (px), then the most points; None without models."""
    if not models:
        return None
    most = max(r.num_reg_frames() for r in models)
    full = [r for r in models if r.num_reg_frames() == most]
    # rounded to a micro-pixel: a difference below that is float noise of the bundle
    # adjustment, not evidence, and the point count decides such ties
    return min(full, key=lambda r: (round(r.compute_mean_reprojection_error(), 6),
                                    -r.num_points3D()))
