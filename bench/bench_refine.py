"""Sub-pixel refinement on Middlebury, both cross-validation folds (docs/matching.md).

For each matcher (``sgm-census``, ``census-box``) each visible scene is matched once with the
parabola (``refine: parabola``); :func:`workflow.core.refine.refine_disparity` is then run on that
result with each candidate window side, exactly as the matchers do with ``refine: lk`` (it is
their last step). Scored on the matched pixels with non-occluded ground truth: mean absolute
error, RMS (px) and bad-0.5 / bad-1 / bad-2 (%); refinement never adds or removes a match, so
the density is the parabola's. The window side is chosen on one fold (lowest mean absolute
error) and reported on the other, in both directions (folds as in bench/bench_crossval.py).

With ``--predict`` each window side is also scored after
:func:`workflow.core.refine.predict_unrefined` (the plane of the refined neighbours for the
matches the refinement could not confirm; what ``refine: lk`` does since issue 16), variant
``<side>p``; ``--scenes`` keeps the scenes whose name contains one of the words.

Usage::

    nice .venv/bin/python bench/bench_refine.py [--data ../shared/data] [--windows 5 7 9 11]
        [--predict] [--scenes teddy Art]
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

from workflow.core.refine import predict_unrefined, refine_disparity
from workflow.core.refine_options import RefineOptions
from workflow.core.stereo_methods import METHODS
from workflow.io.middlebury import find_scenes, load_scene

FOLDS = {"A": ("middlebury_2014_quarter", "middlebury_2003"),
         "B": ("middlebury_2001", "middlebury_2005_2006_third")}
KEYS = ("mae", "rms", "bad0.5", "bad1", "bad2")


def fold_of(name: str) -> str:
    return next(f for f, cols in FOLDS.items() if name.split("/")[0] in cols)


def scores(d: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict:
    """Errors of the matched pixels of ``mask`` (see the module text)."""
    ok = mask & np.isfinite(d)
    e = np.abs(d[ok].astype(np.float64) - gt[ok])
    out = {"mae": float(e.mean()), "rms": float(np.sqrt(np.mean(e * e)))}
    for t in (0.5, 1, 2):
        out[f"bad{t:g}"] = 100.0 * float(np.mean(e > t))
    out["n"] = int(ok.sum())
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--windows", type=int, nargs="+", default=[5, 7, 9, 11, 13])
    ap.add_argument("--methods", nargs="+", default=["sgm-census", "census-box"])
    ap.add_argument("--predict", action="store_true")
    ap.add_argument("--scenes", nargs="*")
    a = ap.parse_args()
    files = [f for f in find_scenes(a.data) if f.name.split("/")[0] in sum(FOLDS.values(), ())
             and (not a.scenes or any(w in f.name for w in a.scenes))]
    print(f"# bench_refine: {len(files)} scenes, {time.strftime('%Y-%m-%d %H:%M')}\n")
    res = {}           # (method, variant, scene) -> scores; variant "parabola" or window side
    secs = {}
    for f in files:
        s = load_scene(f)
        for m in a.methods:
            t0 = time.perf_counter()
            d = METHODS[m](s.left, s.right, s.min_disp, s.max_disp).disparity
            secs[(m, "match", s.name)] = time.perf_counter() - t0
            res[(m, "parabola", s.name)] = scores(d, s.gt, s.nonocc)
            for w in a.windows:
                o = replace(RefineOptions(), window_px=w)
                t0 = time.perf_counter()
                r, status = refine_disparity(s.left, s.right, d, o)
                secs[(m, w, s.name)] = time.perf_counter() - t0
                res[(m, w, s.name)] = scores(r, s.gt, s.nonocc)
                if a.predict:
                    rp, _ = predict_unrefined(r, status, o)
                    secs[(m, f"{w}p", s.name)] = time.perf_counter() - t0
                    res[(m, f"{w}p", s.name)] = scores(rp, s.gt, s.nonocc)
        print(f"  {s.name}", file=sys.stderr, flush=True)
    names = {fold: [f.name for f in files if fold_of(f.name) == fold] for fold in FOLDS}

    names = {fold: n for fold, n in names.items() if n}

    def mean(m, v, fold, k):
        return float(np.mean([res[(m, v, n)][k] for n in names[fold]]))

    for m in a.methods:
        print(f"## {m}: matched pixels, non-occluded GT, mean over the fold's scenes\n")
        print("| variant | fold | " + " | ".join(KEYS) + " | refine s / match s |")
        print("|---|---|" + "---|" * (len(KEYS) + 1))
        variants = ["parabola"] + [v for w in a.windows for v in ((w, f"{w}p") if a.predict
                                                                  else (w,))]
        for v in variants:
            for fold in names:
                t = "" if v == "parabola" else "%.2f" % (
                    sum(secs[(m, v, n)] for n in names[fold])
                    / sum(secs[(m, "match", n)] for n in names[fold]))
                row = " | ".join(f"{mean(m, v, fold, k):.3f}" for k in KEYS)
                label = v if v == "parabola" else f"lk {v}x{v}" if isinstance(v, int) else (
                    f"lk {v[:-1]}x{v[:-1]} + prediction")
                print(f"| {label} | {fold} | {row} | {t} |")
        print()
        for train, test in [f for f in (("A", "B"), ("B", "A")) if set(f) <= set(names)]:
            best = min(a.windows, key=lambda w: mean(m, w, train, "mae"))
            got = ", ".join(f"{k} {mean(m, 'parabola', test, k):.3f} -> "
                            f"{mean(m, best, test, k):.3f}" for k in KEYS)
            print(f"- choose on {train}: window {best}; held-out {test}: {got}")
        print()


if __name__ == "__main__":
    main()
