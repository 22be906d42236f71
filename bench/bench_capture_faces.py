"""Per-capture depth error on the turntable's box faces and sphere, against the exact truth.

    .venv/bin/python bench/bench_capture_faces.py WORK [--stage match] [--caps cap_00 cap_01]
        [--refine lk|affine] [--json OUT]

For every capture of a finished synthetic run (``WORK`` = ``projects/turntable/work``) the
stage's disparity (``WORK/<stage>/<cap>/disparity.pfm``) is compared with the exact rectified
disparity (``workflow.io.truth``). Each pixel whose true point lies on the box (its true pose
from ``truth/objects.json``) is given the face it lies on (sides -x, +x, -y, +y and the top;
only the inner part, 8 mm in from the face's edges, like the fuse stage's truth check); sphere
pixels are those whose true point is on the sphere, up to 20 deg below its equator. Per face
and for the sphere: the share of pixels matched, the RMS of the error along the face normal (mm;
the estimated point on the pixel's ray minus the true one, matched pixels within 2 px of the
truth), the RMS disparity error (px, same pixels) and the share of matched pixels off by more
than 0.5 px. With ``--refine`` the stored disparity is refined here first (the match stage's
last step, timed) and both are printed: a quick way to compare refinements without a run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.io.images import read_image, read_pfm
from workflow.io.rectified import read_geometry
from workflow.io.truth import read_truth_disparity

FACES = ("-x", "+x", "-y", "+y", "top")
#: the fuse stage's truth check leaves the outer 8 mm of each face out (edges, fattening)
INNER_MM = 8.0


def pixel_classes(geometry, truth_disp, objects):
    """``(face index or -1, sphere mask, true points, unit rays)``: which box face (0-4 of
    FACES) or the sphere each rectified pixel's true point lies on."""
    h, w = truth_disp.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = geometry.depth_mm(truth_disp)
    pts = geometry.backproject(u, v, z) @ np.asarray(geometry.R1, np.float64)   # raw left frame
    face = np.full((h, w), -1, np.int16)
    sphere = np.zeros((h, w), bool)
    for obj in objects:
        c = np.asarray(obj["center_mm"], np.float64)
        if obj["type"] == "box":
            R = np.asarray(obj["axes_R"], np.float64)       # columns: the box axes
            half = np.asarray(obj["edges_mm"], np.float64) / 2
            loc = (pts - c) @ R
            on = np.abs(np.abs(loc) - half) < 0.5            # within 0.5 mm of a face plane
            # the top is the only visible face of axis 2 (the bottom lies on the floor)
            for k, (axis, sign) in enumerate(((0, -1), (0, 1), (1, -1), (1, 1), (2, 0))):
                others = [j for j in range(3) if j != axis]
                inner = np.all(np.abs(loc[..., others]) < half[others] - INNER_MM, axis=-1)
                m = on[..., axis] & inner
                if sign:
                    m &= np.sign(loc[..., axis]) == sign
                face[m] = k
        elif obj["type"] == "sphere":
            r = obj.get("radius_mm", obj.get("diameter_mm", 0) / 2)
            dist = np.linalg.norm(pts - c, axis=-1)
            sphere |= np.abs(dist - r) < 0.5
    return face, sphere, pts


