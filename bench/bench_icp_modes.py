"""The weak directions of the ICP problem on a finished synthetic multi-capture run, and where
its minimum lies.

    .venv/bin/python bench/bench_icp_modes.py [--project projects/turntable/project.yaml]
        [--truth /tmp/true_poses.json] [--depth points|truth] [--steps 6] [POSES.json ...]

On the clouds the fuse stage gives ICP (``bench_icp_poses.region_clouds``, thinned and with
normals as ``refine_poses`` makes them), every point of each capture is paired with its nearest
point among all the other captures (within ``icp_max_distance_mm``), residual along that
partner's normal, as one sequential ICP pass sees them. Printed:

1. at the true poses (``bench_edge_bias.py --write-poses``), the normal matrix of all poses but
   the reference's (6 per capture: rotation about the objects' centre in rad, move there in mm)
   and its weakest eigenvectors: per capture the rotation about the floor's normal (deg per
   unit) and the horizontal move (mm per unit, radial and tangential to the ring);
2. per pose file (fuse.json, registration.json or ``bench_icp_poses.py --write`` files), its
   error against the true poses on those eigenvectors (the share of each weak mode);
3. ``--steps`` Gauss-Newton steps from the registration on the stationarity of the sequential
   passes (each capture's rows only from its own points, the partners' captures moving too):
   where the passes would end if they ran to convergence, as edge sums and corner error
   (``bench_pose_parts.py``'s measures, all captures fitted by one rigid motion).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_icp_poses import region_clouds
from bench_pose_parts import load_poses, parts

import workflow.core.fuse as core_fuse
from workflow.core.fuse_icp import capture_pairs
from workflow.pipeline.config import load_project


def system(pts, nrm, poses, centre, max_mm, fixed=0):
    """Normal matrix A and gradient g of the sequential passes' stationarity at ``poses``."""
    n = len(pts)
    free = [k for k in range(n) if k != fixed]
    col = {k: 6 * i for i, k in enumerate(free)}
    world = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, poses)]
    wn = [m @ T[:3, :3].T for m, T in zip(nrm, poses)]
    A, g = np.zeros((6 * len(free),) * 2), np.zeros(6 * len(free))
    for k in free:
        for j, sel, qi in capture_pairs(world, k, max_mm)[1]:
            x, q, m = world[k][sel], world[j][qi], wn[j][qi]
            r = np.sum(m * (x - q), axis=1)
            Jk = np.c_[np.cross(x - centre, m), m]
            a = col[k]
            g[a:a + 6] += Jk.T @ r
            A[a:a + 6, a:a + 6] += Jk.T @ Jk
            if j != fixed:
                A[a:a + 6, col[j]:col[j] + 6] -= Jk.T @ np.c_[np.cross(q - centre, m), m]
    return A, g, col


def small(est, true, centre, col):
    """Each capture's error motion (estimated common frame anchored at the reference) as the
    6-vector of :func:`system`."""
    G = true[0] @ np.linalg.inv(est[0])
    e = np.zeros(6 * len(col))
    for k, a in col.items():
        D = G @ est[k] @ np.linalg.inv(true[k])
        e[a:a + 3] = cv2.Rodrigues(D[:3, :3])[0].ravel()
        e[a + 3:a + 6] = D[:3, :3] @ centre + D[:3, 3] - centre
    return e


def moved(poses, delta, centre, col):
    out = [np.array(T) for T in poses]
    for k, a in col.items():
        D = np.eye(4)
        D[:3, :3] = cv2.Rodrigues(delta[a:a + 3])[0]
        D[:3, 3] = centre + delta[a + 3:a + 6] - D[:3, :3] @ centre
        out[k] = D @ out[k]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("poses", type=Path, nargs="*")
    ap.add_argument("--project", default="projects/turntable/project.yaml")
    ap.add_argument("--truth", type=Path, default=Path("/tmp/true_poses.json"))
    ap.add_argument("--depth", choices=("points", "truth"), default="points")
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--modes", type=int, default=3)
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = project.work_dir
    reg = json.loads((work / "register" / "registration.json").read_text())
    names = [c.name for c in project.captures]
    names.remove(reg["reference"])
    names.insert(0, reg["reference"])
    clouds, poses, options = region_clouds(project, dataclasses.replace(
        project.stage_params["fuse"], depth_source=args.depth))
    local = [core_fuse._pcd(c, options.icp_voxel_mm) for c in clouds]
    pts = [np.asarray(p.points) for p in local]
    nrm = [np.asarray(p.normals) for p in local]
    good = json.loads(args.truth.read_text())["common_from_rect_refined"]
    true = [np.array(good[n]) for n in names]
    obj = json.loads((work / "synth" / names[0] / "truth" / "objects.json").read_text())
    centre = np.mean([o["center_mm"] for o in obj["objects"]], axis=0)
    up = np.array(obj["floor_plane"]["normal"])
    ring = np.mean([T[:3, 3] for T in true], axis=0)
    A, g, col = system(pts, nrm, true, centre, options.icp_max_distance_mm)
    w, V = np.linalg.eigh((A + A.T) / 2)
    print(f"normal matrix at the true poses: eigenvalues {np.round(w[:args.modes + 1], 0)} ... "
          f"{w[-1]:.3g}")
    for i in range(args.modes):
        row = []
        for k, a in col.items():
            h = true[k][:3, 3] - ring
            rad = h - (h @ up) * up
            rad /= np.linalg.norm(rad)
            v = V[a:a + 6, i]
            row.append(f"{names[k]} yaw {np.degrees(v[:3] @ up):+.3f} rad {v[3:] @ rad:+.2f} "
                       f"tan {v[3:] @ np.cross(up, rad):+.2f}")
        print(f"mode {i}: " + "; ".join(row))
    for p in args.poses:
        est = load_poses(p)
        c = V.T @ small([est[n] for n in names], true, centre, col)
        print(f"{p}: error on modes 0..{args.modes - 1} "
              f"{np.round(c[:args.modes], 3).tolist()}, the rest {np.linalg.norm(c[args.modes:]):.3f}")
    cur = [np.array(T) for T in poses]
    for step in range(args.steps):
        c0 = np.concatenate([p @ T[:3, :3].T + T[:3, 3] for p, T in zip(pts, cur)]).mean(axis=0)
        A, g, col = system(pts, nrm, cur, c0, options.icp_max_distance_mm)
        cur = moved(cur, np.linalg.solve(A, -g), c0, col)
        rows = parts(work, args.truth, dict(zip(names, cur)), anchor="all")
        face = {}
        for r in rows:
            for k, v in r["faces_mm"].items():
                face.setdefault(k, []).append(v)
        f = {k: np.mean(v) for k, v in face.items()}
        print(f"converging step {step + 1}: edge sums (mm) 0: {f['+0'] + f['-0']:+.3f}, "
              f"1: {f['+1'] + f['-1']:+.3f}; corners {np.mean([r['corners_mm'] for r in rows]):.3f}"
              f" mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
