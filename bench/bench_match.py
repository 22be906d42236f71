"""Benchmark of the window matchers against OpenCV BM/SGBM on the Middlebury scenes.

Prints (markdown):

1. accuracy and time of every method in :data:`workflow.core.stereo_methods.METHODS` on every scene
   under ``--data`` (bad-2 over non-occluded pixels, missing = bad), with the per-scene time
   ratio to OpenCV SGBM (3-way) measured in the same run (fastest of ``--repeats``, interleaved);
2. the seeds' findings: accuracy against window size for SAD/SSD/NCC, the fastest cost, whether
   the adaptive window is the most accurate, and what pruning (delta = 30) does;
3. time and peak memory (RSS) of one large synthetic pair (6 MP, 256 disparities), each method
   in a fresh subprocess.

Usage::

    .venv/bin/python bench/bench_match.py [--data ../shared/data] [--repeats 3] [--only SUBSTR]
        [--skip-large] [--skip-seeds] [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core.evaluation import disparity_errors
from workflow.core.matching import MatchOptions, match
from workflow.cli.eval import evaluate_scene
from workflow.io.middlebury import find_scenes, load_scene
from workflow.core.stereo_methods import METHODS

TABLE_METHODS = ("window", "census-box", "window-scanfill", "ssd-wta", "ssd-wta-pruned", "sad-median",
                 "ssd-median", "zncc-median", "adaptive-window", "opencv-bm", "opencv-sgbm",
                 "opencv-sgbm-wls")
SWEEP_WINDOWS = (3, 5, 7, 9, 11, 15)


def timed(fn, scene, repeats):
    """(result, fastest seconds) of ``fn`` on ``scene``."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(scene.left, scene.right, scene.min_disp, scene.max_disp)
        best = min(best, time.perf_counter() - t0)
    return out, best


def method_table(scenes, repeats):
    rows = {m: [] for m in TABLE_METHODS}
    for s in scenes:
        sgbm_row = evaluate_scene(s, METHODS["opencv-sgbm"], repeats)
        for m in TABLE_METHODS:
            r = sgbm_row if m == "opencv-sgbm" else evaluate_scene(s, METHODS[m], repeats)
            r["ratio"] = r["seconds"] / sgbm_row["seconds"]
            rows[m].append(r)
        w = rows["window"][-1]
        print(f"  {s.name:38s} window bad2 {w['nonocc_bad2']:5.1f} "
              f"sgbm {sgbm_row['nonocc_bad2']:5.1f}"
              f"  t {w['seconds']:.3f}/{sgbm_row['seconds']:.3f} s (x{w['ratio']:.2f})",
              file=sys.stderr, flush=True)
    return rows


