"""Sub-pixel fit of the semi-global matcher on Middlebury, both cross-validation folds.

Each visible scene is aggregated once (:func:`workflow.core.sgm.aggregate`, the SGM sweep of
``sgm-census`` with its default options); :func:`workflow.core.sgm.finish` is then rerun with each
candidate ``subpixel_fit`` / ``subpixel_window_px`` (docs/matching.md, "Sub-pixel fit of the
semi-global matcher"). Scored as in bench/bench_refine.py on the matched pixels with
non-occluded ground truth (mae, rms px; bad-0.5 / 1 / 2 %), plus the share of matched
disparities whose fractional part lies within 0.1 px of a whole pixel (``lock``: 20 % when the
fractional parts are spread evenly). A candidate is chosen on one fold (lowest mae) and
reported on the other, both ways. ``sub s / match s``: the time of the sub-pixel step alone over
the sweep plus finish of the parabola, summed over the fold.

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

KEYS = ("mae", "rms", "bad0.5", "bad1", "bad2", "lock")
VARIANTS = [(f, w) for w in (5, 7, 9) for f in ("parabola", "equiangular")]


def lock_share(d: np.ndarray) -> float:
    """% of finite values within 0.1 of a whole number (20 % for evenly spread fractions)."""
    v = d[np.isfinite(d)].astype(np.float64)
    frac = v - np.round(v)
    return 100.0 * float(np.mean(np.abs(frac) < 0.1)) if v.size else float("nan")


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
        for fit, w in VARIANTS:
            o = replace(base, subpixel_fit=fit, subpixel_window_px=w)
            t0 = time.perf_counter()
            d, _ = sgm.finish(raw, o)
            t_fin = time.perf_counter() - t0
            t0 = time.perf_counter()
            sgm.subpixel(raw, cost5, bits, True, fit, w)
            secs[(fit, w, s.name)] = (time.perf_counter() - t0, t_sweep + t_fin)
            r = scores(d, s.gt, s.nonocc)
            r["lock"] = lock_share(d)
            res[(fit, w, s.name)] = r
        print(f"  {s.name}", file=sys.stderr, flush=True)
    names = {fold: [f.name for f in files if fold_of(f.name) == fold] for fold in FOLDS}

    def mean(v, fold, k):
        return float(np.mean([res[(*v, n)][k] for n in names[fold]]))

    print("## sgm-census: matched pixels, non-occluded GT, mean over the fold's scenes\n")
    print("| fit | window | fold | " + " | ".join(KEYS) + " | sub s / match s |")
    print("|---|---|---|" + "---|" * (len(KEYS) + 1))
    ref = ("parabola", 5)
    for v in VARIANTS:
        for fold in FOLDS:
            t = (sum(secs[(*v, n)][0] for n in names[fold])
                 / sum(secs[(*ref, n)][1] for n in names[fold]))
            row = " | ".join(f"{mean(v, fold, k):.3f}" for k in KEYS)
            print(f"| {v[0]} | {v[1]} | {fold} | {row} | {t:.3f} |")
    print()
    for train, test in (("A", "B"), ("B", "A")):
        best = min(VARIANTS, key=lambda v: mean(v, train, "mae"))
        got = ", ".join(f"{k} {mean(ref, test, k):.3f} -> {mean(best, test, k):.3f}"
                        for k in KEYS)
        print(f"- choose on {train}: {best[0]} {best[1]}; held-out {test}: {got}")
    print("\n## per scene mae (parabola 5 / equiangular 5)\n")
    for n in [n for fold in FOLDS for n in names[fold]]:
        print(f"- {n}: {res[('parabola', 5, n)]['mae']:.3f} / "
              f"{res[('equiangular', 5, n)]['mae']:.3f}")


if __name__ == "__main__":
    main()
