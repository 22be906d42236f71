"""Cross-validation of the semi-global matcher's parameters (issue 14, part 4).

The visible Middlebury scenes are split into two folds by collection:
A = middlebury_2014_quarter + middlebury_2003, B = middlebury_2001 + middlebury_2005_2006_third.
For each direction, the parameters are chosen on one fold (lowest mean non-occluded bad-2, missing
= bad) among the settings that pass the noisy-wall test (matched pixels of the synthetic
untextured walls, camera noise sigma = 0.5, 1, 2 and 4 grey levels, evenly lit and under a
vertical and a diagonal lighting gradient, bad-2 <= 1 % on each: a hard requirement of the issue,
at sigma = 2, held at every noise level a camera may have), and
reported on the other fold against OpenCV SGBM (3-way) run in the same loop. The default
``window-planefill`` (window + plane fill) is reported on each held-out fold too (bad-2 over all
pixels with ground truth, and density).

Usage::

    nice .venv/bin/python bench/bench_crossval.py [--data ../shared/data] [--quick]
        [--shipped-penalties] [--no-fill] [--method sgm-census --fill-method sgm-planefill]
    nice .venv/bin/python bench/bench_crossval.py --blank     # the blank test's settings only
    nice .venv/bin/python bench/bench_crossval.py --row       # the row-aligned test's settings
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from workflow.core import sgm
from workflow.core.evaluation import disparity_errors
from workflow.core.sgm_options import SgmOptions
from workflow.core.stereo_methods import METHODS
from workflow.io.middlebury import find_scenes, load_scene

FOLDS = {"A": ("middlebury_2014_quarter", "middlebury_2003"),
         "B": ("middlebury_2001", "middlebury_2005_2006_third")}
# the smoothness penalties, per census bit (the data term's unit)
PENALTIES = [(0.125, 1.0), (0.125, 2.0), (0.25, 2.0), (0.25, 4.0)]
QUICK = [(0.125, 2.0), (0.25, 2.0)]
# rejection settings: (texture_sigmas, region_peak_frac, cost_by_density, lr_check_px); the
# speckle filter (100 px) and the peak-ratio test (uniqueness 0.05) were dropped by both folds
# in the earlier runs, and the census cost test alone (max_cost_frac 0.35, 0.45) was never
# chosen: they stay off here
REJECTIONS = list(itertools.product((2.0, 3.0), (0.2, 0.3, 0.4, 1.0), (False, True), (1.0, 2.0)))
REJ_KEYS = ("texture_sigmas", "region_peak_frac", "cost_by_density", "lr_check_px")
#: camera noise of the synthetic walls (grey levels): from a clean sensor, whose noise is below
#: the grey step, to a noisy one; every candidate must keep all of them clean
WALL_SIGMAS = (0.5, 1.0, 2.0, 4.0)
#: lighting of the synthetic walls (grey levels per px in x, y): even, a vertical and a
#: diagonal gradient (tests/test_sgm.py)
WALL_GRADIENTS = ((0.0, 0.0), (0.0, 0.5), (0.5, 0.5))
#: the blank test's settings (blank_snr, blank_peak_frac), the others at their defaults; 0: off
BLANKS = [(0.0, 0.15)] + list(itertools.product((1.66, 2.0), (0.1, 0.15, 0.2)))
BLANK_KEYS = ("blank_snr", "blank_peak_frac")
#: the row-aligned test's settings (row_across_snr, row_margin); row_margin 0: off
ROWS = [(10.0, 0.0)] + list(itertools.product((4.0, 10.0, 20.0), (0.005, 0.01, 0.02)))
ROW_KEYS = ("row_across_snr", "row_margin")


def noisy_wall_bad2(opts) -> float:
    """Worst matched bad-2 (%) over the synthetic walls of tests/test_sgm.py (one per noise
    level of :data:`WALL_SIGMAS` and lighting of :data:`WALL_GRADIENTS`)."""
    from test_sgm import noisy_wall_scene

    worst = 0.0
    for sigma, gradient in itertools.product(WALL_SIGMAS, WALL_GRADIENTS):
        left, right, truth, valid = noisy_wall_scene(sigma, gradient)
        d, _ = sgm.semi_global(left, right, 0, 48, opts)
        ok = np.isfinite(d) & valid
        if ok.any():
            worst = max(worst, 100.0 * float(np.mean(np.abs(d[ok] - truth[ok]) > 2)))
    return worst


def fold_of(name: str) -> str:
    return next(f for f, cols in FOLDS.items() if name.split("/")[0] in cols)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--quick", action="store_true", help="two penalty settings only")
    ap.add_argument("--shipped-penalties", action="store_true",
                    help="the shipped P1, P2 only (chosen by both folds in the runs before)")
    ap.add_argument("--no-fill", action="store_true", help="skip window-planefill")
    ap.add_argument("--defaults-only", action="store_true",
                    help="only the table of the shipped defaults")
    ap.add_argument("--blank", action="store_true",
                    help="cross-validate the blank test's settings (BLANKS) only")
    ap.add_argument("--row", action="store_true",
                    help="cross-validate the row-aligned test's settings (ROWS) only")
    ap.add_argument("--method", default="window",
                    help="matcher of the defaults table (e.g. sgm-census)")
    ap.add_argument("--fill-method", default="window-planefill",
                    help="full pipeline of the defaults table (e.g. sgm-planefill)")
    a = ap.parse_args()
    scenes = [load_scene(f) for f in find_scenes(a.data)
              if f.name.split("/")[0] in sum(FOLDS.values(), ())]
    print(f"# bench_crossval: {len(scenes)} scenes, {time.strftime('%Y-%m-%d %H:%M')}\n")
    penalties = QUICK if a.quick else PENALTIES
    if a.shipped_penalties:
        penalties = [(SgmOptions().p1_per_bit, SgmOptions().p2_per_bit)]
    if a.blank:
        choose_blank(scenes)
        return
    if a.row:
        choose_row(scenes)
        return
    if not a.defaults_only:
        choose(scenes, penalties)
    defaults_table(scenes, a.no_fill, a.method, a.fill_method)


def choose(scenes, penalties):
    """Both directions of the cross-validation (module text)."""
    wall_ok = {}
    for (p1, p2), rej in itertools.product(penalties, REJECTIONS):
        o = replace(SgmOptions(), p1_per_bit=p1, p2_per_bit=p2, **dict(zip(REJ_KEYS, rej)))
        wall_ok[(p1, p2, rej)] = noisy_wall_bad2(o)
    # per scene: bad-2 of every setting; SGBM once
    score = {}
    sgbm = {}
    for s in scenes:
        t0 = time.perf_counter()
        r = METHODS["opencv-sgbm"](s.left, s.right, s.min_disp, s.max_disp)
        t_sgbm = time.perf_counter() - t0
        e = disparity_errors(r.disparity, s.gt, s.nonocc)
        sgbm[s.name] = (e["bad2"], e["density"], t_sgbm)
        for p1, p2 in penalties:
            base = replace(SgmOptions(), p1_per_bit=p1, p2_per_bit=p2)
            raw = sgm.aggregate(s.left, s.right, s.min_disp, s.max_disp, base)
            for rej in REJECTIONS:
                o = replace(base, **dict(zip(REJ_KEYS, rej)))
                d, _ = sgm.finish(raw, o)
                e = disparity_errors(d, s.gt, s.nonocc)
                score[(p1, p2, rej, s.name)] = (e["bad2"], e["density"])
        print(f"  {s.name}", file=sys.stderr, flush=True)
    passing = [k for k, v in wall_ok.items() if v <= 1.0]
    print(f"Noisy walls (sigma {', '.join(map(str, WALL_SIGMAS))}): {len(passing)} of "
          f"{len(wall_ok)} settings keep matched bad-2 <= 1 % on all; candidates are those.\n")
    chosen = {}
    for train, test in (("A", "B"), ("B", "A")):
        tr = [s.name for s in scenes if fold_of(s.name) == train]
        best = min((k for k in wall_ok if wall_ok[k] <= 1.0),
                   key=lambda k: np.mean([score[(*k, n)][0] for n in tr]))
        chosen[test] = best
        te = [s.name for s in scenes if fold_of(s.name) == test]
        b2 = np.mean([score[(*best, n)][0] for n in te])
        dens = np.mean([score[(*best, n)][1] for n in te])
        sb2 = np.mean([sgbm[n][0] for n in te])
        sdens = np.mean([sgbm[n][1] for n in te])
        print(f"## choose on {train}, report on {test} ({len(te)} scenes)\n")
        rej = ", ".join(f"{k} {v}" for k, v in zip(REJ_KEYS, best[2]))
        print(f"- chosen: p1_per_bit {best[0]}, p2_per_bit {best[1]}, {rej} "
              f"(noisy wall matched bad-2 {wall_ok[best]:.2f} %)")
        print(f"- held-out non-occluded bad-2: sgm-census {b2:.2f} % (density {dens:.1f} %), SGBM "
              f"{sb2:.2f} % (density {sdens:.1f} %): ratio {b2 / sb2:.3f}\n")


def grid_scores(scenes, grid, with_fill: bool):
    """Per scene and setting of ``grid`` (SgmOptions fields, the others at their defaults) the
    matcher's non-occluded bad-2 and density (missing = bad), and with ``with_fill`` the
    plane-filled map's bad-2 over all pixels with truth, on one SGM sweep per scene; SGBM's
    non-occluded bad-2 per scene."""
    from workflow.core.mondrian import fill, range_top

    score, sgbm = {}, {}
    for s in scenes:
        r = METHODS["opencv-sgbm"](s.left, s.right, s.min_disp, s.max_disp)
        sgbm[s.name] = disparity_errors(r.disparity, s.gt, s.nonocc)["bad2"]
        raw = sgm.aggregate(s.left, s.right, s.min_disp, s.max_disp, SgmOptions())
        for i, g in enumerate(grid):
            d, conf = sgm.finish(raw, replace(SgmOptions(), **g))
            e = disparity_errors(d, s.gt, s.nonocc)
            score[(i, s.name)] = (e["bad2"], e["density"])
            if with_fill:
                dense, _ = fill(s.left, s.right, d, conf, s.min_disp, range_top(s.max_disp))
                score[(i, s.name)] += (disparity_errors(dense, s.gt, np.isfinite(s.gt))["bad2"],)
        print(f"  {s.name}", file=sys.stderr, flush=True)
    return score, sgbm


def fold_means(scenes, grid, score) -> dict:
    """``(setting index, fold)`` -> the fold's mean of each of the setting's scores."""
    mean = {}
    for i in range(len(grid)):
        for f in FOLDS:
            names = [s.name for s in scenes if fold_of(s.name) == f]
            k = len(score[(i, names[0])])
            mean[(i, f)] = [float(np.mean([score[(i, n)][j] for n in names])) for j in range(k)]
    return mean


def choose_blank(scenes):
    """Both directions of the cross-validation over :data:`BLANKS` (the other options at their
    defaults): candidates keep every synthetic wall clean; the held-out fold's non-occluded
    bad-2 (missing = bad) is reported against SGBM and the test switched off."""
    grid = [dict(zip(BLANK_KEYS, b)) for b in BLANKS]
    wall = [noisy_wall_bad2(replace(SgmOptions(), **g)) for g in grid]
    score, sgbm = grid_scores(scenes, grid, with_fill=False)
    print("| blank_snr | blank_peak_frac | walls: worst matched bad-2 | A bad-2 (density) | "
          "B bad-2 (density) |\n|---|---|---|---|---|")
    mean = fold_means(scenes, grid, score)
    for i, g in enumerate(grid):
        print(f"| {g['blank_snr']} | {g['blank_peak_frac']} | {wall[i]:.2f} % | "
              f"{mean[(i, 'A')][0]:.2f} % ({mean[(i, 'A')][1]:.1f} %) | "
              f"{mean[(i, 'B')][0]:.2f} % ({mean[(i, 'B')][1]:.1f} %) |")
    for train, test in (("A", "B"), ("B", "A")):
        ok = [i for i in range(len(grid)) if wall[i] <= 1.0]
        if not ok:
            print(f"\nchoose on {train}: no setting keeps the walls clean")
            continue
        best = min(ok, key=lambda i: mean[(i, train)][0])
        sb = np.mean([sgbm[s.name] for s in scenes if fold_of(s.name) == test])
        print(f"\nchoose on {train}, report on {test}: {grid[best]}: bad-2 "
              f"{mean[(best, test)][0]:.2f} % (density {mean[(best, test)][1]:.1f} %; off: "
              f"{mean[(0, test)][0]:.2f} %), SGBM {sb:.2f} %, ratio {mean[(best, test)][0] / sb:.3f}")


def choose_row(scenes):
    """Both directions of the cross-validation over :data:`ROWS` (the other options at their
    defaults), judged on the full pipeline: the setting with the lowest mean ``window-planefill``
    bad-2 over all pixels with ground truth on the training fold, among those that keep the
    matcher's non-occluded bad-2 (missing = bad) at or below 0.8 x SGBM's there (the issue's
    bar); ties (a fold without row-aligned regions) go to the lower matcher bad-2, then to
    the setting listed first (off)."""
    grid = [dict(zip(ROW_KEYS, r)) for r in ROWS]
    score, sgbm = grid_scores(scenes, grid, with_fill=True)
    print("| row_across_snr | row_margin | A window bad-2 (density) | A window-planefill | "
          "B window bad-2 (density) | B window-planefill |\n|---|---|---|---|---|---|")
    mean = fold_means(scenes, grid, score)
    for i, g in enumerate(grid):
        a, b = mean[(i, "A")], mean[(i, "B")]
        print(f"| {g['row_across_snr']} | {g['row_margin'] or 'off'} | {a[0]:.2f} % ({a[1]:.1f} %) | "
              f"{a[2]:.2f} % | {b[0]:.2f} % ({b[1]:.1f} %) | {b[2]:.2f} % |")
    for train, test in (("A", "B"), ("B", "A")):
        sb = {f: np.mean([sgbm[s.name] for s in scenes if fold_of(s.name) == f]) for f in FOLDS}
        ok = [i for i in range(len(grid)) if mean[(i, train)][0] <= 0.8 * sb[train]] or [0]
        best = min(ok, key=lambda i: (round(mean[(i, train)][2], 2), round(mean[(i, train)][0], 2), i))
        m = mean[(best, test)]
        print(f"\nchoose on {train}, report on {test}: {grid[best]}: window-planefill {m[2]:.2f} % "
              f"(off: {mean[(0, test)][2]:.2f} %), window {m[0]:.2f} % (density {m[1]:.1f} %; off: "
              f"{mean[(0, test)][0]:.2f} %), SGBM {sb[test]:.2f} %, ratio {m[0] / sb[test]:.3f}")


def defaults_table(scenes, no_fill, method="window", fill_method="window-planefill"):
    """The shipped defaults of ``method`` and ``fill_method`` on both halves, timed against
    SGBM in the same loop."""
    print(f"## shipped defaults: {method} and {fill_method}, per held-out fold\n")
    print(f"| fold | {method} bad-2 | density | SGBM bad-2 | SGBM density | ratio | "
          f"time {method} / SGBM | {fill_method} bad-2 all | density all | "
          f"time {fill_method} / SGBM |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for fold in FOLDS:
        rows = []
        for s in (x for x in scenes if fold_of(x.name) == fold):
            t0 = time.perf_counter()
            r = METHODS[method](s.left, s.right, s.min_disp, s.max_disp)
            tw = time.perf_counter() - t0
            t0 = time.perf_counter()
            r_sgbm = METHODS["opencv-sgbm"](s.left, s.right, s.min_disp, s.max_disp)
            tb = time.perf_counter() - t0
            e = disparity_errors(r.disparity, s.gt, s.nonocc)
            es = disparity_errors(r_sgbm.disparity, s.gt, s.nonocc)
            pf, tf = (float("nan"), float("nan")), float("nan")
            if not no_fill:
                t0 = time.perf_counter()
                f = METHODS[fill_method](s.left, s.right, s.min_disp, s.max_disp)
                tf = time.perf_counter() - t0
                ef = disparity_errors(f.disparity, s.gt, np.isfinite(s.gt))
                pf = (ef["bad2"], ef["density"])
            rows.append((e["bad2"], e["density"], es["bad2"], es["density"], tw / tb,
                         pf[0], pf[1], tf / tb))
        m = np.mean(rows, axis=0)
        print(f"| {fold} | {m[0]:.2f} | {m[1]:.1f} | {m[2]:.2f} | {m[3]:.1f} | "
              f"{m[0] / m[2]:.3f} | {m[4]:.2f} | {m[5]:.2f} | {m[6]:.2f} | {m[7]:.2f} |")


if __name__ == "__main__":
    main()
