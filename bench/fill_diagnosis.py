"""Where the default pipeline's bad-2 pixels are, by the fill's source, and the border step alone.

For each visible Middlebury scene the default matcher (``window``) runs once and the trusted fill
runs up to its last step (``core.fill_border.fill_unmatchable``); the step's inputs are stored
(``save``). ``score`` then runs only that last step on the stored inputs, so that variants of it
can be compared on the same matches and planes in seconds per scene, and prints, per scene and as
fold means, the share of all pixels with ground truth that are bad-2 (missing = bad) split into
the fill's classes:

* ``matched``: kept matches that are off by more than 2 px;
* ``plane vis`` / ``plane occ``: plane-filled pixels, visible / occluded in the right view by the
  ground truth (the non-occluded mask);
* ``interp vis`` / ``interp occ``: interpolated pixels (the row fill and the border step);
* ``border``: of all of those, the pixels of the left-border zone (``x - gt < 0``).

Fold A = middlebury_2014_quarter + middlebury_2003, fold B = middlebury_2001 +
middlebury_2005_2006_third (as in bench_crossval.py). Usage::

    nice .venv/bin/python bench/fill_diagnosis.py save /tmp/fill_diag [--data ../shared/data]
    nice .venv/bin/python bench/fill_diagnosis.py score /tmp/fill_diag [--set key=value ...]

``--set`` passes keyword arguments to ``fill_unmatchable`` (e.g. ``--set occlusion=False``);
``score`` passes the scene's views as ``fill`` does (the ownership test), ``--set left=None
--set right=None`` runs the step without them.

To compare changes of the whole fill (not only its last step), ``matches`` stores the matcher's
output per scene once and ``refill`` reruns the whole ``fill`` on it with the code as it is
(``--set`` then sets ``FillOptions`` fields) and prints the same table::

    nice .venv/bin/python bench/fill_diagnosis.py matches /tmp/fill_match [--data ../shared/data]
    nice .venv/bin/python bench/fill_diagnosis.py refill /tmp/fill_match [--set key=value ...]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core import fill_border
from workflow.core.mondrian import INTERPOLATED, MATCHED, PLANE, fill, range_top
from workflow.core.stereo_methods import METHODS
from workflow.io.middlebury import find_scenes, load_scene

FOLDS = {"A": ("middlebury_2014_quarter", "middlebury_2003"),
         "B": ("middlebury_2001", "middlebury_2005_2006_third")}
CLASSES = ("all", "matched", "plane vis", "plane occ", "interp vis", "interp occ", "border")


def _scenes(data: str, only: str):
    fold_of = {ds: f for f, names in FOLDS.items() for ds in names}
    for files in find_scenes(data):
        ds = files.name.split("/")[0]
        if ds in fold_of and only in files.name:
            yield fold_of[ds], files


def save(out: Path, data: str, only: str) -> None:
    """Run the matcher and the fill up to its border step; store that step's inputs."""
    out.mkdir(parents=True, exist_ok=True)
    real = fill_border.fill_unmatchable
    for fold, files in _scenes(data, only):
        s = load_scene(files)
        got = {}

        def capture(dense, kept, min_disp, max_disp, got=got, **kw):
            got.update(dense=dense.copy(), kept=kept.copy(), min_disp=min_disp,
                       max_disp=max_disp, planed=kw["planed"].copy(),
                       labels=kw["labels"].copy())
            return real(dense, kept, min_disp, max_disp, **kw)

        base = METHODS["window"](s.left, s.right, s.min_disp, s.max_disp)
        fill_border.fill_unmatchable = capture
        try:
            dense, source = fill(s.left, s.right, base.disparity, base.confidence, s.min_disp,
                                 range_top(s.max_disp))
        finally:
            fill_border.fill_unmatchable = real
        np.savez_compressed(out / (s.name.replace("/", "__") + ".npz"), fold=fold,
                            name=s.name, final=dense, source=source, **got)
        print(f"{s.name}: saved", file=sys.stderr, flush=True)


def save_matches(out: Path, data: str, only: str) -> None:
    """Run the default matcher once per scene and store its disparity and confidence."""
    out.mkdir(parents=True, exist_ok=True)
    for fold, files in _scenes(data, only):
        s = load_scene(files)
        base = METHODS["window"](s.left, s.right, s.min_disp, s.max_disp)
        np.savez_compressed(out / (s.name.replace("/", "__") + ".npz"), fold=fold, name=s.name,
                            disparity=base.disparity, confidence=base.confidence)
        print(f"{s.name}: matches saved", file=sys.stderr, flush=True)


