"""What the trusted points that miss Middlebury's ground truth are (docs/triangulation.md,
"The constants against today's matcher").

Reads the projects that ``bench/bench_mesh_truth.py`` ran (``--work`` = its ``<work>/after``).
Per scene, for the trusted points with ground truth whose depth is off by more than 2 %: their
source codes, the size and sign of their disparity error, how many lie in connected patches, and
the bad share of the trusted points by matching confidence, by distance to the nearest depth
discontinuity (3 x 3 median of the planefill and of the match disparity, pairs of 4-neighbours
more than 1 px apart) and by distance to the nearest pixel the matcher rejected.

``--set NAME=VALUE`` (TrustOptions fields, repeatable) recomputes the trust flag with other
constants, offline, and prints per scene the bad share / trusted share; ``--rig WORK`` does the
same for another project's work folder (no ground truth: the trusted share per capture only).
``--png DIR`` writes each scene's trusted points over its left image (green within 2 %, red not).

Usage::

    .venv/bin/python bench/trust_diagnosis.py --work /tmp/mesh_truth/after
        [--set support_radius_px=8 --set matched_sigma_px=0.35] [--rig projects/bumblebee2/work]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core.depth_trust import DISCONTINUITY_PX, TrustOptions, depth_sigma
from workflow.core.matching import valid_median
from workflow.io.images import read_pfm
from workflow.io.mesh_io import read_ply
from workflow.io.rectified import read_geometry


def distance_to(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (px) from every pixel to the nearest True pixel of ``mask``."""
    import cv2

    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)


def jump_pixels(disp: np.ndarray) -> np.ndarray:
    """Pixels of a 4-neighbour pair more than DISCONTINUITY_PX apart on the 3 x 3 median."""
    med = valid_median(disp.astype(np.float32), 3).astype(np.float64)
    out = np.zeros(disp.shape, bool)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            step = np.abs(np.diff(med, axis=axis))
            big = np.isfinite(step) & (step > DISCONTINUITY_PX)
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            out[tuple(lo)] |= big
            out[tuple(hi)] |= big
    return out


def load_capture(work: Path, cap: str) -> dict:
    """The triangulate stage's points of one capture with the maps their trust came from."""
    v, _, a, _ = read_ply(work / "triangulate" / cap / "points.ply")
    sup = work / "planefill" / cap / "plane_support.pfm"
    return {"z": v[:, 2].astype(np.float64), "attrs": a,
            "rc": np.stack([a["row"], a["col"]], 1).astype(np.int64),
            "geom": read_geometry(work / "rectify" / cap / "stereo.yaml"),
            "disp": read_pfm(work / "planefill" / cap / "disparity.pfm"),
            "match": read_pfm(work / "match" / cap / "disparity.pfm"),
            "support": read_pfm(sup) if sup.is_file() else None}


def trusted(c: dict, opts: TrustOptions | None) -> np.ndarray:
    """The stage's own flag (opts None) or the flag recomputed with ``opts``."""
    if opts is None:
        return c["attrs"]["trusted"] == 1
    a = c["attrs"]
    ds = depth_sigma(c["z"], c["rc"], a["source"], a["confidence"], (c["disp"], c["match"]),
                     c["geom"], opts, c["support"])
    return ds.trusted.astype(bool)


def bins(label: str, value, t, bad, edges) -> str:
    parts = []
    for lo, hi in itertools.pairwise(edges):
        b = t & (value >= lo) & (value < hi)
        parts.append(f"[{lo:g}, {hi:g}) {100 * bad[b].mean():.1f} % of {b.sum()}" if b.any()
                     else f"[{lo:g}, {hi:g}) -")
    return f"  {label}: " + "; ".join(parts)


