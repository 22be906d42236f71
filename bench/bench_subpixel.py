"""Sub-pixel fit of the semi-global matcher on Middlebury, both cross-validation folds.

Each visible scene is aggregated once (:func:`workflow.core.sgm.aggregate`, the SGM sweep of
``sgm-census``); :func:`workflow.core.sgm.finish` is then rerun with each candidate fit, window,
sampling step and centre (``subpixel_fit``, ``subpixel_window_px``, ``subpixel_step_px``,
``subpixel_centre_px``; docs/matching.md, "Sub-pixel fit of the semi-global matcher"). Scored as in
bench/bench_refine.py on the matched pixels with non-occluded ground truth (mae, rms px;
bad-0.5 / 1 / 2 %), plus the share of matched disparities whose fractional part lies within
0.1 px of a whole pixel (``lock``: 20 % when the fractional parts are spread evenly) and
exactly half-way between whole pixels (``half``: the offsets clipped to half a pixel). A
candidate is chosen on one fold (lowest mae) and reported on the other, both ways: among all,
and among those with at most the 25 samples of the 5 x 5 square (the time budget: the sub-pixel
step may cost at most about a tenth of the matching). ``sub s / match s``: the time of the
sub-pixel step alone over the sweep plus finish, summed over the fold (wall, noisy under load).

Usage::

    nice .venv/bin/python bench/bench_subpixel.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_refine import FOLDS, fold_of, scores
from workflow.core import sgm
from workflow.core.sgm_options import SgmOptions
from workflow.io.middlebury import find_scenes, load_scene

KEYS = ("mae", "rms", "bad0.5", "bad1", "bad2", "lock", "half")
#: (subpixel_fit, subpixel_window_px, subpixel_step_px, subpixel_centre_px)
VARIANTS = [("parabola", 5, 1, 0), ("equiangular", 5, 1, 0), ("parabola", 9, 2, 0),
            ("equiangular", 9, 2, 0), ("equiangular", 7, 1, 0), ("equiangular", 9, 1, 0),
            ("parabola", 9, 2, 1), ("equiangular", 9, 2, 1), ("equiangular", 9, 2, 2)]


def lock_share(d: np.ndarray) -> float:
    """% of finite values within 0.1 of a whole number (20 % for evenly spread fractions)."""
    v = d[np.isfinite(d)].astype(np.float64)
    frac = v - np.round(v)
    return 100.0 * float(np.mean(np.abs(frac) < 0.1)) if v.size else float("nan")


def half_share(d: np.ndarray) -> float:
    """% of finite values exactly half-way between whole numbers (the clipped offsets)."""
    v = d[np.isfinite(d)].astype(np.float64)
    return 100.0 * float(np.mean(np.abs(np.abs(v - np.floor(v)) - 0.5) < 1e-4)) if v.size \
        else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    a = ap.parse_args()
    files = [f for f in find_scenes(a.data) if f.name.split("/")[0] in sum(FOLDS.values(), ())]
    print(f"# bench_subpixel: {len(files)} scenes, {time.strftime('%Y-%m-%d %H:%M')}\n")
    res, secs = {}, {}
    base = SgmOptions()
    for f in files:
        s = load_scene(f)
        t0 = time.perf_counter()
        raw = sgm.aggregate(s.left, s.right, s.min_disp, s.max_disp, base)
        t_sweep = time.perf_counter() - t0
        bits = np.float32(base.census_bits)
        cost5 = sgm.match_cost(raw["code_l"], raw["code_r"], raw["d_int"], raw["min_disp"],
                               2) / bits
        for fit, w, st, c in VARIANTS:
            o = replace(base, subpixel_fit=fit, subpixel_window_px=w, subpixel_step_px=st,
                        subpixel_centre_px=c)
            t0 = time.perf_counter()
            d, _ = sgm.finish(raw, o)
            t_fin = time.perf_counter() - t0
            t0 = time.perf_counter()
            sgm.subpixel(raw, cost5, bits, True, fit, w, st, c)
            secs[(fit, w, st, c, s.name)] = (time.perf_counter() - t0, t_sweep + t_fin)
            r = scores(d, s.gt, s.nonocc)
            r["lock"] = lock_share(d)
            r["half"] = half_share(d)
            res[(fit, w, st, c, s.name)] = r
        print(f"  {s.name}", file=sys.stderr, flush=True)
    names = {fold: [f.name for f in files if fold_of(f.name) == fold] for fold in FOLDS}

    def mean(v, fold, k):
        return float(np.mean([res[(*v, n)][k] for n in names[fold]]))

    print("## sgm-census: matched pixels, non-occluded GT, mean over the fold's scenes\n")
    print("| fit | window | step | centre | fold | " + " | ".join(KEYS) + " | sub s / match s |")
    print("|---|---|---|---|---|" + "---|" * (len(KEYS) + 1))
    ref = VARIANTS[3]                       # the fit around the winner (subpixel_centre_px 0)
    for v in VARIANTS:
        for fold in FOLDS:
            t = (sum(secs[(*v, n)][0] for n in names[fold])
                 / sum(secs[(*ref, n)][1] for n in names[fold]))
            row = " | ".join(f"{mean(v, fold, k):.3f}" for k in KEYS)
            print(f"| {v[0]} | {v[1]} | {v[2]} | {v[3]} | {fold} | {row} | {t:.3f} |")
    print()
    cheap = [v for v in VARIANTS if ((v[1] // 2) // v[2] * 2 + 1) ** 2 <= 25]
    for among, label in ((VARIANTS, "all"), (cheap, "at most 25 samples")):
        for train, test in (("A", "B"), ("B", "A")):
            best = min(among, key=lambda v: mean(v, train, "mae"))
            got = ", ".join(f"{k} {mean(ref, test, k):.3f} -> {mean(best, test, k):.3f}"
                            for k in KEYS)
            print(f"- {label}, choose on {train}: {best}; held-out {test}: {got}")
    print("\n## per scene mae (" + " / ".join(f"{f} {w}/{st}/{c}" for f, w, st, c in VARIANTS)
          + ")\n")
    for n in [n for fold in FOLDS for n in names[fold]]:
        print(f"- {n}: " + " / ".join(f"{res[(*v, n)]['mae']:.3f}" for v in VARIANTS))


if __name__ == "__main__":
    main()
