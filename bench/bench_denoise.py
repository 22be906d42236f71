"""PSNR of seed 000's fuzzy filter against a median of the same window, on synthetic noise.

The test image is a ramp with one 100-grey-level step edge (200 x 240 px); additive Gaussian
noise of several sigmas (fixed seed). Prints a markdown table and the filter's speed. With
``--data``, also the effect of each filter on matching: Gaussian noise (sigma 10) added to both
views of the Middlebury 2001/2003 scenes, then the ``window`` method, bad-2 over non-occluded
pixels.

Usage: ``.venv/bin/python bench/bench_denoise.py [--data ../shared/data]``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from workflow.core.fuzzy import fuzzy_denoise, median_denoise


def psnr(a: np.ndarray, ref: np.ndarray) -> float:
    return float(10 * np.log10(255.0 ** 2 / np.mean((a.astype(np.float64) - ref) ** 2)))


def main() -> None:
    rng = np.random.RandomState(0)
    h, w = 200, 240
    xx = np.mgrid[0:h, 0:w][1]
    clean = np.clip(60 + 0.4 * xx + 100 * (xx >= 120), 0, 255).astype(np.float64)
    print("| noise sigma | n | k | noisy dB | fuzzy dB | median dB | 3x3/5x5 mean dB | fuzzy ms |")
    print("|---|---|---|---|---|---|---|---|")
    for sigma in (5, 10, 20):
        noisy = np.clip(np.rint(clean + rng.normal(0, sigma, clean.shape)), 0, 255).astype(np.uint8)
        for n, k in ((3, 1), (3, 2), (5, 2), (5, 6)):
            t0 = time.perf_counter()
            f = fuzzy_denoise(noisy, n, k)
            ms = 1000 * (time.perf_counter() - t0)
            print(f"| {sigma} | {n} | {k} | {psnr(noisy, clean):.2f} | {psnr(f, clean):.2f} | "
                  f"{psnr(median_denoise(noisy, n), clean):.2f} | "
                  f"{psnr(cv2.blur(noisy, (n, n)), clean):.2f} | {ms:.0f} |")


def matching_effect(data: str, sigma: float = 10.0) -> None:
    from workflow.core.evaluation import disparity_errors
    from workflow.core.fuzzy import denoise
    from workflow.io.middlebury import find_scenes, load_scene
    from workflow.core.stereo_methods import METHODS

    filters = (("clean input", None), ("noisy, none", ("none", 3, 0)),
               ("noisy, median 3", ("median", 3, 0)), ("noisy, fuzzy 3 k=1", ("fuzzy", 3, 1)),
               ("noisy, median 5", ("median", 5, 0)), ("noisy, fuzzy 5 k=2", ("fuzzy", 5, 2)))
    scenes = [load_scene(f) for f in find_scenes(data)
              if f.layout in ("2001", "2001-tsukuba", "2003")]
    rng = np.random.RandomState(1)
    noisy = {s.name: [np.clip(np.rint(v + rng.normal(0, sigma, v.shape)), 0, 255).astype(np.uint8)
                      for v in (s.left, s.right)] for s in scenes}
    print(f"\n| input (sigma {sigma:g}) | " + " | ".join(s.name.split("/")[1] for s in scenes)
          + " | mean bad-2 |")
    print("|---|" + "---|" * (len(scenes) + 1))
    for label, f in filters:
        bad = []
        for s in scenes:
            pair = (s.left, s.right) if f is None else [denoise(v, *f) for v in noisy[s.name]]
            d = METHODS["window"](pair[0], pair[1], s.min_disp, s.max_disp).disparity
            bad.append(disparity_errors(d, s.gt, s.nonocc)["bad2"])
        print(f"| {label} | " + " | ".join(f"{b:.2f}" for b in bad) + f" | {np.mean(bad):.2f} |")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--data", help="Middlebury data folder (adds the matching table)")
    args = ap.parse_args()
    main()
    if args.data:
        matching_effect(args.data)