def diagnose(c: dict, gt: np.ndarray, name: str, png_dir: Path | None) -> None:
    import cv2

    a, (r, col) = c["attrs"], c["rc"].T
    g = c["geom"]
    d_gt = gt[r, col]
    ok = np.isfinite(d_gt)
    z_gt = g.f_px * g.baseline_mm / (d_gt + g.doffs_px)
    with np.errstate(invalid="ignore"):
        bad = ok & (np.abs(c["z"] - z_gt) > 0.02 * z_gt)
    t = trusted(c, None) & ok
    tb = t & bad
    err = c["disp"][r, col] - d_gt
    print(f"{name}: {tb.sum()} of {t.sum()} trusted points off by > 2 % "
          f"({100 * tb.sum() / max(t.sum(), 1):.2f} %)")
    print("  their sources:", {int(k): int(n) for k, n in zip(*np.unique(a["source"][tb],
                                                                          return_counts=True))})
    bound = 0.02 * (d_gt[t] + g.doffs_px)
    print(f"  |error| px 10/50/90 %: {np.round(np.percentile(np.abs(err[tb]), [10, 50, 90]), 2)}"
          f" (2 % of depth = {np.median(bound):.2f} px median); too near: "
          f"{100 * np.mean(err[tb] > 0):.0f} %")
    mask = np.zeros(gt.shape, np.uint8)
    mask[r[tb], col[tb]] = 1
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    print(f"  in patches of >= 50 px: {area[area >= 50].sum() / max(tb.sum(), 1):.0%}")
    print(bins("by confidence", a["confidence"], t, bad, (0, .5, .7, .8, .9, .95, 1.01)))
    jd = np.minimum(distance_to(jump_pixels(c["disp"])), distance_to(jump_pixels(c["match"])))
    print(bins("by distance to a discontinuity, px", jd[r, col], t, bad,
               (0, 7, 9, 12, 16, 25, 1e9)))
    hd = distance_to(~np.isfinite(c["match"]))
    print(bins("by distance to a rejected match, px", hd[r, col], t, bad, (0, 3, 6, 10, 20, 1e9)))
    if png_dir is not None:
        png_dir.mkdir(parents=True, exist_ok=True)
        img = cv2.imread(str(c["work"] / "rectify" / name / "left.png"), cv2.IMREAD_GRAYSCALE)
        out = np.dstack([img // 2] * 3)
        out[r[t & ~bad], col[t & ~bad]] = (0, 140, 0)
        out[r[tb], col[tb]] = (0, 0, 255)
        cv2.imwrite(str(png_dir / f"{name}_trusted_bad.png"), out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_data = os.environ.get("WORKFLOW_SHARED_DATA", str(REPO.parent / "shared" / "data"))
    ap.add_argument("--data", default=default_data)
    ap.add_argument("--work", default="/tmp/mesh_truth/after")
    ap.add_argument("--set", action="append", default=[], help="TrustOptions NAME=VALUE")
    ap.add_argument("--rig", help="another project's work folder (trusted share only)")
    ap.add_argument("--png", help="folder for the over-the-photograph PNGs")
    args = ap.parse_args(argv)
    root = Path(args.data) / "middlebury_2014_quarter"
    if not root.is_dir():
        print(f"{root}: no Middlebury data; fix --data", file=sys.stderr)
        return 2
    fields = {f.name: f for f in dataclasses.fields(TrustOptions)}
    changes = {}
    for item in args.set:
        key, _, value = item.partition("=")
        if key not in fields:
            print(f"--set {item}: no TrustOptions field {key!r}; fix the name", file=sys.stderr)
            return 2
        changes[key] = type(getattr(TrustOptions(), key))(value)
    opts = TrustOptions(**changes) if changes else None
    work = Path(args.work)
    for scene in sorted(p.name for p in work.iterdir() if (root / p.name).is_dir()):
        c = load_capture(work / scene / "work", scene)
        c["work"] = work / scene / "work"
        gt = read_pfm(root / scene / "disp0GT.pfm")
        if opts is None:
            diagnose(c, gt, scene, Path(args.png) if args.png else None)
        else:
            g = c["geom"]
            d_gt = gt[c["rc"][:, 0], c["rc"][:, 1]]
            z_gt = g.f_px * g.baseline_mm / (d_gt + g.doffs_px)
            t = trusted(c, opts)
            j = t & np.isfinite(d_gt)
            with np.errstate(invalid="ignore"):
                bad = np.abs(c["z"][j] - z_gt[j]) > 0.02 * z_gt[j]
            print(f"{scene}: bad {100 * bad.mean():.1f} % of trusted, trusted "
                  f"{100 * t.mean():.1f} % of points")
    if args.rig:
        rig = Path(args.rig)
        for cap in sorted(p.name for p in (rig / "triangulate").iterdir() if p.is_dir()):
            t = trusted(load_capture(rig, cap), opts)
            print(f"{cap}: trusted {100 * t.mean():.1f} % of points")
    return 0


if __name__ == "__main__":
    sys.exit(main())
