"""Where a capture's mesh loses the image: the first stage (and rule) that drops each pixel.

For each capture of a finished run (its ``work`` folder: match, planefill, triangulate, mesh),
every pixel of the rectified left image is put in one class, in pipeline order:

- ``no point``: no disparity after the plane fill, or no point in points.ply (depth range,
  outlier filters);
- the trust rules (``workflow.core.depth_trust.TRUST_CAUSES``, recomputed from points.ply with
  the default ``TrustOptions`` or ``--set``): ``plane_fill``, ``interpolated``,
  ``match_noise`` (a match whose noise alone is over the bound), ``depth_step`` (the straddle
  term of a discontinuity within the support radius); recomputed on the points that points.ply
  kept, whereas the stage's ring rule also saw the outliers it removed afterwards, so on the
  Middlebury scenes 0-11 points in 10^5 get another flag than the stage gave them;
- the mesh stage: ``no face`` (trusted, but the grid's jump / slant test leaves it without a
  triangle), ``small piece`` (in a piece that ``min_component_faces`` or
  ``min_component_share`` removes);
- ``meshed``.

It also says for each pixel whether the match stage gave it a value (``matched``: finite in
match/disparity.pfm, a match or the scanline fill-in; source code 3 is the latter). Regions
(``--region NAME:r0,r1,c0,c1[:lo,hi]``: a box of rows and columns, optionally only the pixels of
grey level lo..hi) get the same shares, so a user can follow a part of the scene (a wall, a
chair's legs) through the stages. ``--png DIR`` writes each capture's classes over its image.

Usage::

    .venv/bin/python bench/rig_loss.py WORK chair01,chair02 [--region legs:255,400,345,375:0,70]
        [--set ring_radius_px=0] [--png /tmp/loss]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core import mesh as M
from workflow.core.depth_trust import TRUST_CAUSES, TrustOptions
from workflow.io.images import read_pfm
from workflow.io.points_io import read_points
from workflow.io.rectified import read_geometry

CLASSES = ("no point",) + TRUST_CAUSES[2:] + ("no face", "small piece", "meshed")
#: BGR colours of the classes in the PNG (meshed: the photograph itself)
COLOURS = ((0, 0, 0), (0, 165, 255), (255, 0, 255), (0, 0, 255), (255, 0, 0), (0, 255, 255),
           (255, 255, 0), None)


def classes(work: Path, cap: str, opts: TrustOptions) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) class index into CLASSES per pixel, and (H, W) bool: the match stage kept it."""
    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    w, h = g.image_size
    disp = read_pfm(work / "planefill" / cap / "disparity.pfm") \
        if (work / "planefill" / cap).is_dir() else read_pfm(work / "match" / cap / "disparity.pfm")
    match = read_pfm(work / "match" / cap / "disparity.pfm")
    cloud = read_points(work / "triangulate" / cap / "points.ply")
    cloud = cloud.with_depth_sigma((disp, match if disp is not match else None), g, opts)
    rc = cloud.pixel_rc
    out = np.zeros((h, w), np.uint8)                         # no point
    cause = cloud.trust_cause.astype(np.int64)
    # trusted (0) and ring-confirmed (1) go on to the mesh; the others keep their cause
    out[rc[:, 0], rc[:, 1]] = np.where(cause >= 2, cause - 1, 0)
    ok = cloud.trusted > 0
    mesh = M.grid_mesh(cloud, g)
    mopt = M.MeshOptions()
    kept, _ = M.clean_mesh(mesh, min_component_faces=0, min_component_share=0.0)
    final, _ = M.clean_mesh(mesh, min_component_faces=mopt.min_component_faces,
                            min_component_share=mopt.min_component_share)
    in_face = _vertex_mask(mesh, kept, len(cloud))
    in_final = _vertex_mask(mesh, final, len(cloud))
    n = len(CLASSES)
    cls = np.where(in_final, n - 1, np.where(in_face, n - 2, n - 3))
    out[rc[ok, 0], rc[ok, 1]] = cls[ok]
    return out, np.isfinite(match)


def _vertex_mask(mesh, cleaned, n: int) -> np.ndarray:
    """(n,) bool: the points of ``mesh`` that are vertices of ``cleaned`` (clean_mesh keeps the
    order of the vertices it keeps, so a vertex is found by its coordinates)."""
    v = np.asarray(mesh.vertices_mm)
    keep = np.zeros(n, bool)
    if not len(cleaned.vertices_mm):
        return keep
    key = {tuple(p) for p in np.asarray(cleaned.vertices_mm).round(6).tolist()}
    keep[:] = [tuple(p) in key for p in v.round(6).tolist()]
    return keep


def shares(cls: np.ndarray, matched: np.ndarray, mask: np.ndarray | None = None) -> str:
    m = np.ones(cls.shape, bool) if mask is None else mask
    n = max(int(m.sum()), 1)
    parts = [f"{name} {100 * np.sum(cls[m] == i) / n:.1f}" for i, name in enumerate(CLASSES)]
    return f"{n} px; matched {100 * matched[m].sum() / n:.0f} %; " + ", ".join(parts) + " %"


def region_mask(spec: str, left_grey: np.ndarray) -> tuple[str, np.ndarray]:
    name, box, *grey = spec.split(":")
    r0, r1, c0, c1 = (int(v) for v in box.split(","))
    m = np.zeros(left_grey.shape, bool)
    m[r0:r1, c0:c1] = True
    if grey:
        lo, hi = (int(v) for v in grey[0].split(","))
        m &= (left_grey >= lo) & (left_grey <= hi)
    return name, m


def legend(width: int) -> np.ndarray:
    """A strip naming the colours of the classes (meshed: the photograph shows through)."""
    import cv2

    strip = np.full((28, width, 3), 255, np.uint8)
    x = 6
    for name, col in zip(CLASSES, COLOURS):
        if col is None:
            name = "meshed: photograph"
        else:
            cv2.rectangle(strip, (x, 7), (x + 14, 21), col, -1)
            x += 18
        cv2.putText(strip, name, (x, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        x += int(cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0]) + 14
    return strip


def main(argv=None) -> int:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("work")
    ap.add_argument("captures", help="comma-separated")
    ap.add_argument("--region", action="append", default=[],
                    help="NAME:r0,r1,c0,c1[:lo,hi] (applies to the first capture)")
    ap.add_argument("--set", action="append", default=[], help="TrustOptions NAME=VALUE")
    ap.add_argument("--png")
    args = ap.parse_args(argv)
    opts = TrustOptions()
    for s in args.set:
        k, v = s.split("=", 1)
        cur = getattr(opts, k)
        opts = dataclasses.replace(opts, **{k: None if v == "null" else
                                            type(cur if cur is not None else 1.0)(v)})
    work = Path(args.work)
    for i, cap in enumerate(args.captures.split(",")):
        cls, matched = classes(work, cap, opts)
        print(f"{cap}: {shares(cls, matched)}")
        left = cv2.imread(str(work / "rectify" / cap / "left.png"))
        grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
        for spec in args.region if i == 0 else []:
            name, m = region_mask(spec, grey)
            print(f"  {name}: {shares(cls, matched, m)}")
        if args.png:
            img = left.copy()
            for k, col in enumerate(COLOURS):
                if col is not None:
                    sel = cls == k
                    img[sel] = (0.35 * img[sel] + 0.65 * np.array(col)).astype(np.uint8)
            Path(args.png).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(Path(args.png) / f"{cap}_loss.png"),
                        np.vstack([np.hstack([left, img]), legend(2 * left.shape[1])]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
