"""Time of the semi-global matcher's sub-pixel step for each fit (docs/matching.md, "Sub-pixel fit").

For each pair: the sub-pixel step alone (:func:`workflow.core.sgm.subpixel` on one
:func:`~workflow.core.sgm.aggregate` result) and the whole ``sgm-census`` call, with each
candidate interleaved, best and median of ``--rounds`` rounds (wall seconds).

Usage::

    nice .venv/bin/python bench/bench_subpixel_time.py [--data ../shared/data]
        [--pair LEFT RIGHT D_MIN D_MAX ...]   # e.g. a project's work/denoise/<capture> pair
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core import sgm
from workflow.core.sgm_options import SgmOptions
from workflow.core.stereo_methods import METHODS
from workflow.io.images import read_image
from workflow.io.middlebury import find_scenes, load_scene

#: (subpixel_fit, subpixel_window_px, subpixel_step_px); the first is the reference.
VARIANTS = [("parabola", 5, 1), ("equiangular", 5, 1), ("equiangular", 9, 2),
            ("equiangular", 9, 1)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--scene", default="Adirondack", help="a Middlebury scene name")
    ap.add_argument("--pair", nargs=4, action="append", default=[],
                    metavar=("LEFT", "RIGHT", "D_MIN", "D_MAX"))
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    pairs = {}
    for f in find_scenes(a.data):
        if f.name.split("/")[-1] == a.scene:
            s = load_scene(f)
            pairs[s.name] = (s.left, s.right, s.min_disp, s.max_disp)
    for left, right, lo, hi in a.pair:
        pairs[Path(left).parent.name or left] = (read_image(left), read_image(right), int(lo),
                                                 int(hi))
    opts = SgmOptions()
    bits = np.float32(opts.census_bits)
    for name, (left, right, lo, hi) in pairs.items():
        METHODS["sgm-census"](left, right, lo, hi)           # numba's compile and cache
        raw = sgm.aggregate(left, right, lo, hi, opts)
        cost5 = sgm.match_cost(raw["code_l"], raw["code_r"], raw["d_int"], lo, 2) / bits
        whole = {v: [] for v in VARIANTS}
        step = {v: [] for v in VARIANTS}
        for _ in range(a.rounds):
            for v in VARIANTS:
                t0 = time.perf_counter()
                METHODS["sgm-census"](left, right, lo, hi, subpixel_fit=v[0],
                                      subpixel_window_px=v[1], subpixel_step_px=v[2])
                whole[v].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                sgm.subpixel(raw, cost5, bits, True, *v)
                step[v].append(time.perf_counter() - t0)
        print(f"## {name} ({left.shape[1]} x {left.shape[0]}, {hi - lo} disparities)\n")
        print("| fit | window / step | sub-pixel step s | whole sgm-census best / median s |")
        print("|---|---|---|---|")
        for v in VARIANTS:
            print(f"| {v[0]} | {v[1]} / {v[2]} | {min(step[v]):.3f} | {min(whole[v]):.2f} / "
                  f"{np.median(whole[v]):.2f} |")
        print()


if __name__ == "__main__":
    main()
