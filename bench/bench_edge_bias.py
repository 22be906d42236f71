"""Where a fused synthetic model's size error comes from: calibration, registration, depth.

    .venv/bin/python bench/bench_edge_bias.py [projects/turntable/project.yaml]
        [--write-poses /tmp/true_poses.json]

On a finished run of a synthetic multi-capture project (``work/calibrate``, ``rectify``,
``synth``, ``triangulate``, ``register``, ``fuse``) it prints:

1. **calibration**: true points around the objects (+-200 mm) reconstructed through the
   calibrated rig by a perfect matcher (true rig renders, calibrated rig rectifies and
   triangulates); the similarity's scale, and the residual of the rigid fit ``C``
   (calibrated rectified frame -> true left camera);
2. **registration**: every capture's view of the box faces placed by its ICP pose (fuse.json)
   and by its correct pose (the true pose composed with ``C``); per face the mean signed
   offset along the outward normal over the captures that see it (cos > 0.15), and one
   similarity over all of them (the registration's scale at the object);
3. **depth**: per capture and box face the median signed distance (outward +) of the fused
   points (source 1), mapped by ``C`` into the true camera frame, from the true plane (inner
   part, within 4 mm); the sphere radially; no registration involved.

``--poses FILE`` scores that file's ``common_from_rect_refined`` in item 2 instead of
fuse.json's. ``--write-poses`` writes a fuse.json-like file with the true poses (rectified frame -> true
frame of the reference) for ``bench/bench_fuse_variants.py --poses``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from workflow.core.register import similarity_fit
from workflow.core.triangulate import to_rectified
from workflow.io.filestorage import read_storage
from workflow.io.points_io import read_points
from workflow.io.rectified import read_geometry
from workflow.pipeline.config import load_project


def _mats(path: Path, keys) -> dict:
    with read_storage(path, what="calibration", fix_missing="rerun", fix_key="rerun") as (_, node):
        return {k: node(k).mat() for k in keys}


def calibration_map(work: Path, cap: str) -> np.ndarray:
    """Print the calibration's scale and non-rigid residual at the objects; return C (4x4)."""
    cal = _mats(work / "calibrate" / "calibration.yaml", ["K1", "D1", "K2", "D2", "R1", "R2",
                                                          "P1", "P2"])
    tru = _mats(work / "synth" / cap / "truth" / "rig_true.yaml", ["K1", "D1", "K2", "D2", "R",
                                                                   "T"])
    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    obj = json.loads((work / "synth" / cap / "truth" / "objects.json").read_text())
    c0 = np.mean([o["center_mm"] for o in obj["objects"]], axis=0)
    P = c0 + np.random.default_rng(0).uniform(-200, 200, (20000, 3))
    pl = cv2.projectPoints(P, np.zeros(3), np.zeros(3), tru["K1"], tru["D1"])[0]
    ql = cv2.undistortPoints(pl, cal["K1"], cal["D1"], R=cal["R1"], P=cal["P1"]).reshape(-1, 2)
    pr = cv2.projectPoints(P @ tru["R"].T + tru["T"].ravel(), np.zeros(3), np.zeros(3),
                           tru["K2"], tru["D2"])[0]
    qr = cv2.undistortPoints(pr, cal["K2"], cal["D2"], R=cal["R2"], P=cal["P2"]).reshape(-1, 2)
    X = g.backproject(ql[:, 0], ql[:, 1], g.f_px * g.baseline_mm / (ql[:, 0] - qr[:, 0]))
    s, _, _ = similarity_fit(P, X)
    mx, mp = X.mean(0), P.mean(0)
    U, _, Vt = np.linalg.svd((P - mp).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    C = np.eye(4)
    C[:3, :3] = U @ D @ Vt
    C[:3, 3] = mp - C[:3, :3] @ mx
    res = P - (X @ C[:3, :3].T + C[:3, 3])
    print(f"calibration: scale at the objects {100 * (s - 1):+.4f} %, rigid residual "
          f"{np.sqrt((res ** 2).sum(1).mean()):.3f} mm RMS, rows off by "
          f"{np.median(np.abs(ql[:, 1] - qr[:, 1])):.3f} px (median)")
    return C


def _box(truth: dict):
    box = next(o for o in truth["objects"] if o["type"] == "box")
    return np.array(box["axes_R"]), np.array(box["center_mm"]), np.array(box["edges_mm"]) / 2


def registration(work: Path, C: np.ndarray, names, poses: Path | None = None) -> dict:
    reg = json.loads((work / "register" / "registration.json").read_text())
    fz = json.loads((poses or work / "fuse" / "fuse.json").read_text())
    ref = reg["reference"]
    truth = {c: json.loads((work / "synth" / c / "truth" / "objects.json").read_text())
             for c in names}
    ref_inv = np.linalg.inv(np.array(truth[ref]["world_from_left"]))
    good = {c: ref_inv @ np.array(truth[c]["world_from_left"]) @ C for c in names}
    est = {c: np.array(fz["common_from_rect_refined"][c]) for c in names}
    G = good[ref] @ np.linalg.inv(est[ref])        # estimated common frame -> true reference
    axes, centre, half = _box(truth[ref])
    rng = np.random.default_rng(0)
    faces, src, dst = {}, [], []
    for c in names:
        for a in range(3):
            for s in (-1, 1):
                if a == 2 and s < 0:
                    continue
                q = np.zeros((300, 3))
                q[:, a] = s * half[a]
                q[:, np.delete(np.arange(3), a)] = rng.uniform(-1, 1, (300, 2)) * (
                    np.delete(half, a) - 8)
                X = centre + q @ axes.T
                n = s * axes[:, a]
                view = good[c][:3, 3] - X
                if np.median(view @ n / np.linalg.norm(view, axis=1)) < 0.15:
                    continue
                xr = np.c_[X, np.ones(len(X))] @ np.linalg.inv(good[c]).T
                Xe = (xr @ (G @ est[c]).T)[:, :3]
                faces.setdefault(f"{'-+'[s > 0]}{a}", []).append(float(np.mean((Xe - X) @ n)))
                src.append(Xe)
                dst.append(X)
    s, _, _ = similarity_fit(np.concatenate(src), np.concatenate(dst))
    print("registration (ICP poses): mean outward offset per face "
          + "  ".join(f"{k} {np.mean(v):+.3f}" for k, v in sorted(faces.items()))
          + f" mm; scale at the object {100 * (1 / s - 1):+.4f} % (estimated vs true)")
    return good


def depth(work: Path, C: np.ndarray, names, band: float = 4.0) -> None:
    pooled = {}
    for c in names:
        g = read_geometry(work / "rectify" / c / "stereo.yaml")
        truth = json.loads((work / "synth" / c / "truth" / "objects.json").read_text())
        axes, centre, half = _box(truth)
        cloud = read_points(work / "triangulate" / c / "points.ply")
        pts = to_rectified(cloud.points_mm, g, cloud.frame)[cloud.source == 1]
        P = pts @ C[:3, :3].T + C[:3, 3]
        q = (P - centre) @ axes
        row = []
        for a in range(3):
            for s in (-1, 1):
                inner = np.all(np.abs(np.delete(q, a, 1)) < np.delete(half, a) - 8, axis=1)
                off = (q[:, a] - s * half[a]) * s
                on = inner & (np.abs(off) < band)
                if on.sum() < 300:
                    continue
                k = f"{'-+'[s > 0]}{a}"
                pooled.setdefault(k, []).append(off[on])
                row.append(f"{k} {np.median(off[on]):+.3f}")
        sph = next(o for o in truth["objects"] if o["type"] == "sphere")
        r = np.linalg.norm(P - np.array(sph["center_mm"]), axis=1) - sph["diameter_mm"] / 2
        pooled.setdefault("sphere", []).append(r[np.abs(r) < band])
        row.append(f"sphere {np.median(r[np.abs(r) < band]):+.3f}")
        print(f"depth {c}: " + "  ".join(row))
    print("depth, all captures: " + "  ".join(f"{k} {np.median(np.concatenate(v)):+.3f}"
                                              for k, v in sorted(pooled.items())) + " mm")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", nargs="?", default="projects/turntable/project.yaml")
    ap.add_argument("--write-poses", type=Path)
    ap.add_argument("--poses", type=Path, help="score these poses (a fuse.json-like file, e.g. "
                    "bench_icp_poses.py --write) instead of work/fuse/fuse.json's")
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = project.work_dir
    names = [c.name for c in project.captures]
    C = calibration_map(work, names[0])
    good = registration(work, C, names, args.poses)
    depth(work, C, names)
    if args.write_poses:
        fz = json.loads((work / "fuse" / "fuse.json").read_text())
        fz["common_from_rect_refined"] = {c: T.tolist() for c, T in good.items()}
        args.write_poses.write_text(json.dumps(fz))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
