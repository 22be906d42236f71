"""``workflow eval ROOT [--method NAME]``: accuracy on every Middlebury scene under ROOT.

Per scene: bad-0.5/1/2/4 (%) over non-occluded pixels and over all pixels with ground truth (a
missing estimate counts as bad), average error and RMS (px, over pixels with an estimate),
density (%, non-occluded) and seconds; then the means. Scene layouts: see
:mod:`workflow.io.middlebury`.
"""

from __future__ import annotations

import time

import numpy as np

HELP = "evaluate a stereo method on the Middlebury scenes under ROOT (bad-N, RMS, density, time)"

COLUMNS = ("bad0.5", "bad1", "bad2", "bad4")


def evaluate_scene(scene, fn, repeats: int = 1) -> dict:
    """Run ``fn`` on ``scene`` (fastest of ``repeats`` runs) and score it against the GT."""
    from .core.evaluation import disparity_errors

    seconds = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn(scene.left, scene.right, scene.min_disp, scene.max_disp)
        seconds.append(time.perf_counter() - t0)
    nonocc = disparity_errors(result.disparity, scene.gt, scene.nonocc)
    every = disparity_errors(result.disparity, scene.gt, scene.has_gt)
    row = {"scene": scene.name, "seconds": min(seconds)}
    row.update({f"nonocc_{k}": v for k, v in nonocc.items()})
    row.update({f"all_{k}": every[k] for k in COLUMNS})
    return row


def format_table(rows: list[dict]) -> str:
    """Fixed-width table of :func:`evaluate_scene` rows plus a MEAN row."""
    head = ("scene".ljust(38) + " ".join(f"{'n' + c:>8}" for c in COLUMNS) + " "
            + " ".join(f"{'a' + c:>8}" for c in COLUMNS)
            + f" {'avgerr':>7} {'rms':>6} {'dens%':>6} {'sec':>6}")
    lines = [head]
    keys = [f"nonocc_{c}" for c in COLUMNS] + [f"all_{c}" for c in COLUMNS]
    mean = {k: float(np.mean([r[k] for r in rows])) for k in keys + ["nonocc_avgerr", "nonocc_rms",
                                                                     "nonocc_density", "seconds"]}
    for r in rows + [dict(mean, scene="MEAN")]:
        lines.append(r["scene"][:37].ljust(38) + " ".join(f"{r[k]:8.2f}" for k in keys)
                     + f" {r['nonocc_avgerr']:7.2f} {r['nonocc_rms']:6.2f} "
                       f"{r['nonocc_density']:6.1f} {r['seconds']:6.3f}")
    return "\n".join(lines)


def add_arguments(parser) -> None:
    from .stereo_methods import DEFAULT_METHOD

    parser.add_argument("root", help="folder holding Middlebury scenes (e.g. ../shared/data)")
    parser.add_argument("--method", default=DEFAULT_METHOD,
                        help=f"stereo method (default {DEFAULT_METHOD}); see docs/evaluation.md")


def run(args) -> int:
    from .io.middlebury import find_scenes, load_scene
    from .stereo_cli import method_function

    fn = method_function(args.method)
    scenes = find_scenes(args.root)
    rows = []
    print(f"method {args.method}: {len(scenes)} scenes under {args.root}")
    for files in scenes:
        rows.append(evaluate_scene(load_scene(files), fn))
    print(format_table(rows))
    return 0
