"""Where the fused box faces stand out, and which views' votes put them there.

    .venv/bin/python bench/fuse_face_votes.py [projects/turntable/project.yaml]
        [--overrides JSON] [--out /tmp/fuse_face_votes] [--reuse]

Runs the fuse stage of this tree (the project's ``stages.fuse`` with the overrides) on a
finished run's upstream outputs, keeps the depth maps, poses and volume it builds, and prints,
for each side face of the true box (synthetic projects):

* the offset map of the face: the outermost solid voxel along the face normal over the face's
  inner part (8 mm in from its edges), its percentiles, and the share of the face standing
  more than 1.5 mm out (plateaus) or in;
* for the voxels that are solid although they lie 1.5 to 5 mm in front of the true face
  (plateau voxels): per capture, what its pixel there holds -- matched depth (with its error
  against the exact rendered depth), band depth (plane fill), a small hole (hole votes), a
  larger hole, or not seen -- and how that capture voted, so the captures and the kind of
  depth that make the plateaus are named.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fuse_holes_truth import run_fuse_stage

import workflow.core.fuse as core_fuse
from workflow.io.rectified import read_geometry
from workflow.io.truth import read_truth_depth
from workflow.pipeline.config import load_project


def run_fuse(project, overrides: dict, out: Path) -> dict:
    """The fuse stage with the overrides; returns what tsdf_volume got and gave."""
    kept = {}
    original = core_fuse.tsdf_volume

    def spy(views, lo, hi, **kw):
        sdf, origin = original(views, lo, hi, **kw)
        kept.update(views=views, lo=lo, hi=hi, kw=kw, sdf=sdf, origin=origin)
        return sdf, origin

    core_fuse.tsdf_volume = spy
    try:
        params = dataclasses.replace(project.stage_params["fuse"], **overrides)
        out.mkdir(parents=True, exist_ok=True)
        run_fuse_stage(project, params, out)
    finally:
        core_fuse.tsdf_volume = original
    kept["params"] = params
    return kept


ROLES = ("unseen", "carve", "band_far", "near", "shell", "hidden", "hole_hidden",
         "hole_near", "hole_free", "hole_far")
BRANCHES = ("shell_rule", "near_lone", "mean", "seen_zero_weight", "hole_mean", "hole_free",
            "hidden", "empty")


def classify(kept, truth_depths, pts_common, trunc, min_carve):
    """Per point and view: the role of the view in the vote (ROLES), its vote (near, hole_near),
    whether its pixel holds band depth, its depth error against the exact depth; and per
    point the kernel's branch (BRANCHES) and value, as workflow.core.fuse's kernel takes them
    (weights left out: the branch does not depend on them but for weight-0 pixels; the
    branches of band_carving false)."""
    views = kept["views"]
    depth = np.stack([np.where(np.isfinite(v.depth_mm) & (v.depth_mm > 0), v.depth_mm, np.nan)
                      for v in views]).astype(np.float32)
    filled, near = core_fuse._fill_holes(depth)
    hole_px = kept["kw"].get("hole_vote_px", 0.0)
    n_p, n_v = len(pts_common), len(views)
    role = np.zeros((n_p, n_v), np.int8)
    vote = np.full((n_p, n_v), np.nan)
    isband = np.zeros((n_p, n_v), bool)
    err = np.full((n_p, n_v), np.nan)
    for k, v in enumerate(views):
        T = np.linalg.inv(v.common_from_rect)
        p = pts_common @ T[:3, :3].T + T[:3, 3]
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(v.f_px * p[:, 0] / z + v.cx_px)
            r = np.rint(v.f_px * p[:, 1] / z + v.cy_px)
        h, w = depth.shape[1:]
        ok = (z > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
        uu = np.clip(np.nan_to_num(u), 0, w - 1).astype(int)
        rr = np.clip(np.nan_to_num(r), 0, h - 1).astype(int)
        d = depth[k, rr, uu] - z
        f = filled[k, rr, uu] - z
        band = v.band[rr, uu] if v.band is not None else np.zeros(n_p, bool)
        known = np.isfinite(d)
        ro = np.full(n_p, 9, np.int8)
        ro[~known & (f < -trunc)] = 6
        small = ~known & (f >= -trunc) & (near[k, rr, uu] <= hole_px)
        ro[small & (f <= trunc)] = 7
        ro[small & (f > trunc)] = 8
        ro[known & (d > trunc)] = np.where(band[known & (d > trunc)], 2, 1)
        ro[known & (np.abs(d) <= trunc)] = 3
        ro[known & (d < -trunc)] = 5
        ro[known & (d < -trunc) & (d >= -3 * trunc)] = 4
        ro[~ok] = 0
        role[:, k] = ro
        vote[:, k] = np.where(ro == 3, d / trunc, np.where(ro == 7, f / trunc, np.nan))
        isband[:, k] = band & known & ok
        err[:, k] = np.where(known & ok, depth[k, rr, uu] - truth_depths[k][rr, uu], np.nan)
    carve = (role == 1).sum(1)
    nn = carve + (role == 3).sum(1)
    shell = (role == 4).sum(1)
    hidden = np.isin(role, (4, 5, 6)).sum(1)
    hole_n = (role == 7).sum(1)
    hole_free = (role == 8).sum(1)
    branch = np.full(n_p, 7, np.int8)
    branch[hidden > 0] = 6
    branch[hole_free >= min_carve] = 5
    branch[hole_n > 0] = 4
    branch[nn > 0] = 2
    branch[(nn > carve) & (carve < min_carve)] = 1
    branch[(nn < min_carve) & (shell >= min_carve)] = 0
    return role, vote, isband, err, branch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", nargs="?", default="projects/turntable/project.yaml")
    ap.add_argument("--overrides", default="{}")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fuse_face_votes"))
    ap.add_argument("--reuse", action="store_true", help="the volume of the last run in --out")
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = project.work_dir
    cache = args.out / "volume.pkl"
    if args.reuse and cache.is_file():
        kept = pickle.loads(cache.read_bytes())
    else:
        kept = run_fuse(project, json.loads(args.overrides), args.out)
        cache.write_bytes(pickle.dumps(kept))
    info = json.loads((args.out / "fuse.json").read_text())
    names = info["fused"]
    truth = json.loads((work / "synth" / info["reference"] / "truth" / "objects.json")
                       .read_text())
    box = next(o for o in truth["objects"] if o["type"] == "box")
    axes, centre, half = (np.array(box["axes_R"]), np.array(box["center_mm"]),
                          np.array(box["edges_mm"]) / 2)
    up = np.asarray(truth["floor_plane"]["normal"], float)
    truth_depths = []
    for n in names:
        geom = read_geometry(work / "rectify" / n / "stereo.yaml")
        truth_depths.append(read_truth_depth(work / "synth" / n / "truth", geom))
    sdf, origin = kept["sdf"], kept["origin"]
    G = np.asarray(kept["kw"]["common_from_grid"])
    vox = kept["params"].voxel_mm
    trunc = kept["params"].trunc_mm
    # every voxel centre of the volume near the box, in the common frame and box coordinates
    kz, ky, kx = np.nonzero(np.ones_like(sdf, bool))
    grid_pts = origin + np.stack([kx, ky, kz], axis=1) * vox
    common = grid_pts @ G[:3, :3].T + G[:3, 3]
    q = (common - centre) @ axes
    near_box = np.all(np.abs(q) < half + 12, axis=1)
    q, common, solid = q[near_box], common[near_box], sdf.ravel()[near_box] < 0
    report = {}
    for a in range(3):
        for sgn in (-1, 1):
            if abs(sgn * axes[:, a] @ up) > 0.9:
                continue                                  # top and bottom
            key = f"{'-+'[sgn > 0]}{a}"
            others = np.delete(np.arange(3), a)
            inner = np.all(np.abs(q[:, others]) < half[others] - 8, axis=1)
            out = sgn * q[:, a] - half[a]                 # outward distance from the face
            col = inner & (out > -8) & (out < 10)
            # the offset map: per (u, v) cell of the face, the outermost solid voxel
            cu = np.floor(q[col][:, others] / vox).astype(int)
            cell = cu[:, 0] * 100000 + cu[:, 1]
            o = np.where(solid[col], out[col], -np.inf)
            uniq, inv = np.unique(cell, return_inverse=True)
            top = np.full(len(uniq), -np.inf)
            np.maximum.at(top, inv, o)
            top = top[np.isfinite(top)]
            plate = inner & solid & (out > 1.5) & (out < 5)
            role, vote, isband, err, branch = classify(
                kept, truth_depths, common[plate], trunc, kept["params"].min_carving_views)
            per_cap = {}
            for k, n in enumerate(names):
                ro = role[:, k]
                row = {ROLES[c]: round(float((ro == c).mean()), 3) for c in range(1, 10)
                       if (ro == c).any()}
                nearm = ro == 3
                if nearm.any():
                    row["near_band_share"] = round(float(isband[nearm, k].mean()), 3)
                    row["near_vote_mean"] = round(float(np.nanmean(vote[nearm, k])), 3)
                    row["near_err_median_mm"] = round(float(np.nanmedian(err[nearm, k])), 2)
                sh = ro == 4
                if sh.any():
                    row["shell_band_share"] = round(float(isband[sh, k].mean()), 3)
                    row["shell_err_median_mm"] = round(float(np.nanmedian(err[sh, k])), 2)
                if row:
                    per_cap[n] = row
            report[key] = {
                "cells": len(top),
                "offset_pct_5_50_95": [round(float(x), 2) for x in np.percentile(top, [5, 50, 95])],
                "share_out_1.5mm": round(float((top > 1.5).mean()), 3),
                "share_in_1.5mm": round(float((top < -1.5).mean()), 3),
                "plateau_voxels": int(plate.sum()),
                "branches": {BRANCHES[c]: round(float((branch == c).mean()), 3)
                             for c in range(8) if (branch == c).any()},
                "captures": per_cap,
            }
    print(json.dumps({"truth": info.get("truth"), "faces": report}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
