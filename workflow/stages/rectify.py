"""Stage ``rectify``: remap every capture pair so that epipolar lines are image rows.

Inputs: ``calibrate`` (``calibration.yaml``) and the raw capture pairs
(:func:`workflow.stages.captures.capture_pairs`; synthetic captures from ``synth``). For projects with
already-rectified input (``calibration: {calib_txt: ...}``, a Middlebury ``calib.txt``) the images
pass through unchanged and the geometry comes from ``calib.txt``.

Outputs per capture ``<cap>/``: ``left.png``, ``right.png`` (rectified, BGR), ``stereo.yaml``
(:mod:`workflow.io.rectified`: f, cx, cy, cx of the right view, baseline, Q, R1) and
``quality.json``: mean, median and max |dy| (px) of SIFT matches between the rectified images
(Lowe ratio test, mutual nearest neighbours, dy refined by patch correlation, false matches dropped
by a median/MAD filter on dy that does not assume aligned rows; see
:func:`workflow.core.rectify.row_alignment`). A warning is recorded when the mean |dy| exceeds
``max_mean_dy_px``.

Parameters
----------
alpha : cv2.stereoRectify free scaling, in [0, 1] or -1. Default 0: every output pixel sees the
    scene (no black borders), at the cost of cropping the edges of the views; 1 keeps every source
    pixel with black borders. Matchers treat black borders as texture-less, so 0 is the default.
zero_disparity : equal principal points in both views (``cx_right == cx``, doffs 0). With false,
    OpenCV may shift the right principal point and stereo.yaml records it (``cx_right_px``).
interpolation : how the raw images are resampled: linear (default, bilinear), cubic or lanczos4.
    Bilinear resampling low-passes each output pixel by its own sub-pixel source position,
    differently in the two views: on the turntable's box top lk's matches from the exact
    disparity are 0.23 px RMS off through it, 0.16 px through lanczos4 (docs/multiview.md).
max_mean_dy_px : warning threshold on the mean |dy| of the feature matches.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.camera import RectifyOptions
from ..core.errors import InputError
from ..core.options import param
from .base import StageSpec
from .captures import capture_pairs


@dataclass(frozen=True)
class RectifyParams(RectifyOptions):
    """Where the rectified cameras go (:class:`workflow.core.camera.RectifyOptions`) and the
    row-alignment warning."""

    max_mean_dy_px: float = param(0.5, "warn when the mean |dy| of feature matches between the "
                                       "rectified images exceeds this (px)", min=0.0)


def _read_pair(pair):
    from ..io.images import read_image

    left, right = read_image(pair.left), read_image(pair.right)
    if left.shape != right.shape:
        raise InputError(f"left and right images differ in size ({left.shape[1]}x{left.shape[0]}"
                         f" vs {right.shape[1]}x{right.shape[0]})", path=str(pair.right),
                         fix="use the two images of one stereo shot")
    return left, right


def _size_error(path, wh, size, source) -> InputError:
    return InputError(f"image is {wh[0]}x{wh[1]} but {source} is for {size[0]}x{size[1]}",
                      path=str(path),
                      fix="capture with the calibrated resolution (no resizing or cropping)")


def _check_size(pair, img, size, source) -> None:
    if tuple(img.shape[1::-1]) != tuple(size):
        raise _size_error(pair.left, img.shape[1::-1], size, source)


def _check_headers(pair, size, source) -> None:
    """Refuse a pair whose image headers give another size than ``size``, before any pixel is
    decoded (formats whose header is not read are checked after decoding by _check_size)."""
    from ..io.images import header_size

    for path in (pair.left, pair.right):
        wh = header_size(path)
        if wh is not None and tuple(wh) != tuple(size):
            raise _size_error(path, wh, size, source)


def run(ctx) -> None:
    from ..core.rectify import rectification, rectify_maps, remap_view, row_alignment
    from ..io.atomic import atomic_write_json
    from ..io.images import write_image
    from ..io.rectified import write_geometry

    p = ctx.params
    pairs = capture_pairs(ctx)
    if ctx.project.rectified is not None:
        from ..io.middlebury_calib import read_middlebury_calib

        mb = read_middlebury_calib(ctx.project.rectified.calib_txt)
        maps = None
        source = "calib.txt (already rectified, passed through)"
    else:
        from ..io.calibration_io import read_calibration

        calib_path = ctx.input("calibrate") / "calibration.yaml"
        c = read_calibration(calib_path)
        rect = rectification(c.K1, c.D1, c.K2, c.D2, c.R, c.T, c.image_size, alpha=p.alpha,
                             zero_disparity=p.zero_disparity)
        maps = (rectify_maps(c.K1, c.D1, rect.R1, rect.P1, c.image_size),
                rectify_maps(c.K2, c.D2, rect.R2, rect.P2, c.image_size))
        geometry = rect.geometry()
        source = "calibration.yaml"
    worst = 0.0
    for pair in ctx.progress(pairs, desc="rectify"):
        if maps is not None:
            _check_headers(pair, c.image_size, "the calibration")
        left, right = _read_pair(pair)
        if maps is None:
            geometry = mb.geometry(left.shape[1::-1])
            _check_size(pair, left, geometry.image_size, "calib.txt")
        else:
            _check_size(pair, left, c.image_size, "the calibration")
            left = remap_view(left, maps[0], p.interpolation)
            right = remap_view(right, maps[1], p.interpolation)
        out = ctx.out / pair.name
        out.mkdir(parents=True, exist_ok=True)
        write_image(out / "left.png", left)
        write_image(out / "right.png", right)
        write_geometry(out / "stereo.yaml", geometry)
        q = row_alignment(left, right)
        atomic_write_json(out / "quality.json", {**q.as_dict(), "geometry_from": source,
                                                 "alpha": None if maps is None else p.alpha})
        ctx.metric(f"{pair.name}.mean_abs_dy_px", q.mean_abs_dy_px)
        if q.n_matches == 0:
            ctx.warn(f"{pair.name}: too few feature matches to measure the rectification")
        elif q.mean_abs_dy_px > p.max_mean_dy_px:
            ctx.warn(f"{pair.name}: rows misaligned after rectification: mean |dy| "
                     f"{q.mean_abs_dy_px:.2f} px > {p.max_mean_dy_px:g} px (check the calibration "
                     f"session matches this rig and resolution)")
        if q.n_matches:
            worst = max(worst, q.mean_abs_dy_px)
    ctx.metric("worst_mean_abs_dy_px", worst)
    if maps is not None:
        ctx.metric("f_px", geometry.f_px)
        ctx.metric("baseline_mm", geometry.baseline_mm)


def _files(project, params) -> list[Path]:
    files = [f for cap in project.captures if cap.synthetic is None for f in (cap.left, cap.right)]
    if project.rectified is not None:
        files.append(project.rectified.calib_txt)
    return files


SPEC = StageSpec(
    name="rectify",
    run=run,
    params=RectifyParams,
    inputs=("calibrate?", "synth?"),
    files=_files,
    libraries=("numpy", "opencv-contrib-python-headless"),
    applies=lambda project: project.calibration is not None or project.rectified is not None,
    description="rectify capture pairs (cv2.stereoRectify + remap) and measure row alignment",
)
