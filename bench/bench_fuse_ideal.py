"""The fuse stage on the depth a perfect matcher would find through the calibrated rig.

    PYTHONPATH=. .venv/bin/python bench/bench_fuse_ideal.py NAME '{"icp_motion": "turntable"}'
        [--project projects/turntable/project.yaml]

In a finished run of a synthetic multi-capture project, every capture's depth is replaced by
``d_ideal`` at every rectified left pixel (as ``bench_depth_bias.py`` computes it on the box
faces): the calibrated rectification's raw pixel, the true left camera's ray there and the
rendered depth along it (nearest raw pixel), that point in the true right camera, rectified by
the calibrated right rectification; its disparity triangulated through stereo.yaml. So the
depth carries the calibration's error and no matcher's. Then ``bench_fuse_variants.py`` runs
with the overrides (``depth_source: truth`` is set, which this script redirects): the fuse
stage of this tree, fuse.json's truth check and the measure stage's fits (one JSON line).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_depth_bias import read_rig

import workflow.io.truth as truth_io
from workflow.core.rectify import rectification
from workflow.io.images import read_pfm


def ideal_depth(truth_dir: Path, g) -> np.ndarray:
    """(H, W) Z (mm) a perfect matcher gives through the calibrated rig; NaN off any surface."""
    truth_dir = Path(truth_dir)
    work = truth_dir.parents[2]                    # work/synth/<cap>/truth
    true = read_rig(truth_dir / "rig_true.yaml")
    cal = read_rig(work / "calibrate" / "calibration.yaml")
    rect = rectification(cal["K1"], cal["D1"], cal["K2"], cal["D2"], cal["R"], cal["T"],
                         g.image_size, alpha=0)
    assert abs(rect.geometry().f_px - g.f_px) < 1e-6, "rectification differs from stereo.yaml"
    w, h = g.image_size
    v, u = np.mgrid[0:h, 0:w]
    u, v = u.ravel().astype(float), v.ravel().astype(float)
    ray_cal = g.backproject(u, v, 1.0) @ np.asarray(g.R1, np.float64)
    raw = cv2.projectPoints(ray_cal, np.zeros(3), np.zeros(3), cal["K1"], cal["D1"])[0]
    xy = cv2.undistortPoints(raw, true["K1"], true["D1"]).reshape(-1, 2)
    raw = raw.reshape(-1, 2).astype(np.float32)
    depth = read_pfm(truth_dir / "depth_left.pfm").astype(np.float32)
    depth = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
    z_true = cv2.remap(depth, raw[:, 0].reshape(h, w), raw[:, 1].reshape(h, w),
                       cv2.INTER_NEAREST).ravel().astype(np.float64)
    ok = z_true > 0
    X = np.c_[xy, np.ones(len(xy))][ok] * z_true[ok, None]
    pr = cv2.projectPoints(X, cv2.Rodrigues(true["R"])[0], true["T"].ravel(), true["K2"],
                           true["D2"])[0]
    xr = cv2.undistortPoints(pr, cal["K2"], cal["D2"], R=rect.R2, P=rect.P2).reshape(-1, 2)
    d = np.full(len(u), np.nan)
    d[ok] = u[ok] - xr[:, 0]
    z = g.depth_mm(d)
    return np.where(np.isfinite(z) & (z > 0), z, np.nan).reshape(h, w).astype(np.float32)


def main() -> int:
    import bench_fuse_variants

    args = sys.argv[1:]
    overrides = json.loads(args[1]) if len(args) > 1 and args[1].startswith("{") else {}
    overrides["depth_source"] = "truth"
    rest = args[2:] if len(args) > 1 and args[1].startswith("{") else args[1:]
    truth_io.read_truth_depth = ideal_depth          # what depth_source: truth reads
    sys.argv = ["bench_fuse_variants.py", args[0], json.dumps(overrides), *rest]
    return bench_fuse_variants.main()


if __name__ == "__main__":
    raise SystemExit(main())