def print_method_table(rows):
    sgbm = np.mean([r["nonocc_bad2"] for r in rows["opencv-sgbm"]])
    print("| method | bad-0.5 | bad-1 | bad-2 | bad-4 | bad-2 all | avg err | density % | "
          "bad-2 / SGBM | time ratio mean | time ratio max |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for m, rs in rows.items():
        mean = lambda k: float(np.mean([r[k] for r in rs]))  # noqa: E731
        ratios = [r["ratio"] for r in rs]
        print(f"| {m} | {mean('nonocc_bad0.5'):.2f} | {mean('nonocc_bad1'):.2f} | "
              f"{mean('nonocc_bad2'):.2f} | {mean('nonocc_bad4'):.2f} | {mean('all_bad2'):.2f} | "
              f"{mean('nonocc_avgerr'):.2f} | {mean('nonocc_density'):.1f} | "
              f"{mean('nonocc_bad2') / sgbm:.3f} | {np.mean(ratios):.2f} | {np.max(ratios):.2f} |")


def print_scene_table(rows, methods=("window", "opencv-sgbm", "opencv-sgbm-wls", "opencv-bm")):
    print("| scene | " + " | ".join(f"{m} bad-2" for m in methods)
          + " | window s | SGBM s | ratio |")
    print("|---|" + "---|" * (len(methods) + 3))
    for i, r in enumerate(rows["window"]):
        cells = " | ".join(f"{rows[m][i]['nonocc_bad2']:.2f}" for m in methods)
        print(f"| {r['scene']} | {cells} | {r['seconds']:.3f} | "
              f"{rows['opencv-sgbm'][i]['seconds']:.3f} | {r['ratio']:.2f} |")


def seed_findings(scenes, repeats):
    """Window-size sweep per cost, adaptive window, pruning."""
    plain = dict(lr_check_px=None, subpixel=False, median_px=0)
    sweep = {}
    for cost in ("sad", "ssd", "zncc"):
        for w in SWEEP_WINDOWS:
            opts = MatchOptions(cost=cost, window_px=w, **plain)
            bad1, bad2, secs = [], [], []
            for s in scenes:
                res, sec = timed(lambda a, b, lo, hi: match(a, b, lo, hi, opts), s, repeats)
                e = disparity_errors(res.disparity, s.gt, s.nonocc)
                bad1.append(e["bad1"])
                bad2.append(e["bad2"])
                secs.append(sec)
            sweep[(cost, w)] = (float(np.mean(bad1)), float(np.mean(bad2)), float(np.sum(secs)))
            print(f"  sweep {cost} {w}: bad1 {np.mean(bad1):.2f}", file=sys.stderr, flush=True)
    adaptive = {}
    for wmax in (5, 7, 9, 11, 15):
        sizes = tuple(w for w in SWEEP_WINDOWS if w <= wmax)
        opts = MatchOptions(cost="sad", aggregation="adaptive", adaptive_windows_px=sizes, **plain)
        bad1, bad2, secs = [], [], []
        for s in scenes:
            res, sec = timed(lambda a, b, lo, hi: match(a, b, lo, hi, opts), s, 1)
            e = disparity_errors(res.disparity, s.gt, s.nonocc)
            bad1.append(e["bad1"])
            bad2.append(e["bad2"])
            secs.append(sec)
        adaptive[wmax] = (float(np.mean(bad1)), float(np.mean(bad2)), float(np.sum(secs)))
    prune = {}
    for delta in (None, 10.0, 20.0, 30.0):
        opts = MatchOptions(cost="ssd", window_px=7, prune_delta=delta, **plain)
        bad1, exact_ts, secs, frac = [], None, [], []
        for s in scenes:
            res, sec = timed(lambda a, b, lo, hi: match(a, b, lo, hi, opts), s, repeats)
            e = disparity_errors(res.disparity, s.gt, s.nonocc)
            bad1.append(e["bad1"])
            secs.append(sec)
            if s.name.endswith("tsukuba"):
                exact_ts = 100 - e["bad0.5"]
            if delta is not None:
                frac.append(_pruned_fraction(s, delta))
        prune[delta] = (float(np.mean(bad1)), exact_ts, float(np.sum(secs)),
                        float(np.mean(frac)) if frac else 0.0)
    return sweep, adaptive, prune


def _pruned_fraction(scene, delta):
    """Share of (pixel, d) candidates that seed 000's test |IL - IR| < delta rejects."""
    import cv2

    gl = cv2.cvtColor(scene.left, cv2.COLOR_BGR2GRAY)
    gr = cv2.cvtColor(scene.right, cv2.COLOR_BGR2GRAY)
    rejected = total = 0
    for d in range(scene.min_disp, scene.max_disp):
        diff = cv2.absdiff(gl[:, d:], gr[:, :gl.shape[1] - d])
        rejected += int((diff >= delta).sum())
        total += diff.size
    return rejected / max(total, 1)


def print_seed_findings(sweep, adaptive, prune):
    print("Accuracy (100 - bad-1, non-occluded, %) against window size, plain WTA "
          "(no LR check, no sub-pixel, no median); total seconds over the scenes in brackets:\n")
    print("| cost | " + " | ".join(f"{w}x{w}" for w in SWEEP_WINDOWS) + " |")
    print("|---|" + "---|" * len(SWEEP_WINDOWS))
    for cost in ("sad", "ssd", "zncc"):
        cells = " | ".join(f"{100 - sweep[(cost, w)][0]:.1f} ({sweep[(cost, w)][2]:.1f} s)"
                           for w in SWEEP_WINDOWS)
        print(f"| {cost} | {cells} |")
    cells = " | ".join(f"{100 - adaptive[w][0]:.1f} ({adaptive[w][2]:.1f} s)" if w in adaptive
                       else "-" for w in SWEEP_WINDOWS)
    print(f"| adaptive (sad, windows 3..max) | {cells} |")
    best_fixed = min(((sweep[k][0], k) for k in sweep))
    best_adapt = min(((v[0], w) for w, v in adaptive.items()))
    speed = {c: np.mean([sweep[(c, w)][2] for w in SWEEP_WINDOWS]) for c in ("sad", "ssd", "zncc")}
    fastest = min(speed, key=speed.get)
    cost, size = best_fixed[1]
    print(f"\n- most accurate fixed window: {cost} {size}x{size} "
          f"({100 - best_fixed[0]:.1f} %); adaptive best (max window {best_adapt[1]}): "
          f"{100 - best_adapt[0]:.1f} %")
    print("- mean seconds per sweep point: " + ", ".join(f"{c} {speed[c]:.2f} s" for c in speed)
          + f"; fastest: {fastest}")
    print("\nPruning (seed 000), SSD 7x7 plain WTA:\n")
    print("| delta | accuracy (100 - bad-1) % | Tsukuba exactly right % | seconds "
          "| candidates pruned % |")
    print("|---|---|---|---|---|")
    for delta, (b1, exact, secs, frac) in prune.items():
        print(f"| {'none' if delta is None else f'{delta:g}'} | {100 - b1:.1f} | "
              f"{exact if exact is None else round(exact, 1)} | {secs:.2f} | {100 * frac:.1f} |")


LARGE_SNIPPET = """
import resource, sys, time, numpy as np
sys.path.insert(0, {repo!r})
from workflow.core.stereo_methods import METHODS
h, w, n = 2000, 3000, 256
rng = np.random.RandomState(0)
import cv2
tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + n)).astype(np.float32), (0, 0), 1.2)
tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
# left x shows texture column x, right x' shows column x' + n // 2: d = n // 2 exactly
left = cv2.cvtColor(np.ascontiguousarray(tex[:, :w]), cv2.COLOR_GRAY2BGR)
right = cv2.cvtColor(np.ascontiguousarray(tex[:, n // 2:n // 2 + w]), cv2.COLOR_GRAY2BGR)
del tex
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0, c0 = time.perf_counter(), time.process_time()
res = METHODS[{method!r}](left, right, 0, n)
sec, cpu = time.perf_counter() - t0, time.process_time() - c0
d = res.disparity[:, n:]
ok = np.isfinite(d)
print(sec, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, base / 1024,
      float(np.median(np.abs(d[ok] - n // 2))), float(ok.mean()), cpu)
"""


def large_pair(methods=("window", "census-box", "sgm-census", "opencv-sgbm")):
    out = {}
    for m in methods:
        code = LARGE_SNIPPET.format(repo=str(REPO), method=m)
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        sec, rss, base, med, dens, cpu = map(float, p.stdout.split())
        out[m] = dict(seconds=sec, peak_rss_mb=rss, rss_before_mb=base, median_err_px=med,
                      density=dens, cpu_seconds=cpu)
    print("| method (3000x2000, 256 disparities) | seconds | peak RSS MB | RSS before matching MB "
          "| median abs err px | density |")
    print("|---|---|---|---|---|---|")
    for m, r in out.items():
        print(f"| {m} | {r['seconds']:.1f} | {r['peak_rss_mb']:.0f} | {r['rss_before_mb']:.0f} | "
              f"{r['median_err_px']:.3f} | {100 * r['density']:.1f} % |")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="only scenes whose name contains this")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-seeds", action="store_true")
    ap.add_argument("--json", help="also write all numbers to this file")
    a = ap.parse_args()
    scenes = [load_scene(f) for f in find_scenes(a.data) if a.only in f.name]
    print(f"# bench_match: {len(scenes)} scenes, fastest of {a.repeats} runs, "
          f"{time.strftime('%Y-%m-%d %H:%M')}\n")
    rows = method_table(scenes, a.repeats)
    print_method_table(rows)
    print()
    print_scene_table(rows)
    results = {"methods": rows}
    if not a.skip_seeds:
        print("\n## Seed findings\n")
        sweep, adaptive, prune = seed_findings(scenes, 1)
        print_seed_findings(sweep, adaptive, prune)
        results["sweep"] = {f"{c}-{w}": v for (c, w), v in sweep.items()}
        results["adaptive"] = adaptive
        results["prune"] = {str(k): v for k, v in prune.items()}
    if not a.skip_large:
        print("\n## Large synthetic pair\n")
        results["large"] = large_pair()
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1, default=float))


if __name__ == "__main__":
    main()
