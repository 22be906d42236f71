"""Stage ``register``: all captures into one metric frame (pycolmap SfM on the CPU).

Inputs
------
``rectify``  ``<cap>/left.png``, ``<cap>/right.png``, ``<cap>/stereo.yaml`` of every capture.
``synth?``   ``<cap>/truth/objects.json`` (``world_from_left``): when present, the recovered
             poses and scale are compared with the truth.

Outputs
-------
``registration.json``  per capture: ``registered``, ``common_from_rect`` (4x4, left rectified
                       camera -> common frame, mm), reprojection error (px), observations,
                       ``baseline_model_mm`` (left-right distance in the model),
                       ``baseline_check_mm`` (right view re-posed alone by PnP),
                       ``baseline_calibration_mm``; the reference capture, the failed ones and,
                       with truth, ``truth`` (scale, pose errors).
``sparse.ply``         the sparse 3-D points (common frame, mm, colours).
``sparse/``            the COLMAP model (``keep_model: true``).

The common frame is the original left camera frame of the reference capture (the first capture
that registered), so object regions written for that capture also apply to the fused model.
Captures that do not register (too little overlap) are named in one warning and left out.
Algorithm and numbers: docs/multiview.md.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass

import numpy as np

from ..core.errors import InputError
from ..core.options import param
from ..core.register import RegisterOptions
from .base import StageSpec
from .captures import multiview


@dataclass(frozen=True)
class RegisterParams(RegisterOptions):
    """The registration options (:class:`workflow.core.register.RegisterOptions`) and what is
    kept of the COLMAP workspace."""

    keep_model: bool = param(True, "keep the COLMAP model in sparse/ beside registration.json")
    multiview: bool = param(True, "the captures are views of one object: register them and fuse "
                                  "one model (false: unrelated scenes, each capture is "
                                  "reconstructed and measured on its own; register and fuse "
                                  "do not run)")


def applies(project) -> bool:
    return multiview(project)


def _truth_check(reg, truth_dir, geometries) -> dict | None:
    """Recovered poses and scale against the synthetic truth (``world_from_left``)."""
    from ..core.register import similarity_fit

    world_from_left = {}
    for c in reg.captures:
        path = truth_dir / c.name / "truth" / "objects.json"
        if not path.is_file():
            return None
        world_from_left[c.name] = np.array(json.loads(path.read_text())["world_from_left"])
    ref_inv = np.linalg.inv(world_from_left[reg.reference])
    est, true, per = [], [], {}
    for c in reg.captures:
        if not c.registered:
            continue
        rect_from_orig = np.eye(4)
        rect_from_orig[:3, :3] = geometries[c.name].R1
        e = c.common_from_rect @ rect_from_orig          # common <- original left camera k
        t = ref_inv @ world_from_left[c.name]             # same, true
        dR = e[:3, :3].T @ t[:3, :3]
        per[c.name] = {
            "position_error_mm": float(np.linalg.norm(e[:3, 3] - t[:3, 3])),
            "rotation_error_deg": float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2,
                                                                      -1, 1))))}
        est.append(e[:3, 3])
        true.append(t[:3, 3])
    out = {"captures": per}
    if len(est) >= 3:
        s, R, t = similarity_fit(np.array(est), np.array(true))
        res = np.array(true) - (s * np.array(est) @ R.T + t)
        out.update(scale=s, scale_error_pct=100 * (s - 1),
                   centre_rms_after_similarity_mm=float(np.sqrt((res ** 2).sum(1).mean())))
    return out


def run(ctx) -> None:
    from ..core.register import geometry_groups, registration_from_model
    from ..io.atomic import atomic_write_json
    from ..io.colmap_workspace import StereoCapture, reconstruct
    from ..io.mesh_io import write_ply
    from ..io.rectified import read_geometry

    p = ctx.params
    rect = ctx.input("rectify")
    caps = []
    for c in ctx.project.captures:
        d = rect / c.name
        caps.append(StereoCapture(c.name, d / "left.png", d / "right.png",
                                  read_geometry(d / "stereo.yaml")))
    work = ctx.out / "_colmap"
    work.mkdir(parents=True)
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's INFO stream would flood the run log
    geometries = [c.geometry for c in caps]
    groups = geometry_groups(geometries)
    model = reconstruct(caps, groups, work, p)
    turntable = None
    if p.motion == "turntable" and model is not None:
        from ..core.register import turntable_adjust

        turntable = turntable_adjust(model, [c.name for c in caps], groups)
        if isinstance(turntable, str):
            ctx.warn(f"motion: turntable not used ({turntable}); the poses stay COLMAP's")
            turntable = None
    reg = registration_from_model([c.name for c in caps], geometries, groups, model)
    if reg.reference is None:
        raise InputError("no capture could be registered (no two views share enough matched "
                         "features)", path=str(rect),
                         fix="captures need textured surfaces seen from overlapping directions")
    if p.keep_model:
        (ctx.out / "sparse").mkdir()
        reg.model.write(ctx.out / "sparse")
    shutil.rmtree(work)
    geoms = {c.name: c.geometry for c in caps}
    captures = {}
    for c in reg.captures:
        captures[c.name] = {
            "registered": c.registered,
            "common_from_rect": None if c.common_from_rect is None else c.common_from_rect.tolist(),
            "reprojection_error_px": c.reprojection_error_px,
            "num_observations": c.num_observations,
            "baseline_model_mm": c.baseline_model_mm,
            "baseline_check_mm": c.baseline_check_mm,
            "baseline_calibration_mm": geoms[c.name].baseline_mm,
        }
    synth = ctx.optional("synth")
    truth = _truth_check(reg, synth, geoms) if synth is not None else None
    result = {
        "units": "mm",
        "frame": f"original left camera of capture {reg.reference} (x right, y down, z forward)",
        "reference": reg.reference,
        "failed": reg.failed,
        "mean_reprojection_error_px": reg.reprojection_error_px,
        "num_points3D": int(len(reg.points_mm)),
        "captures": captures,
        "truth": truth,
    }
    if turntable is not None:
        from ..core.turntable import fit_turntable

        ok = [c for c in reg.captures if c.registered]
        turntable["model"] = fit_turntable([c.common_from_rect for c in ok],
                                           [c.name for c in ok].index(reg.reference)).as_dict()
        result["turntable"] = turntable
        ctx.metric("turntable_rms_px", [turntable["rms_start_px"], turntable["rms_px"]])
    atomic_write_json(ctx.out / "registration.json", result)
    if len(reg.points_mm):
        write_ply(ctx.out / "sparse.ply", reg.points_mm.astype(np.float32), None,
                  {"red": reg.colors[:, 0], "green": reg.colors[:, 1], "blue": reg.colors[:, 2]},
                  ("units: mm", "frame: original", f"capture: {reg.reference}",
                   "generator: workflow register (sparse SfM points)"))
    if reg.failed:
        ctx.warn(f"{len(reg.failed)} of {len(caps)} captures did not register (too little "
                 f"overlap with the others) and are left out: {', '.join(reg.failed)}")
    ok = [c for c in reg.captures if c.registered]
    ctx.metric("registered", f"{len(ok)}/{len(caps)}")
    ctx.metric("reference", reg.reference)
    ctx.metric("reprojection_error_px", reg.reprojection_error_px)
    ctx.metric("baseline_check_mm", {c.name: c.baseline_check_mm for c in ok})
    if truth and "scale" in truth:
        ctx.metric("scale_vs_truth", truth["scale"])


SPEC = StageSpec(
    name="register",
    run=run,
    params=RegisterParams,
    inputs=("rectify", "synth?"),
    libraries=("numpy", "pycolmap", "opencv-contrib-python-headless"),
    applies=applies,
    description="register all captures into one metric frame (pycolmap SfM, fixed stereo rig)",
)
