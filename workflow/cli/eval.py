"""``workflow eval ROOT [--method NAME]``: accuracy on every Middlebury scene under ROOT.

Per scene: bad-0.5/1/2/4 (%) over non-occluded pixels and over all pixels with ground truth (a
missing estimate counts as bad), average error and RMS (px, over pixels with an estimate),
density (%, non-occluded), bad-2 over untextured pixels (7x7 grey std < 2, among those with
ground truth) and seconds; then the means. ``--method a,b,c`` evaluates several methods in one
run and ends with a comparison (ratios to ``opencv-sgbm`` when it is among them). Scene layouts:
see :mod:`workflow.io.middlebury`.
"""

from __future__ import annotations

import time

import numpy as np

HELP = "evaluate a stereo method on the Middlebury scenes under ROOT (bad-N, RMS, density, time)"

COLUMNS = ("bad0.5", "bad1", "bad2", "bad4")


def evaluate_scene(scene, fn, repeats: int = 1) -> dict:
    """Run ``fn`` on ``scene`` (fastest of ``repeats`` runs) and score it against the GT."""
    from ..core.evaluation import disparity_errors

    seconds = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn(scene.left, scene.right, scene.min_disp, scene.max_disp)
        seconds.append(time.perf_counter() - t0)
    from ..io.middlebury import untextured_mask

    nonocc = disparity_errors(result.disparity, scene.gt, scene.nonocc)
    every = disparity_errors(result.disparity, scene.gt, scene.has_gt)
    flat_mask = untextured_mask(scene.left) & scene.has_gt
    row = {"scene": scene.name, "seconds": min(seconds)}
    row.update({f"nonocc_{k}": v for k, v in nonocc.items()})
    row.update({f"all_{k}": every[k] for k in COLUMNS})
    row["flat_bad2"] = (disparity_errors(result.disparity, scene.gt, flat_mask)["bad2"]
                        if flat_mask.any() else float("nan"))
    row["flat_pixels"] = int(flat_mask.sum())
    return row


def format_table(rows: list[dict]) -> str:
    """Fixed-width table of :func:`evaluate_scene` rows plus a MEAN row."""
    head = ("scene".ljust(38) + " ".join(f"{'n' + c:>8}" for c in COLUMNS) + " "
            + " ".join(f"{'a' + c:>8}" for c in COLUMNS)
            + f" {'avgerr':>7} {'rms':>6} {'dens%':>6} {'flat2':>6} {'sec':>6}")
    lines = [head]
    keys = [f"nonocc_{c}" for c in COLUMNS] + [f"all_{c}" for c in COLUMNS]
    mean = {k: float(np.nanmean([r[k] for r in rows]))
            for k in keys + ["nonocc_avgerr", "nonocc_rms", "nonocc_density", "flat_bad2",
                             "seconds"]}
    for r in rows + [dict(mean, scene="MEAN")]:
        lines.append(r["scene"][:37].ljust(38) + " ".join(f"{r[k]:8.2f}" for k in keys)
                     + f" {r['nonocc_avgerr']:7.2f} {r['nonocc_rms']:6.2f} "
                       f"{r['nonocc_density']:6.1f} {r['flat_bad2']:6.2f} {r['seconds']:6.3f}")
    return "\n".join(lines)


def pooled_flat_bad2(rows: list[dict]) -> float:
    """Bad-2 over all untextured pixels of all scenes together (each pixel counts once)."""
    n = sum(r["flat_pixels"] for r in rows)
    return sum(r["flat_bad2"] * r["flat_pixels"] for r in rows if r["flat_pixels"]) / max(n, 1)


def format_comparison(results: dict[str, list[dict]]) -> str:
    """One line per method: the means, and ratios to opencv-sgbm when it was evaluated."""
    base = results.get("opencv-sgbm")
    head = (f"{'method':<20} {'nbad2':>7} {'abad2':>7} {'flat2':>7} {'flat2pool':>9} "
            f"{'dens%':>6} {'sec':>7}" + ("  nbad2/sgbm abad2/sgbm  sec/sgbm mean max"
                                        if base else ""))
    lines = [head]
    mean = lambda rows, k: float(np.nanmean([r[k] for r in rows]))  # noqa: E731
    for name, rows in results.items():
        line = (f"{name:<20} {mean(rows, 'nonocc_bad2'):7.2f} {mean(rows, 'all_bad2'):7.2f} "
                f"{mean(rows, 'flat_bad2'):7.2f} {pooled_flat_bad2(rows):9.2f} "
                f"{mean(rows, 'nonocc_density'):6.1f} {mean(rows, 'seconds'):7.3f}")
        if base:
            t = [r["seconds"] / b["seconds"] for r, b in zip(rows, base)]
            line += (f"  {mean(rows, 'nonocc_bad2') / mean(base, 'nonocc_bad2'):10.3f} "
                     f"{mean(rows, 'all_bad2') / mean(base, 'all_bad2'):10.3f} "
                     f"{np.mean(t):9.2f} {np.max(t):4.2f}")
        lines.append(line)
    return "\n".join(lines)


def add_arguments(parser) -> None:
    from ..core.stereo_methods import DEFAULT_METHOD
    from .stereo import method_help

    parser.add_argument("root", help="folder holding Middlebury scenes (e.g. ../shared/data)")
    parser.add_argument("--method", default=DEFAULT_METHOD,
                        help=method_help(DEFAULT_METHOD, ", or several separated by commas, "
                                         "evaluated in one run (docs/evaluation.md)"))


def run(args) -> int:
    from ..core.stereo_methods import resolve
    from ..io.middlebury import find_scenes, load_scene
    from .stereo import method_function

    names = [m.strip() for m in args.method.split(",") if m.strip()]
    fns = {name: method_function(name) for name in names}  # unknown names fail before any work
    fns = {resolve(name): fn for name, fn in fns.items()}  # old names print as the new ones
    names = list(fns)
    scenes = find_scenes(args.root)
    results: dict[str, list[dict]] = {name: [] for name in names}
    for files in scenes:
        scene = load_scene(files)
        for name, fn in fns.items():
            results[name].append(evaluate_scene(scene, fn))
    for name, rows in results.items():
        print(f"method {name}: {len(scenes)} scenes under {args.root}")
        print(format_table(rows))
    if len(names) > 1:
        print(format_comparison(results))
    return 0
