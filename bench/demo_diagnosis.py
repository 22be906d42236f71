"""Where the planefill stage's bad-2 pixels are on a synthetic capture, against its exact truth.

Reads a finished run's ``work/`` folder (synth, rectify, match, planefill) and splits the bad-2
pixels (|estimate - truth| > 2 px, over all pixels with truth: the stage's ``truth_bad2``) by

* **source** (``planefill/<cap>/source.png``: 1 matched, 2 plane-filled, 3 interpolated);
* **fill step** (the fill is rerun on the stored matches with its steps recorded; the rerun must
  give the stored map): ``matched``, ``segment plane`` (step 9's planes), ``row interp`` (step
  9's background-side row fill), ``behind wall`` (``fill_behind``), ``border zone`` and
  ``occlusion`` (``fill_border``: pixels it replaced whose output has no partner, ``x - d < 0``,
  and the others);
* **visibility by the truth** (``workflow.core.truth.visibility``): ``visible`` (the right
  camera sees the point), ``occluded`` (a nearer surface to its right takes its place in the
  right view) and ``border`` (``x - d < 0``: left of the right image);
* **object** (``truth/labels_left.png`` mapped into the rectified frame like the depth).

Every share is in % of all pixels with truth, so each table's column sums to the stage's
``truth_bad2``. ``--figure`` writes the bad pixels coloured by fill step over the left view.

Usage::

    nice .venv/bin/python bench/demo_diagnosis.py projects/demo/work [--figure /tmp/x.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core import fill_behind, fill_border, mondrian
from workflow.core.fill_options import FillOptions
from workflow.core.truth import _raw_lookup, truth_scores, visibility
from workflow.io.filestorage import read_storage
from workflow.io.images import read_image, read_pfm
from workflow.io.rectified import read_geometry
from workflow.io.truth import read_truth_disparity

STEPS = ("matched", "segment plane", "row interp", "behind wall", "border zone", "occlusion")
#: figure colours (BGR) of the steps
COLOURS = {"matched": (0, 0, 255), "segment plane": (255, 0, 255), "row interp": (0, 255, 255),
           "behind wall": (255, 255, 0), "border zone": (0, 160, 0), "occlusion": (255, 0, 0)}


def rectified_labels(truth_dir: Path, geometry) -> tuple[np.ndarray, dict]:
    """Truth labels (nearest raw pixel of each rectified ray) and their names."""
    labels_raw = read_image(truth_dir / "labels_left.png", grey=True)
    with read_storage(truth_dir / "rig_true.yaml", what="true rig", fix_missing="rerun synth",
                      fix_key="rerun synth") as (_, node):
        K1, D1 = node("K1").mat(), node("D1").mat()
    _, inside, *_, near = _raw_lookup(K1, D1, geometry, labels_raw.shape)
    w, h = geometry.image_size
    out = np.zeros(h * w, np.int32)
    out[inside] = labels_raw[near]
    meta = json.loads((truth_dir / "objects.json").read_text())
    names = {0: "nothing", **{int(k): v for k, v in meta.get("labels", {}).items()}}
    return out.reshape(h, w), names


def fill_steps(work: Path, cap: str, opts: FillOptions):
    """Rerun the fill on the stored matches; ``(dense, source, step)`` with ``step`` the index
    into STEPS of what gave each pixel its value."""
    from workflow.stages.planefill import _search_range

    left = read_image(work / "rectify" / cap / "left.png")
    right = read_image(work / "rectify" / cap / "right.png")
    disp = read_pfm(work / "match" / cap / "disparity.pfm")
    conf = read_pfm(work / "match" / cap / "confidence.pfm")
    edges = mondrian.edge_search_range(disp, left.shape[1], opts)
    d_min, d_max = _search_range(work / "match" / cap / "search_range.json", edges,
                                 left.shape[1])
    rec = {}
    real_compose, real_behind = mondrian._compose, fill_behind.behind_walls
    real_border = fill_border.fill_unmatchable

    def compose(*a, **kw):
        out = real_compose(*a, **kw)
        rec["compose"] = (out[0].copy(), out[1].copy())
        return out

    def behind(dense, *a, **kw):
        out = real_behind(dense, *a, **kw)
        rec["behind"] = out[0] != dense
        return out

    def border(dense, *a, **kw):
        out = real_border(dense, *a, **kw)
        rec["border"] = out[1].copy()
        return out

    mondrian._compose, fill_behind.behind_walls = compose, behind
    fill_border.fill_unmatchable = border
    try:
        dense, source = mondrian.fill(left, right, disp, conf, d_min, mondrian.range_top(d_max),
                                      opts, edge_range=edges)
    finally:
        mondrian._compose, fill_behind.behind_walls = real_compose, real_behind
        fill_border.fill_unmatchable = real_border
    src0 = rec["compose"][1]
    step = np.where(src0 == mondrian.MATCHED, 0, np.where(src0 == mondrian.PLANE, 1, 2))
    if "behind" in rec:
        step = np.where(rec["behind"], 3, step)
    if "border" in rec:
        x = np.arange(dense.shape[1])[None, :]
        step = np.where(rec["border"], np.where(x - dense < 0, 4, 5), step)
    return dense, source, step, left


def table(title, keys, names, bad, has):
    n = max(int(has.sum()), 1)
    print(f"\n{title:<16} {'pixels %':>9} {'bad-2 %':>9} {'bad in class %':>15}")
    tot_px = tot_bad = 0.0
    for k in keys:
        m = has & (names == k)
        px, b = 100.0 * m.sum() / n, 100.0 * (m & bad).sum() / n
        if px == 0:
            continue
        tot_px, tot_bad = tot_px + px, tot_bad + b
        print(f"{k!s:<16} {px:9.3f} {b:9.3f} {100.0 * b / px:15.2f}")
    print(f"{'total':<16} {tot_px:9.3f} {tot_bad:9.3f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("work", type=Path, help="a finished run's work/ folder")
    ap.add_argument("--cap", default=None, help="capture (default: every one)")
    ap.add_argument("--figure", type=Path, default=None, help="PNG of the bad pixels by step")
    ap.add_argument("--set", nargs="*", default=[], help="FillOptions field=value for the rerun")
    args = ap.parse_args(argv)
    import ast
    import dataclasses

    opts = FillOptions()
    if args.set:
        opts = dataclasses.replace(opts, **{k: ast.literal_eval(v) for k, v in
                                            (s.split("=", 1) for s in args.set)})
    work = args.work
    caps = [args.cap] if args.cap else sorted(p.name for p in (work / "planefill").iterdir()
                                              if p.is_dir())
    for cap in caps:
        geometry = read_geometry(work / "rectify" / cap / "stereo.yaml")
        truth_dir = work / "synth" / cap / "truth"
        truth = read_truth_disparity(truth_dir, geometry)
        stored = read_pfm(work / "planefill" / cap / "disparity.pfm")
        stored_src = read_image(work / "planefill" / cap / "source.png", grey=True)
        dense, source, step, left = fill_steps(work, cap, opts)
        same = bool(np.array_equal(dense, stored) and np.array_equal(source, stored_src))
        print(f"== {cap}: rerun of the fill {'reproduces' if same else 'DIFFERS FROM'} the "
              "stored planefill output" + ("" if not args.set else f" (set {args.set})"))
        has = np.isfinite(truth)
        bad = has & ~(np.abs(np.where(has, dense, 0) - np.where(has, truth, 0)) <= 2)
        sc = truth_scores(dense, truth)
        print(f"truth_bad2 {sc['bad2']:.3f} %  truth_bad1 {sc['bad1']:.3f} %  "
              f"(pixels with truth: {sc['truth_share']:.2f} % of the image); bad-2 over the "
              f"visible {sc['visible_bad2']:.3f} %, occluded {sc['occluded_bad2']:.3f} %, "
              f"border-zone {sc['border_bad2']:.3f} % pixels")
        table("source", ["matched", "plane", "interp"],
              np.array(["", "matched", "plane", "interp"])[source], bad, has)
        table("fill step", STEPS, np.array(STEPS)[step], bad, has)
        vis = visibility(truth)
        vnames = np.array(["visible", "occluded", "border", "none"])[vis]
        table("visibility", ["visible", "occluded", "border"], vnames, bad, has)
        for v in ("visible", "occluded", "border"):
            m = has & (vnames == v)
            print(f"  {v}: bad-2 over its own pixels {100.0 * (bad & m).sum() / max(m.sum(), 1):.2f}"
                  " %")
        labels, lnames = rectified_labels(truth_dir, geometry)
        lab = np.array([lnames.get(i, str(i)) for i in range(int(labels.max()) + 1)])[labels]
        table("object", sorted(set(lnames.values())), lab, bad, has)
        # step x visibility (points of all pixels with truth)
        n = max(int(has.sum()), 1)
        print(f"\n{'step x vis':<16}" + "".join(f"{v:>10}" for v in ("visible", "occluded",
                                                                     "border")))
        for k, s in enumerate(STEPS):
            row = [100.0 * (bad & (step == k) & (vnames == v)).sum() / n
                   for v in ("visible", "occluded", "border")]
            print(f"{s:<16}" + "".join(f"{x:10.3f}" for x in row))
        print(f"\n{'object x step':<16}" + "".join(f"{s[:9]:>10}" for s in STEPS))
        for name in sorted(set(lnames.values())):
            row = [100.0 * (bad & (step == k) & (lab == name)).sum() / n
                   for k in range(len(STEPS))]
            if sum(row) > 0:
                print(f"{name:<16}" + "".join(f"{x:10.3f}" for x in row))
        if args.figure:
            import cv2

            grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY) if left.ndim == 3 else left
            img = cv2.cvtColor((grey // 2 + 64).astype(np.uint8), cv2.COLOR_GRAY2BGR)
            for k, s in enumerate(STEPS):
                img[bad & (step == k)] = COLOURS[s]
            y = 20
            for s in STEPS:
                cv2.putText(img, s, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, COLOURS[s], 2)
                y += 22
            path = args.figure if len(caps) == 1 else \
                args.figure.with_name(f"{args.figure.stem}_{cap}{args.figure.suffix}")
            cv2.imwrite(str(path), img)
            print(f"\nfigure: {path}")


if __name__ == "__main__":
    main()
