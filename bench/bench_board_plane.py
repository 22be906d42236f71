"""Planar truth on real calibration boards: trusted points against the plane of the board's corners.

The corners are detected in the rectified left and right images (the calibration's detector),
triangulated from their own disparity and fitted with a plane: truth that does not depend on the
matcher. The board region is the inner-corner grid grown by one square on every side. For each
capture, with the trust model "before" (``edge_confidence: null``, ``ring_radius_px: 0``) and
"after" (the defaults), both on the same points of ``triangulate/<cap>/points.ply``: the trusted
points on the board, their RMS distance to the corner plane (mm) and the share farther than 2 % of
their depth.

Usage (a project whose captures are calibration pairs, run with ``--until triangulate``)::

    .venv/bin/python bench/bench_board_plane.py PROJECT/work board01,board03 [--corners 4x6]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workflow.core.checkerboard import detect_board, pair_board_corners
from workflow.core.triangulate import TriangulateOptions
from workflow.io.images import read_image, read_pfm
from workflow.io.points_io import read_points
from workflow.io.rectified import read_geometry

SETTINGS = {"before": TriangulateOptions(edge_confidence=None, ring_radius_px=0),
            "after": TriangulateOptions()}


def board_plane(work: Path, cap: str, corners: tuple[int, int]):
    """(centre, unit normal, corner RMS mm, board mask) or None where no board is found."""
    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    left = read_image(work / "rectify" / cap / "left.png", grey=True)
    right = read_image(work / "rectify" / cap / "right.png", grey=True)
    cl, _ = detect_board(left, corners)
    cr, _ = detect_board(right, corners)
    if cl is None or cr is None:
        return None
    cr = pair_board_corners(cl, cr)
    x, y = cl[..., 0].ravel(), cl[..., 1].ravel()
    z = g.f_px * g.baseline_mm / (x - cr[..., 0].ravel() + g.doffs_px)
    p = np.c_[(x - g.cx_px) * z / g.f_px, (y - g.cy_px) * z / g.f_px, z]
    centre = p.mean(0)
    normal = np.linalg.svd(p - centre)[2][2]
    rms = float(np.sqrt(np.mean(((p - centre) @ normal) ** 2)))
    rows, cols = cl.shape[:2]
    outer = []
    for i, j in ((0, 0), (0, cols - 1), (rows - 1, cols - 1), (rows - 1, 0)):
        di, dj = (1 if i == 0 else -1), (1 if j == 0 else -1)
        # one square beyond the corner along both grid directions
        outer.append(cl[i, j] + (cl[i, j] - cl[i + di, j]) + (cl[i, j] - cl[i, j + dj]))
    mask = np.zeros(left.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.round(np.array(outer)).astype(np.int32), 1)
    return centre, normal, rms, mask > 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("captures")
    ap.add_argument("--corners", default="4x6", help="inner corners, COLSxROWS")
    args = ap.parse_args(argv)
    corners = tuple(int(v) for v in args.corners.split("x"))
    pooled = {k: [] for k in SETTINGS}
    for cap in args.captures.split(","):
        found = board_plane(args.work, cap, corners)
        if found is None:
            print(f"{cap}: no board in both rectified images")
            continue
        centre, normal, corner_rms, mask = found
        g = read_geometry(args.work / "rectify" / cap / "stereo.yaml")
        cloud = read_points(args.work / "triangulate" / cap / "points.ply")
        maps = tuple(read_pfm(args.work / stage / cap / "disparity.pfm")
                     for stage in ("planefill", "match"))
        on_board = mask[cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]]
        line = [f"{cap}: board {int(mask.sum())} px, corners {corner_rms:.2f} mm off their plane"]
        for name, opts in SETTINGS.items():
            sel = (cloud.with_depth_sigma(maps, g, opts).trusted > 0) & on_board
            dist = np.abs((cloud.points_mm[sel] - centre) @ normal)
            pooled[name].append(dist)
            far = 100 * np.mean(dist > 0.02 * cloud.points_mm[sel, 2])
            line.append(f"{name}: {int(sel.sum())} trusted ({100 * sel.sum() / mask.sum():.0f} % "
                        f"of the board), RMS {np.sqrt(np.mean(dist ** 2)):.2f} mm, "
                        f"> 2 % of Z {far:.2f} %")
        print(" | ".join(line))
    for name, parts in pooled.items():
        d = np.concatenate(parts) if parts else np.zeros(0)
        if len(d):
            print(f"{name} pooled: {len(d)} points, RMS {np.sqrt(np.mean(d ** 2)):.2f} mm, "
                  f"p95 {np.percentile(d, 95):.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
