"""Mesh vertices against Middlebury 2014 ground truth, with the pipeline's defaults.

Every scene of ``<data>/middlebury_2014_quarter`` becomes a one-capture project with
``calibration: {calib_txt: ...}``; ``workflow run --until mesh`` makes its mesh with the defaults
(plus any ``--set``). Each mesh vertex is projected into the left image (``u = f X / Z + cx``,
``v = f Y / Z + cy``; the frame is the rectified one, R1 = identity for calib.txt) and judged
where that pixel has ground truth: ``Z_gt = f B / (d_gt + doffs)`` from ``disp0GT.pfm``. The
error is the depth difference along the pixel's line of sight, ``|Z - Z_gt|``.

Per scene it prints the share of judged vertices with ``|Z - Z_gt| > 2 % Z_gt``, the median and
90th percentile of ``|Z - Z_gt|`` (mm), and the vertices kept: mesh vertices / triangulated
points (points.ply). ``--before-repo`` runs the same projects with another checkout of the
package (e.g. the main branch before the trusted-depth change) and prints both tables.
``--calibrate`` also prints the disparity-error tables that the uncertainty constants of
``workflow.core.depth_trust`` were read from (matched pixels by confidence, plane-filled and
interpolated pixels), separately for the scenes used to choose them and for the others.

Usage::

    .venv/bin/python bench/bench_mesh_truth.py [--data ../shared/data] [--work /tmp/mesh_truth]
        [--before-repo ../main] [--set mesh.trusted_only=false] [--calibrate] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.io.images import read_pfm  # noqa: E402
from workflow.io.mesh_io import read_ply  # noqa: E402
from workflow.io.middlebury_calib import read_middlebury_calib  # noqa: E402

#: the scenes the uncertainty constants were chosen on; the others only report
CHOSEN = ("Adirondack", "Motorcycle", "Playroom", "Teddy")


def run_scene(scene_dir: Path, work: Path, repo: Path, sets: list[str]) -> Path:
    """Write the scene's project under ``work`` and run it until the mesh with ``repo``."""
    proj = work / scene_dir.name
    proj.mkdir(parents=True, exist_ok=True)
    (proj / "project.yaml").write_text(
        "schema_version: 1\n"
        f"name: {scene_dir.name}\n"
        f"calibration: {{calib_txt: {scene_dir / 'calib.txt'}}}\n"
        "captures:\n"
        f"  - {{name: {scene_dir.name}, left: {scene_dir / 'im0.png'}, "
        f"right: {scene_dir / 'im1.png'}}}\n")
    cmd = [sys.executable, "-m", "workflow", "run", "-q", "--until", "mesh"]
    for s in sets:
        cmd += ["--set", s]
    env = dict(os.environ, PYTHONPATH=str(repo))
    subprocess.run(cmd + [str(proj / "project.yaml")], check=True, env=env, cwd=repo)
    return proj / "work"


