"""Benchmark of the automatic search range (workflow.core.search_range) on real data.

Prints (markdown) the tables of docs/matching.md, "Automatic search range":

1. SIFT against ORB keypoints on the Middlebury 2014 scenes: matches kept, share within 1 px
   of the ground truth, 95th percentile of |dy| of the right matches, seconds;
2. the epipolar band: share of right and wrong matches kept by each |dy| bound (all scenes);
3. the choice of percentile and margins by two-fold cross-validation: each fold's rule-chosen
   setting, measured on the other fold, then the setting chosen on all scenes;
4. per scene, the shipped defaults: the share of ground-truth disparities inside the range and
   the range's width against calib.txt's ``ndisp`` (2014) or the ground truth's extent;
5. the ranges found on the Bumblebee2 scenes (no ground truth) after calibrating
   ``calib/bumblebee2`` and rectifying each pair;
6. what each range does to the default matcher on the 2014 scenes: bad-2 and seconds with
   ``[0, ndisp)``, the automatic range, and the former default (a quarter of the width).

Ground-truth scenes: the Middlebury folders of ``--data`` (2014 quarter with calib.txt, so
``doffs`` is known; 2001, 2003, 2005/2006 without, taken as ``doffs = 0``).

Usage::

    .venv/bin/python bench/bench_search_range.py [--data ../shared/data] [--skip-bumblebee]
        [--skip-matching]
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core.search_range import SearchRangeOptions, feature_matches, range_from_disparities
from workflow.io.middlebury import find_scenes, load_scene

ROOTS = ("middlebury_2014_quarter", "middlebury_2005_2006_third", "middlebury_2003",
         "middlebury_2001")
#: Fold A of the cross-validation, by a mechanical rule, not by results: every other scene of
#: each dataset in alphabetical order (the first included), the 2003 teddy with the 2014 Teddy
#: (the same scene); Art (2005) and ArtL (2014) fall together in fold B. Fold B is the rest.
FOLD_A = {"Adirondack", "Motorcycle", "Playroom", "Teddy", "teddy", "Aloe", "Baby1", "Bowling1",
          "Flowerpots", "Midd1", "barn1", "tsukuba"}
#: The grids a setting is chosen from (percentile p means the p-th and the (100-p)-th). FULL
#: tunes everything; FACTORS only the two depth factors, with the percentiles (1/99) and the
#: pixel margin (4 px) fixed beforehand for their reasons (docs/matching.md).
GRID_FULL = {"low_pct": (0.5, 1.0, 2.0), "far_factor": (1.0, 1.25, 1.5, 2.0, 2.5, 3.0),
             "near_factor": (1.0, 1.1, 1.25, 1.5), "margin_px": (0.0, 2.0, 4.0, 8.0)}
GRID_FACTORS = {**GRID_FULL, "low_pct": (1.0,), "margin_px": (4.0,)}
#: The rule: the narrowest setting (mean width over the ground truth's extent) that keeps at
#: least this share of the ground truth inside the range in every scene of the fold (the
#: bar of issue 15's brief: 99 %).
RULE_MIN_INSIDE = 0.99
WIDE_DY_PX = 4.0        # matches are collected within this band, then cut to each bound


def load(data: Path) -> list[dict]:
    """Per scene: name, images, matches (within WIDE_DY_PX), ground truth, width, floor,
    ndisp."""
    out = []
    wide = SearchRangeOptions(max_dy_px=WIDE_DY_PX)
    for root in ROOTS:
        for files in find_scenes(data / root):
            s = load_scene(files)
            floor = -s.calib.doffs_px if s.calib is not None else 0.0
            t0 = time.perf_counter()
            m = feature_matches(s.left, s.right, floor_px=floor, opts=wide)
            seconds = time.perf_counter() - t0
            out.append(dict(name=files.name, scene=files.folder.name, left=s.left, right=s.right,
                            matches=m, gt_at=_gt_at(s.gt, m), gt=s.gt[np.isfinite(s.gt)],
                            gt_image=s.gt, seconds=seconds,
                            width=s.left.shape[1], floor=floor,
                            ndisp=s.calib.ndisp if s.calib is not None else None))
    return out


def scene_range(x: dict, opts: SearchRangeOptions):
    d = x["matches"][np.abs(x["matches"][:, 3]) <= opts.max_dy_px, 2]
    return range_from_disparities(d, x["width"], floor_px=x["floor"], opts=opts)


def inside(x: dict, r) -> float:
    return float(np.mean((x["gt"] >= r.d_min) & (x["gt"] < r.d_max)))


def extent(x: dict) -> float:
    return float(x["gt"].max() - x["gt"].min())


def _gt_at(gt: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Ground truth at the matches' left pixels (nearest pixel)."""
    return gt[np.rint(m[:, 1]).astype(int), np.rint(m[:, 0]).astype(int)]


