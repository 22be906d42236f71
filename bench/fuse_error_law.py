"""How the matched depth's error grows with the viewing angle, on a finished synthetic project.

    .venv/bin/python bench/fuse_error_law.py [projects/turntable/project.yaml] [--max-depth 800]
        [--captures cap_00 cap_02 ...]

For every capture: the depth the fuse stage uses (the triangulated matched points, by their
pixel row/col), minus the exact rendered depth (``work/synth/<cap>/truth``), for pixels nearer
than ``--max-depth`` mm and errors under 30 mm; binned by the cosine of the angle between the
viewing ray and the true surface normal (:func:`workflow.core.fuse_weights.incidence_cosine` of
the true depth). Prints per bin the pixel count, the median error, the RMS and the robust sigma
(1.4826 MAD), and sigma x cos: about constant where the error grows as 1/cos (the reason for
``incidence_power: 1``, docs/multiview.md "Vote weights").
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from workflow.core.fuse_weights import incidence_cosine
from workflow.io.rectified import read_geometry
from workflow.io.truth import read_truth_depth
from workflow.pipeline.config import load_project
from workflow.stages.fuse import _depth_map, _load_cloud

BINS = (0.0, 0.3, 0.5, 0.7, 0.85, 1.01)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", nargs="?", default="projects/turntable/project.yaml")
    ap.add_argument("--max-depth", type=float, default=800.0)
    ap.add_argument("--captures", nargs="*", help="only these captures (default: all)")
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = project.work_dir
    cos_all, err_all = [], []
    for cap in args.captures or [c.name for c in project.captures]:
        geom = read_geometry(work / "rectify" / cap / "stereo.yaml")
        pts, cloud = _load_cloud(work / "triangulate" / cap / "points.ply", geom)
        use = cloud.source == 1
        depth = _depth_map(pts[use], cloud.subset(use), geom, None)
        truth = read_truth_depth(work / "synth" / cap / "truth", geom)
        cos = incidence_cosine(truth, geom.f_px, geom.cx_px, geom.cy_px, radius_px=1)
        err = depth - truth
        ok = (np.isfinite(err) & (truth < args.max_depth) & np.isfinite(cos)
              & (np.abs(err) < 30))
        cos_all.append(cos[ok])
        err_all.append(err[ok])
    cos, err = np.concatenate(cos_all), np.concatenate(err_all)
    print("cos theta   pixels  median  RMS  sigma  sigma*cos (mm)")
    for lo, hi in itertools.pairwise(BINS):
        m = (cos >= lo) & (cos < hi)
        if m.sum() < 100:
            continue
        x = err[m]
        sigma = 1.4826 * np.median(np.abs(x - np.median(x)))
        print(f"{lo:.2f}-{min(hi, 1):.2f} {m.sum():8d} {np.median(x):+7.3f} "
              f"{np.sqrt(np.mean(x ** 2)):6.3f} {sigma:6.3f} {sigma * np.median(cos[m]):6.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