def scores(geometry, disp, truth, face, sphere, pts, objects):
    """{region: {matched %, rms_mm, rms_px, off05 %}} of ``disp``."""
    h, w = disp.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    est = geometry.backproject(u, v, geometry.depth_mm(disp)) @ np.asarray(geometry.R1)
    err_px = disp.astype(np.float64) - truth
    matched = np.isfinite(disp)
    good = matched & (np.abs(err_px) <= 2)
    box = next(o for o in objects if o["type"] == "box")
    R = np.asarray(box["axes_R"], np.float64)
    out = {}
    for k, name in enumerate(FACES):
        m = face == k
        if m.sum() < 50:
            continue
        axis = min(k // 2, 2)
        # along the outward normal (+ = out of the box); the top is the face of axis 2
        # away from the floor, whose side the truth gives
        sign = (-1.0 if name[0] == "-" else 1.0) if k < 4 else float(np.sign(np.nanmedian(
            ((pts - np.asarray(box["center_mm"])) @ R)[..., 2][m])))
        n_dev = sign * ((est - pts) @ R)[..., axis]
        out[name] = _row(m, matched, good, n_dev, err_px)
    sph = next((o for o in objects if o["type"] == "sphere"), None)
    if sph is not None and sphere.sum() >= 50:
        cs = np.asarray(sph["center_mm"], np.float64)
        r = sph.get("radius_mm", sph.get("diameter_mm", 0) / 2)
        out["sphere"] = _row(sphere, matched, good, np.linalg.norm(est - cs, axis=-1) - r, err_px)
    return out


def _row(m, matched, good, dev_mm, err_px):
    g = m & good
    return {"n": int(m.sum()), "matched_pct": 100.0 * matched[m].mean(),
            "rms_mm": float(np.sqrt(np.mean(dev_mm[g] ** 2))) if g.any() else float("nan"),
            "rms_px": float(np.sqrt(np.mean(err_px[g] ** 2))) if g.any() else float("nan"),
            "mean_mm": float(np.mean(dev_mm[g])) if g.any() else float("nan"),
            "off05_pct": 100.0 * float((np.abs(err_px[m & matched]) > 0.5).mean())
            if (m & matched).any() else float("nan")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("--stage", default="match")
    ap.add_argument("--caps", nargs="*")
    ap.add_argument("--refine", choices=("lk",))
    ap.add_argument("--opts", default="{}", help="RefineOptions overrides (JSON) for --refine")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    work = args.work
    caps = args.caps or sorted(p.name for p in (work / args.stage).iterdir() if p.is_dir())
    table = {}
    for cap in caps:
        geometry = read_geometry(work / "rectify" / cap / "stereo.yaml")
        truth_dir = work / "synth" / cap / "truth"
        truth = read_truth_disparity(truth_dir, geometry).astype(np.float64)
        objects = json.loads((truth_dir / "objects.json").read_text())["objects"]
        face, sphere, pts = pixel_classes(geometry, truth, objects)
        disp = read_pfm(work / args.stage / cap / "disparity.pfm")
        variants = {args.stage: disp}
        if args.refine:
            from dataclasses import replace

            from workflow.core.refine import refine_disparity
            from workflow.core.refine_options import RefineOptions

            left = read_image(work / "rectify" / cap / "left.png")
            right = read_image(work / "rectify" / cap / "right.png")
            t0 = time.perf_counter()
            opts = replace(RefineOptions(), **json.loads(args.opts))
            variants[args.refine], _ = refine_disparity(left, right, disp, opts)
            print(f"{cap} refine {time.perf_counter() - t0:.1f} s", flush=True)
        for vname, d in variants.items():
            res = scores(geometry, d, truth, face, sphere, pts, objects)
            table.setdefault(vname, {})[cap] = res
            print(f"{cap} {vname:10s} " + "  ".join(
                f"{r}: {s['matched_pct']:.0f}% {s['rms_mm']:.2f}mm {s['rms_px']:.3f}px "
                f"off.5 {s['off05_pct']:.0f}%" for r, s in res.items()), flush=True)
    for vname, caps_res in table.items():
        regions = sorted({r for res in caps_res.values() for r in res}, key=lambda r: (
            FACES + ("sphere",)).index(r))
        summary = {}
        for r in regions:
            rows = [res[r] for res in caps_res.values() if r in res]
            n = np.array([s["n"] * s["matched_pct"] for s in rows])
            summary[r] = {"matched_pct": float(np.mean([s["matched_pct"] for s in rows])),
                          "rms_mm": float(np.sqrt(np.nansum(n * np.square(
                              [s["rms_mm"] for s in rows])) / n.sum())),
                          "rms_px": float(np.sqrt(np.nansum(n * np.square(
                              [s["rms_px"] for s in rows])) / n.sum())),
                          "mean_mm": float(np.nansum(n * np.array(
                              [s["mean_mm"] for s in rows])) / n.sum())}
        print(f"ALL {vname:10s} " + "  ".join(
            f"{r}: {s['matched_pct']:.0f}% {s['rms_mm']:.2f}mm {s['rms_px']:.3f}px "
            f"mean {s['mean_mm']:+.2f}mm" for r, s in summary.items()))
        table[vname]["all"] = summary
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
