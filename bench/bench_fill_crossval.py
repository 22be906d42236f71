"""Cross-validation of the plane fill's parameters on the Middlebury scenes, both directions.

Fold A = middlebury_2014_quarter + middlebury_2003, fold B = middlebury_2001 +
middlebury_2005_2006_third. For each direction the fill's parameters are chosen on one fold (the
grid below; the lowest mean bad-2 over all GT pixels) and the full default pipeline (matcher +
fill with the chosen parameters) is reported on the other fold, with OpenCV SGBM (3-way) and
SGBM-WLS (dense) computed in the same run on the same scenes.

bad-2: percentage of pixels with ground truth whose estimate is off by more than 2 px, a missing
estimate counting as bad. density: percentage of pixels with ground truth whose estimate is
finite and inside the search range ``[min, max)``.

Prints a markdown table (the one in docs/planefill.md). Usage::

    nice .venv/bin/python bench/bench_fill_crossval.py [--data ../shared/data] [--matcher window]
        [--json out.json] [--only SUBSTR]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core.evaluation import disparity_errors
from workflow.core.fill_options import FillOptions
from workflow.core.mondrian import fill
from workflow.core.stereo_methods import METHODS
from workflow.io.middlebury import find_scenes, load_scene

FOLDS = {"A": ("middlebury_2014_quarter", "middlebury_2003"),
         "B": ("middlebury_2001", "middlebury_2005_2006_third")}
#: the grid: what the fill does where no match can exist (core/fill_border.py: nothing, the
#: left-border zone, or that zone and the occlusions). Fixed at the values an earlier grid of this
#: bench chose in both directions (docs/planefill.md): coverage_min 0.01 (over 0.05) and
#: override_interior false; confidence_min 0.1 (0.2 was worse than 0.1 on 12 of 13 scenes of a
#: first run, 0.05 within 0.5 points of it) and bound_margin_px 2 (8 was never better on the 10
#: scenes of a partial run, worse on Art by 2.8)
GRID = {"border_fill": ("none", "border", "occlusion")}


def score(disp, scene):
    mask = scene.has_gt
    e = disparity_errors(disp, scene.gt, mask)
    with np.errstate(invalid="ignore"):
        inside = np.isfinite(disp) & (disp >= scene.min_disp) & (disp < scene.max_disp)
    return e["bad2"], 100.0 * float(inside[mask].mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--matcher", default="window", help="method whose output the fill takes")
    ap.add_argument("--only", default="", help="only scenes whose name contains this")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    fold_of = {ds: f for f, names in FOLDS.items() for ds in names}
    configs = [dict(zip(GRID, v)) for v in itertools.product(*GRID.values())]
    rows = []
    for files in find_scenes(args.data):
        ds = files.name.split("/")[0]
        if ds not in fold_of or args.only not in files.name:
            continue
        s = load_scene(files)
        row = {"scene": s.name, "fold": fold_of[ds]}
        for m in ("opencv-sgbm", "opencv-sgbm-wls"):
            t0 = time.perf_counter()
            r = METHODS[m](s.left, s.right, s.min_disp, s.max_disp)
            row[m] = (*score(r.disparity, s), time.perf_counter() - t0)
        t0 = time.perf_counter()
        base = METHODS[args.matcher](s.left, s.right, s.min_disp, s.max_disp)
        t_match = time.perf_counter() - t0
        row["matcher"] = (*score(base.disparity, s), t_match)
        for k, c in enumerate(configs):
            t0 = time.perf_counter()
            dense, _ = fill(s.left, s.right, base.disparity, base.confidence, s.min_disp,
                            s.max_disp - 1, replace(FillOptions(), **c))
            row[f"fill{k}"] = (*score(dense, s), t_match + time.perf_counter() - t0)
        rows.append(row)
        print(f"{s.name}: sgbm {row['opencv-sgbm'][0]:.1f} wls {row['opencv-sgbm-wls'][0]:.1f} "
              + " ".join(f"{row[f'fill{k}'][0]:.1f}" for k in range(len(configs))),
              file=sys.stderr, flush=True)

    def mean(fold, key, i=0):
        v = [r[key][i] for r in rows if r["fold"] == fold]
        return float(np.mean(v)) if v else float("nan")

    default = next(k for k, c in enumerate(configs)
                   if all(getattr(FillOptions(), n) == v for n, v in c.items()))
    print(f"matcher `{args.matcher}`; grid {GRID}; bad-2 over all GT pixels and density "
          "(finite, inside [min, max)) as means over the fold's scenes\n")
    print("| choose on | report on | chosen | default + fill bad-2 | density | "
          "shipped defaults bad-2 | SGBM bad-2 | SGBM density | SGBM-WLS bad-2 | "
          "SGBM-WLS density | time / SGBM |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    out = {"grid": GRID, "rows": rows, "directions": []}
    for a, b in (("A", "B"), ("B", "A")):
        k = min(range(len(configs)), key=lambda j: mean(a, f"fill{j}"))
        t_ratio = mean(b, f"fill{k}", 2) / mean(b, "opencv-sgbm", 2)
        chosen = ", ".join(f"{n} = {v}" for n, v in configs[k].items())
        print(f"| {'+'.join(FOLDS[a])} | {'+'.join(FOLDS[b])} | {chosen} | "
              f"{mean(b, f'fill{k}'):.2f} % | {mean(b, f'fill{k}', 1):.2f} % | "
              f"{mean(b, f'fill{default}'):.2f} % | {mean(b, 'opencv-sgbm'):.2f} % | "
              f"{mean(b, 'opencv-sgbm', 1):.2f} % | {mean(b, 'opencv-sgbm-wls'):.2f} % | "
              f"{mean(b, 'opencv-sgbm-wls', 1):.2f} % | {t_ratio:.2f} |")
        out["directions"].append({"choose": a, "report": b, "chosen": configs[k],
                                  "bad2": mean(b, f"fill{k}"), "density": mean(b, f"fill{k}", 1)})
    print("\nper configuration, mean bad-2 (fold A / fold B):")
    for k, c in enumerate(configs):
        print(f"  {c}: {mean('A', f'fill{k}'):.2f} / {mean('B', f'fill{k}'):.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
