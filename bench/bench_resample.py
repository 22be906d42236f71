"""How the matcher and the fill hold when the views are resampled or compressed, as real captures are.

Middlebury's pairs are rectified by the dataset: the matcher sees the camera's own pixels. A rig's
captures reach it through the rectification, a bilinear resampling that blurs each view and
lowers its noise by an amount that depends on the sub-pixel phase, and often as JPEGs. This bench
runs the visible scenes (fold A = 2014 quarter + 2003, fold B = 2001 + 2005/06, as
bench_crossval.py) under such changes, both views alike, so the ground truth stays valid:

- ``png``: the files as they are;
- ``shift S``: both views moved by (S, 0.78 S) px with bilinear interpolation (cv2.warpAffine,
  border replicated): the rectification's blur and noise smoothing without its geometry (the
  disparity is unchanged, the truth moves by under a pixel, which bad-2 does not see);
- ``jpeg Q``: both views through OpenCV's JPEG encoder at quality Q (the block grid kept);
- ``jpeg Q + shift S``: compressed, then resampled (a JPEG rig after rectification).

Per condition and fold it prints the mean over the scenes of: OpenCV SGBM (3-way, the baseline,
run in the same loop) and ``window`` non-occluded bad-2 with missing = bad, the default
pipeline's (``window`` + plane fill) bad-2 over all pixels with truth, and its density.
``--set KEY=VALUE`` sets ``FillOptions`` fields for the fill (e.g. ``--set behind_share=0.5``).

Usage::

    nice .venv/bin/python bench/bench_resample.py [--data ../shared/data] [--only SUBSTR]
        [--conditions png,shift0.37,jpeg90] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from fill_diagnosis import FOLDS, _scenes

from workflow.core.fill_options import FillOptions
from workflow.core.mondrian import fill, range_top
from workflow.core.stereo_methods import METHODS
from workflow.io.middlebury import load_scene

DEFAULT_CONDITIONS = "png,shift0.21,shift0.37,shift0.5,jpeg90,jpeg75,jpeg90+shift0.37"


def degrade(img: np.ndarray, condition: str) -> np.ndarray:
    """``img`` under ``condition`` (``png``, ``shiftS``, ``jpegQ`` or ``jpegQ+shiftS``)."""
    for part in condition.split("+"):
        if part.startswith("jpeg"):
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(part[4:])])
            assert ok
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        elif part.startswith("shift"):
            s = float(part[5:])
            m = np.float32([[1, 0, s], [0, 1, 0.78 * s]])
            img = cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REPLICATE)
        elif part != "png":
            raise SystemExit(f"unknown condition {part!r}: use png, shiftS, jpegQ or jpegQ+shiftS")
    return img


def nonocc_bad2(d: np.ndarray, s) -> float:
    m = s.nonocc & s.has_gt
    with np.errstate(invalid="ignore"):
        return 100.0 * float(np.mean(~(np.abs(d[m] - s.gt[m]) <= 2)))


def scene_row(s, condition: str, opts: FillOptions) -> list[float]:
    left, right = degrade(s.left, condition), degrade(s.right, condition)
    sgbm = METHODS["opencv-sgbm"](left, right, s.min_disp, s.max_disp).disparity
    win = METHODS["window"](left, right, s.min_disp, s.max_disp)
    dense, _ = fill(left, right, win.disparity, win.confidence, s.min_disp,
                    range_top(s.max_disp), opts)
    has = s.has_gt
    with np.errstate(invalid="ignore"):
        all_bad = 100.0 * float(np.mean(~(np.abs(dense[has] - s.gt[has]) <= 2)))
    density = 100.0 * float((np.isfinite(dense) & (dense >= s.min_disp)
                             & (dense < s.max_disp))[has].mean())
    return [nonocc_bad2(sgbm, s), nonocc_bad2(win.disparity, s), all_bad, density]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--only", default="")
    ap.add_argument("--conditions", default=DEFAULT_CONDITIONS)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    kw = {k: ast.literal_eval(v) for k, v in (x.split("=", 1) for x in args.set)}
    opts = replace(FillOptions(), **kw)
    conditions = args.conditions.split(",")
    scenes = [(fold, load_scene(files)) for fold, files in _scenes(args.data, args.only)]
    if not scenes:
        print(f"no Middlebury scenes under {args.data}", file=sys.stderr)
        return 1
    print(f"fill options changed: {kw or 'none'}\n")
    print("| condition | fold | SGBM non-occ bad-2 | window non-occ bad-2 | window / SGBM "
          "| default bad-2 (all) | density |")
    print("|---|---|---|---|---|---|---|")
    for cond in conditions:
        rows = {f: [] for f in FOLDS}
        for fold, s in scenes:
            rows[fold].append(scene_row(s, cond, opts))
            print(f"  {cond} {s.name}: " + " ".join(f"{v:.2f}" for v in rows[fold][-1]),
                  file=sys.stderr, flush=True)
        for fold, r in rows.items():
            if r:
                m = np.mean(r, 0)
                print(f"| {cond} | {fold} | {m[0]:.2f} % | {m[1]:.2f} % | {m[1] / m[0]:.3f} "
                      f"| {m[2]:.2f} % | {m[3]:.2f} % |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