def judge(scene_dir: Path, work: Path) -> dict:
    """Vertex errors of a scene's mesh against its ground truth."""
    name = scene_dir.name
    gt = read_pfm(scene_dir / "disp0GT.pfm")
    h, w = gt.shape
    g = read_middlebury_calib(scene_dir / "calib.txt").geometry((w, h))
    v = read_ply(work / "mesh" / name / "mesh.ply")[0].astype(np.float64)
    n_points = len(read_ply(work / "triangulate" / name / "points.ply")[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(g.f_px * v[:, 0] / v[:, 2] + g.cx_px)
        r = np.rint(g.f_px * v[:, 1] / v[:, 2] + g.cy_px)
    inside = (v[:, 2] > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
    d_gt = np.full(len(v), np.inf)
    d_gt[inside] = gt[r[inside].astype(int), u[inside].astype(int)]
    ok = np.isfinite(d_gt)
    z_gt = g.f_px * g.baseline_mm / (d_gt[ok] + g.doffs_px)
    dz = np.abs(v[ok, 2] - z_gt)
    return {"scene": name, "vertices": len(v), "judged": int(ok.sum()),
            "bad": int((dz > 0.02 * z_gt).sum()),
            "share_gt2pct": float(np.mean(dz > 0.02 * z_gt)) if ok.any() else None,
            "median_mm": float(np.median(dz)) if ok.any() else None,
            "p90_mm": float(np.percentile(dz, 90)) if ok.any() else None,
            "kept": len(v) / max(n_points, 1)}


def table(rows: list[dict], title: str) -> str:
    out = [f"**{title}**", "",
           "| scene | used to choose | judged vertices | share > 2 % | median mm | p90 mm | "
           "vertices kept |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['scene']} | {'yes' if r['scene'] in CHOSEN else 'no'} | "
                   f"{r['judged']} | {100 * r['share_gt2pct']:.1f} % | {r['median_mm']:.1f} | "
                   f"{r['p90_mm']:.0f} | {100 * r['kept']:.0f} % |")
    for label, sel in (("pooled, choosing scenes", [r for r in rows if r["scene"] in CHOSEN]),
                       ("pooled, other scenes", [r for r in rows if r["scene"] not in CHOSEN]),
                       ("pooled, all", rows)):
        if sel:
            share = sum(r["bad"] for r in sel) / max(sum(r["judged"] for r in sel), 1)
            out.append(f"| {label} | | {sum(r['judged'] for r in sel)} | {100 * share:.1f} % "
                       "| | | |")
    return "\n".join(out)


def calibration_tables(scenes: list[Path], runs: Path) -> str:
    """Disparity errors (px) by source and confidence: the data behind the sigma constants."""
    from workflow.core.depth_trust import nearby_jump_px

    def spread(e):   # the sigma convention of depth_trust: 95 % of errors within 1.96 sigma
        return np.percentile(e, 95) / 1.96

    out = []
    for label, sel in (("choosing", [s for s in scenes if s.name in CHOSEN]),
                       ("checking", [s for s in scenes if s.name not in CHOSEN])):
        err, conf, src, jump, sup, jd = [], [], [], [], [], []
        for sd in sel:
            work = runs / sd.name / "work"
            gt = read_pfm(sd / "disp0GT.pfm")
            disp = read_pfm(work / "planefill" / sd.name / "disparity.pfm")
            _, _, a, _ = read_ply(work / "triangulate" / sd.name / "points.ply")
            rr, cc = a["row"], a["col"]
            ok = np.isfinite(gt[rr, cc])
            err.append(np.abs(disp[rr, cc] - gt[rr, cc])[ok])
            conf.append(a["confidence"][ok])
            src.append(a["source"][ok])
            j = np.maximum(nearby_jump_px(disp, 6), nearby_jump_px(
                read_pfm(work / "match" / sd.name / "disparity.pfm"), 6))
            jump.append(j[rr, cc][ok])
            # plane-filled pixels: their support (planefill's plane_support.pfm) and the jumps of
            # the dense map alone, as depth_trust counts them (3 x 3 median without plateaus)
            sp_path = work / "planefill" / sd.name / "plane_support.pfm"
            sup.append(read_pfm(sp_path)[rr, cc][ok] if sp_path.is_file()
                       else np.full((int(ok.sum()), 3), [np.inf, 0, 0]))
            jd.append(nearby_jump_px(disp, 6, 3)[rr, cc][ok])
        e, c, s, j = (np.concatenate(x) for x in (err, conf, src, jump))
        sup, jd = np.concatenate(sup), np.concatenate(jd)
        out += [f"**{label} scenes** ({', '.join(x.name for x in sel)}): disparity error, px, "
                "of points with no discontinuity within 6 px (J = 0) unless stated", "",
                "| points | n | median confidence | sigma (95 % / 1.96) | sigma x sqrt(c) |",
                "|---|---:|---:|---:|---:|"]
        m = (s == 1) & (j == 0)
        edges = np.quantile(c[m], np.linspace(0, 1, 7))
        for lo, hi in zip(edges[:-1], edges[1:]):
            b = m & (c >= lo) & (c <= hi)
            cm = float(np.median(c[b]))
            out.append(f"| matched, c in [{lo:.2f}, {hi:.2f}] | {b.sum()} | {cm:.2f} | "
                       f"{spread(e[b]):.3f} | {spread(e[b]) * np.sqrt(cm):.3f} |")
        for name, b in (("plane-filled", (s == 2) & (j == 0)),
                        ("interpolated", (s == 3) & (j == 0)),
                        ("matched, J in (1, 4] px", (s == 1) & (j > 1) & (j <= 4)),
                        ("matched, J in (4, 16] px", (s == 1) & (j > 4) & (j <= 16)),
                        ("matched, J > 16 px", (s == 1) & (j > 16))):
            if b.any():
                out.append(f"| {name} | {b.sum()} | | {spread(e[b]):.3f} | "
                           f"(median J {np.median(j[b]):.1f}) |" if "J" in name else
                           f"| {name} | {b.sum()} | | {spread(e[b]):.3f} | |")
        out += ["", ("plane-filled points by their support (plane_support.pfm: distance to the "
                     "nearest match on their plane; planes with >= 1000 such matches) and the "
                     "jumps of the dense map alone (J_dense)"), "",
                "| plane-filled points | n | mean distance px | sigma (95 % / 1.96) |",
                "|---|---:|---:|---:|"]
        fill = s == 2
        dist, n_on = sup[:, 0], sup[:, 2]
        ok = fill & (n_on >= 1000) & np.isfinite(dist)
        for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 5), (5, 8), (8, 12), (12, 20)):
            b = ok & (jd == 0) & (dist > lo) & (dist <= hi)
            if b.sum() > 30:
                out.append(f"| supported, J_dense = 0, distance in ({lo}, {hi}] | {b.sum()} | "
                           f"{dist[b].mean():.1f} | {spread(e[b]):.3f} |")
        for name, b in (("supported, J_dense in (1, 4] px, distance <= 8", ok & (dist <= 8) &
                         (jd > 1) & (jd <= 4)),
                        ("supported, J_dense > 4 px, distance <= 8", ok & (dist <= 8) & (jd > 4)),
                        ("fewer than 1000 matches on the plane", fill & (n_on < 1000)),
                        ("outside the plane's support span (distance inf)",
                         fill & ~np.isfinite(dist))):
            if b.sum() > 30:
                out.append(f"| {name} | {b.sum()} | | {spread(e[b]):.3f} |")
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_data = os.environ.get("WORKFLOW_SHARED_DATA", str(REPO.parent / "shared" / "data"))
    ap.add_argument("--data", default=default_data)
    ap.add_argument("--work", default="/tmp/mesh_truth")
    ap.add_argument("--before-repo", help="another checkout of the package, run as 'before'")
    ap.add_argument("--set", action="append", default=[], help="STAGE.PARAM=VALUE (after only)")
    ap.add_argument("--scenes", help="comma-separated subset")
    ap.add_argument("--calibrate", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    root = Path(args.data) / "middlebury_2014_quarter"
    scenes = sorted(p for p in root.iterdir() if (p / "calib.txt").is_file())
    if args.scenes:
        scenes = [p for p in scenes if p.name in args.scenes.split(",")]
    if not scenes:
        print(f"{root}: no Middlebury scenes (calib.txt); fix --data", file=sys.stderr)
        return 2
    results = {}
    runs = [("before", Path(args.before_repo).resolve(), [])] if args.before_repo else []
    # the plane-fill rows of --calibrate read planefill's plane_support.pfm, written on request
    runs.append(("after", REPO, args.set + (["planefill.plane_support=true"] if args.calibrate
                                            else [])))
    for label, repo, sets in runs:
        work = Path(args.work) / label
        rows = [judge(sd, run_scene(sd, work, repo, sets)) for sd in scenes]
        results[label] = rows
        print(table(rows, f"{label}: {repo}" + (f" with {' '.join(sets)}" if sets else "")))
        print()
    if args.calibrate:
        print(calibration_tables(scenes, Path(args.work) / "after"))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