def detector_table(scenes: list[dict]) -> None:
    print("## 1. SIFT against ORB (Middlebury 2014)\n")
    print("| scene | SIFT matches | within 1 px | abs(dy) p95 of those | s | ORB matches "
          "| within 1 px | abs(dy) p95 of those | s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for x in (x for x in scenes if x["ndisp"] is not None):
        cells = []
        for opts in (SearchRangeOptions(), SearchRangeOptions(detector="orb")):
            t0 = time.perf_counter()
            m = feature_matches(x["left"], x["right"], floor_px=x["floor"], opts=opts)
            sec = time.perf_counter() - t0
            at = _gt_at(x["gt_image"], m)
            ok = np.isfinite(at)
            right = np.abs(m[ok, 2] - at[ok]) <= 1.0
            cells += [f"{len(m)}", f"{right.mean():.1%}",
                      f"{np.percentile(np.abs(m[ok][right, 3]), 95):.2f}", f"{sec:.2f}"]
        print(f"| {x['scene']} | " + " | ".join(cells) + " |")
    print()


def band_table(scenes: list[dict]) -> None:
    m = np.concatenate([x["matches"] for x in scenes])
    at = np.concatenate([x["gt_at"] for x in scenes])
    ok = np.isfinite(at)
    err, ady = np.abs(m[:, 2] - at), np.abs(m[:, 3])
    right, wrong = ok & (err <= 1.0), ok & (err > 3.0)
    print(f"## 2. The epipolar band ({len(scenes)} scenes, {ok.sum()} SIFT matches with ground "
          f"truth within |dy| <= {WIDE_DY_PX:g} px)\n")
    print("| abs(dy) bound (px) | right matches kept (err <= 1 px) | wrong kept (err > 3 px) "
          "| wrong share of kept |")
    print("|---:|---:|---:|---:|")
    for t in (0.5, 1.0, 1.5, 2.0, 3.0, WIDE_DY_PX):
        kept = ok & (ady <= t)
        print(f"| {t:g} | {np.mean(ady[right] <= t):.2%} | {np.mean(ady[wrong] <= t):.1%} | "
              f"{np.sum(wrong & kept) / kept.sum():.1%} |")
    print()


def _settings(grid: dict):
    for lp, kf, kn, mp in itertools.product(*grid.values()):
        yield replace(SearchRangeOptions(), low_pct=lp, high_pct=100 - lp, far_factor=kf,
                      near_factor=kn, margin_px=mp)


def evaluate(scenes: list[dict], opts: SearchRangeOptions) -> tuple[float, float, float]:
    """(worst share inside, mean share inside, mean width / ground-truth extent)."""
    rs = [scene_range(x, opts) for x in scenes]
    cov = [inside(x, r) for x, r in zip(scenes, rs)]
    wid = [(r.d_max - r.d_min) / extent(x) for x, r in zip(scenes, rs)]
    return min(cov), float(np.mean(cov)), float(np.mean(wid))


def choose(scenes: list[dict], grid: dict) -> SearchRangeOptions:
    scored = [(evaluate(scenes, o), o) for o in _settings(grid)]
    ok = [(e, o) for e, o in scored if e[0] >= RULE_MIN_INSIDE]
    return min(ok, key=lambda eo: eo[0][2])[1]


def _describe(o: SearchRangeOptions) -> str:
    return (f"percentiles {o.low_pct:g}/{o.high_pct:g}, far x{o.far_factor:g}, near "
            f"x{o.near_factor:g}, {o.margin_px:g} px")


def choice_table(scenes: list[dict]) -> None:
    a = [x for x in scenes if x["scene"] in FOLD_A]
    b = [x for x in scenes if x["scene"] not in FOLD_A]
    print("## 3. Choosing the percentile and the margins (two-fold cross-validation)\n")
    print(f"Rule: the narrowest setting of the grid whose worst scene keeps >= "
          f"{RULE_MIN_INSIDE:.0%} of its ground truth inside (width: the range's width over the "
          f"ground truth's extent, max - min, averaged over the scenes).\n")
    print(f"Fold A ({len(a)}): {', '.join(x['name'] for x in a)}.  \nFold B ({len(b)}): "
          f"{', '.join(x['name'] for x in b)}.\n")
    print("| grid | chosen on | setting | on its fold: worst / mean inside, width | held out: "
          "worst / mean inside, width |")
    print("|---|---|---|---|---|")
    for gname, grid in (("everything", GRID_FULL), ("depth factors", GRID_FACTORS)):
        for name, fit, held in (("A", a, b), ("B", b, a), ("A + B", scenes, [])):
            o = choose(fit, grid)
            e = evaluate(fit, o)
            h = evaluate(held, o) if held else None
            print(f"| {gname} | {name} | {_describe(o)} | {e[0]:.2%} / {e[1]:.2%}, {e[2]:.2f} x | "
                  + (f"{h[0]:.2%} / {h[1]:.2%}, {h[2]:.2f} x |" if h else "– |"))
    print(f"\nGrid 'everything': {GRID_FULL}; 'depth factors': {GRID_FACTORS}.\n")
    d = SearchRangeOptions()
    for name, part in (("A", a), ("B", b), ("A + B", scenes)):
        e = evaluate(part, d)
        print(f"Shipped defaults ({_describe(d)}) on {name}: worst {e[0]:.2%}, mean {e[1]:.2%} "
              f"inside, width {e[2]:.2f} x.  ")
    print()


def scene_table(scenes: list[dict]) -> None:
    o = SearchRangeOptions()
    print(f"## 4. The shipped defaults per scene ({_describe(o)})\n")
    print("| scene | fold | matches | ground truth (px) | automatic range (px) | inside | "
          "width | ndisp | width / ndisp | a quarter of the width (before) |")
    print("|---|---|---:|---|---|---:|---:|---:|---:|---:|")
    for x in scenes:
        r = scene_range(x, o)
        w, nd = r.d_max - r.d_min, x["ndisp"]
        quarter = 16 * -(-x["width"] // 64)          # the former default, to 16 px
        print(f"| {x['name']} | {'A' if x['scene'] in FOLD_A else 'B'} | {r.matches} | "
              f"{x['gt'].min():.1f} .. {x['gt'].max():.1f} | {r.d_min} .. {r.d_max} | "
              f"{inside(x, r):.2%} | {w} | {nd or '–'} | {f'{w / nd:.2f}' if nd else '–'} | "
              f"{quarter} |")
    print()


def matching_table(data: Path) -> None:
    """bad-2 (non-occluded) and seconds of the default ``window`` method on the 2014 scenes
    with three ranges: calib.txt's ndisp (the benchmark's), the automatic one and the former
    default (a quarter of the width)."""
    from workflow.core.evaluation import disparity_errors
    from workflow.core.search_range import search_range
    from workflow.core.stereo_methods import METHODS

    print("## 6. Matching with each range (method `window`, Middlebury 2014, bad-2 % over "
          "non-occluded pixels, seconds)\n")
    print("| scene | [0, ndisp) | automatic | [0, width / 4) |")
    print("|---|---|---|---|")
    for files in find_scenes(data / ROOTS[0]):
        s = load_scene(files)
        auto = search_range(s.left, s.right, floor_px=-s.calib.doffs_px)
        cells = []
        for lo, hi in ((0, s.max_disp), (auto.d_min, auto.d_max),
                       (0, 16 * -(-s.left.shape[1] // 64))):
            t0 = time.perf_counter()
            d = METHODS["window"](s.left, s.right, lo, hi).disparity
            sec = time.perf_counter() - t0
            cells.append(f"{disparity_errors(d, s.gt, s.nonocc)['bad2']:.1f} % ({hi - lo} px, "
                         f"{sec:.1f} s)")
        print(f"| {files.folder.name} | " + " | ".join(cells) + " |")
    print()


def bumblebee_table(data: Path) -> None:
    import cv2

    from workflow.core.rectify import rectification, rectify_maps
    from workflow.core.search_range import search_range
    from workflow.io.calibration_io import read_calibration
    from workflow.io.images import read_image
    from workflow.stages.calibrate import calibrate_session

    c = read_calibration(calibrate_session(REPO / "calib" / "bumblebee2") / "calibration.yaml")
    rect = rectification(c.K1, c.D1, c.K2, c.D2, c.R, c.T, c.image_size)
    maps = (rectify_maps(c.K1, c.D1, rect.R1, rect.P1, c.image_size),
            rectify_maps(c.K2, c.D2, rect.R2, rect.P2, c.image_size))
    g = rect.geometry()
    print(f"## 5. Bumblebee2 scenes (calib/bumblebee2, f = {g.f_px:.1f} px, B = "
          f"{g.baseline_mm:.2f} mm; no ground truth)\n")
    print("| scene | matches | automatic range (px) | depth range (m) | matched disparities "
          "p1 .. p99 (px) | s |")
    print("|---|---:|---|---|---|---:|")
    for left in sorted((data / "boofcv_bumblebee2" / "scenes").glob("*_left.jpg")):
        name = left.name.removesuffix("_left.jpg")
        pair = [cv2.remap(read_image(p, grey=True), *mp, cv2.INTER_LINEAR)
                for p, mp in ((left, maps[0]), (left.with_name(f"{name}_right.jpg"), maps[1]))]
        t0 = time.perf_counter()
        r = search_range(*pair, floor_px=-g.doffs_px)
        sec = time.perf_counter() - t0
        if not r.found:
            print(f"| {name} | {r.matches} | none: {r.reason} | | | {sec:.2f} |")
            continue
        fb = g.f_px * g.baseline_mm
        near = fb / (r.d_max + g.doffs_px) / 1000
        far = fb / (r.d_min + g.doffs_px) / 1000 if r.d_min + g.doffs_px > 0 else float("inf")
        lo, hi = np.percentile(r.disparities, [1, 99])
        print(f"| {name} | {r.matches} | {r.d_min} .. {r.d_max} | {near:.2f} .. {far:.2f} | "
              f"{lo:.1f} .. {hi:.1f} | {sec:.2f} |")
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("WORKFLOW_SHARED_DATA",
                                                     str(REPO.parent / "shared" / "data")))
    ap.add_argument("--skip-bumblebee", action="store_true")
    ap.add_argument("--skip-matching", action="store_true", help="leave out section 6 (slow)")
    args = ap.parse_args(argv)
    scenes = load(Path(args.data))
    detector_table(scenes)
    band_table(scenes)
    choice_table(scenes)
    scene_table(scenes)
    if not args.skip_bumblebee:
        bumblebee_table(Path(args.data))
    if not args.skip_matching:
        matching_table(Path(args.data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