def refill(cache: Path, data: str, only: str, kw: dict, quiet: bool = False) -> dict:
    """The whole fill (``FillOptions`` with ``kw``) on the stored matches; like :func:`score`."""
    from workflow.core.fill_options import FillOptions

    opts = FillOptions(**kw)
    rows = []
    for fold, files, z, s in _stored(cache, data, only):
        dense, src = fill(s.left, s.right, z["disparity"], z["confidence"], s.min_disp,
                          range_top(s.max_disp), opts)
        rows.append(_row(fold, s, dense, src, quiet))
    return {"rows": rows, "means": _means(rows)}


def _stored(cache: Path, data: str, only: str):
    """``(fold, files, stored arrays, scene)`` of each scene with a file in ``cache``."""
    for fold, files in _scenes(data, only):
        path = cache / (files.name.replace("/", "__") + ".npz")
        if path.exists():
            yield fold, files, np.load(path), load_scene(files)


def _row(fold, s, dense, src, quiet):
    """One scene's classes (checked: finite and inside the search range), printed unless quiet."""
    c = classes(dense, src, s)
    assert np.isfinite(dense).all() and dense.min() >= s.min_disp and \
        dense.max() < s.max_disp, s.name
    if not quiet:
        print(f"{s.name:40s} " + " ".join(f"{c[k]:6.2f}" for k in CLASSES),
              file=sys.stderr, flush=True)
    return fold, s.name, c


def _means(rows) -> dict:
    means = {}
    for f in FOLDS:
        sel = [c for fold, _, c in rows if fold == f]
        means[f] = {k: float(np.mean([c[k] for c in sel])) if sel else float("nan")
                    for k in (*CLASSES, "density")}
    sel = [c for _, _, c in rows]
    means["all"] = {k: float(np.mean([c[k] for c in sel])) for k in (*CLASSES, "density")}
    return means


def classes(disp, source, scene) -> dict[str, float]:
    """Share (%) of the pixels with ground truth that are bad-2, per class (module doc)."""
    gt, has = scene.gt, scene.has_gt
    n = max(int(has.sum()), 1)
    with np.errstate(invalid="ignore"):
        bad = has & ~(np.abs(disp - np.where(has, gt, 0)) <= 2)
    x = np.arange(gt.shape[1])[None]
    border = has & (x - np.where(has, gt, 0) < 0)
    occ = has & ~scene.nonocc
    pct = lambda m: 100.0 * float((bad & m).sum()) / n
    return {"all": pct(has), "matched": pct(source == MATCHED),
            "plane vis": pct((source == PLANE) & ~occ), "plane occ": pct((source == PLANE) & occ),
            "interp vis": pct((source == INTERPOLATED) & ~occ),
            "interp occ": pct((source == INTERPOLATED) & occ),
            "border": pct(border & (source != MATCHED)),
            "density": 100.0 * float((np.isfinite(disp) & (disp >= scene.min_disp)
                                      & (disp < scene.max_disp))[has].mean())}


def score(cache: Path, data: str, only: str, kw: dict, quiet: bool = False) -> dict:
    """Run the border step with ``kw`` on the stored inputs; per scene and fold means."""
    rows = []
    for fold, files, z, s in _stored(cache, data, only):
        pre_source = np.where(z["kept"], MATCHED, np.where(z["planed"], PLANE, INTERPOLATED))
        dense, changed = fill_border.fill_unmatchable(
            z["dense"], z["kept"], float(z["min_disp"]), float(z["max_disp"]),
            planed=z["planed"], labels=z["labels"], **{"left": s.left, "right": s.right, **kw})
        src = pre_source.astype(np.uint8)
        src[changed] = INTERPOLATED
        rows.append(_row(fold, s, dense, src, quiet))
    return {"rows": rows, "means": _means(rows)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("save", "score", "matches", "refill"))
    ap.add_argument("cache")
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--only", default="")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    if args.mode == "save":
        save(Path(args.cache), args.data, args.only)
        return 0
    if args.mode == "matches":
        save_matches(Path(args.cache), args.data, args.only)
        return 0
    kw = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in args.set)}
    print(f"{'scene':40s} " + " ".join(f"{k[:6]:>6s}" for k in CLASSES), file=sys.stderr)
    run = refill if args.mode == "refill" else score
    res = run(Path(args.cache), args.data, args.only, kw)
    step = "fill" if args.mode == "refill" else "fill_unmatchable"
    print(f"\n{step} {kw or 'defaults'}: mean % of GT pixels bad-2, by class\n")
    print("| fold | " + " | ".join(CLASSES) + " | density |")
    print("|---|" + "---|" * (len(CLASSES) + 1))
    for f, m in res["means"].items():
        print(f"| {f} | " + " | ".join(f"{m[k]:.2f}" for k in CLASSES)
              + f" | {m['density']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
