"""Where a per-capture depth bias on the turntable's box faces comes from (issue 16).

    .venv/bin/python bench/bench_depth_bias.py WORK [--caps cap_00 cap_03] [--stage match]

``WORK`` = a finished ``projects/turntable/work``. For every rectified left pixel whose exact
point lies on a box face (the face classes of ``bench_capture_faces.py``) this separates four
sources of a signed offset along the face's outward normal (mm) and of a disparity offset (px):

1. ``truth-vs-plane``: the exact-disparity truth (``workflow.io.truth``: rendered raw depth,
   bilinear in 1/Z, through the calibrated rectified ray) against the analytic intersection of
   the same ray with the true face plane (objects.json) -- the truth map's own error.
2. ``ideal``: what a perfect matcher would find at the pixel. The calibrated rectification maps
   rectified (u, v) to a raw left pixel (calibrated K1, D1, R1, P1); the TRUE left camera
   (rig_true.yaml) sees the face along that pixel's true ray; that point is projected into the
   true right camera and mapped into the rectified right view with the calibrated K2, D2, R2,
   P2: ``d_ideal = u - x_right``, ``dy = v - y_right``. Triangulated through stereo.yaml it gives
   the depth error the calibration alone makes (``calib`` mm); ``d_ideal - truth`` (px) is how
   far the truth map is from what the images show.
3. ``matcher``: the stage's disparity minus ``d_ideal`` (px; pixels within 2 px): the matcher's
   own bias per face orientation.
4. ``stage``: the stage's disparity triangulated, against the plane (the number
   ``bench_capture_faces.py`` prints as the face mean).

Prints per capture and face the means; mm along the outward normal (+ = out of the box).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_capture_faces import FACES, pixel_classes

from workflow.core.rectify import rectification
from workflow.io.images import read_pfm
from workflow.io.rectified import read_geometry

REGIONS = FACES + ("floor",)
#: floor pixels within this distance of the box centre (the ring the fuse check reads, wider)
FLOOR_MM = 200.0


def read_rig(path: Path) -> dict:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    out = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T")}
    fs.release()
    return out


def plane_of(face_k, objects, pts, face):
    """(n, o) of box face ``face_k``: outward unit normal and offset in the raw left frame."""
    box = next(o for o in objects if o["type"] == "box")
    R = np.asarray(box["axes_R"], np.float64)
    c = np.asarray(box["center_mm"], np.float64)
    half = np.asarray(box["edges_mm"], np.float64) / 2
    axis, sign = ((0, -1), (0, 1), (1, -1), (1, 1), (2, 0))[face_k]
    if sign == 0:
        sign = float(np.sign(np.nanmedian(((pts[face == face_k] - c) @ R)[:, 2])))
    n = sign * R[:, axis]
    return n, float(n @ c + half[axis])


def run_capture(work: Path, cap: str, stage: str, alpha: float, swap: tuple = ()):
    """Per-face means for one capture; ``swap``: calibration entries (K1, D1, ...) replaced by
    the true rig's, which also re-rectifies (the stage's disparity then no longer belongs to
    that geometry: only the truth and ideal columns mean something)."""
    from workflow.core.truth import rectified_truth_disparity

    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    truth_dir = work / "synth" / cap / "truth"
    true = read_rig(truth_dir / "rig_true.yaml")
    cal = read_rig(work / "calibrate" / "calibration.yaml")
    for key in swap:
        cal[key] = true[key]
    rect = rectification(cal["K1"], cal["D1"], cal["K2"], cal["D2"], cal["R"], cal["T"],
                         g.image_size, alpha=alpha)
    if not swap:
        rg = rect.geometry()
        assert abs(rg.f_px - g.f_px) < 1e-6 and abs(rg.cx_px - g.cx_px) < 1e-6, "rectification"
    else:
        g = rect.geometry()
    truth = rectified_truth_disparity(read_pfm(truth_dir / "depth_left.pfm"), true["K1"],
                                      true["D1"], g).astype(np.float64)
    objects = json.loads((truth_dir / "objects.json").read_text())["objects"]
    face, _sphere, pts = pixel_classes(g, truth, objects)
    # the floor around the box (within FLOOR_MM of its centre): region 5, outward normal up
    fp = json.loads((truth_dir / "objects.json").read_text())["floor_plane"]
    n_up, o_up = np.asarray(fp["normal"], np.float64), float(fp["offset_mm"])
    box = next(o for o in objects if o["type"] == "box")
    near = np.linalg.norm(pts - np.asarray(box["center_mm"]), axis=-1) < FLOOR_MM
    face[(face < 0) & near & (np.abs(pts @ n_up - o_up) < 0.5)] = 5
    disp = read_pfm(work / stage / cap / "disparity.pfm").astype(np.float64)
    v, u = np.nonzero(face >= 0)
    R1 = np.asarray(g.R1, np.float64)
    # 1. the calibrated ray of (u, v), raw left frame
    ray_cal = g.backproject(u.astype(float), v.astype(float), 1.0) @ R1
    # 2. the raw pixel the calibrated rectification samples for (u, v), and the true ray there
    raw = cv2.projectPoints(ray_cal, np.zeros(3), np.zeros(3), cal["K1"], cal["D1"])[0]
    xy = cv2.undistortPoints(raw, true["K1"], true["D1"]).reshape(-1, 2)
    ray_true = np.column_stack([xy, np.ones(len(xy))])
    rows = {}
    est_all, true_all = [], []
    stage_d = disp[v, u]
    tr = truth[v, u]
    for k in np.unique(face[v, u]):
        m = face[v, u] == k
        n, o = (n_up, o_up) if k == 5 else plane_of(int(k), objects, pts, face)
        # truth map vs analytic plane along the calibrated ray (depth Z_rect -> disparity)
        Xc = ray_cal[m] * (o / (ray_cal[m] @ n))[:, None]
        z_rect_plane = (Xc @ R1.T)[:, 2]
        d_plane = g.f_px * g.baseline_mm / z_rect_plane - g.doffs_px
        # the point the true left camera sees at (u, v), in the true right camera, rectified
        Xt = ray_true[m] * (o / (ray_true[m] @ n))[:, None]
        rvec = cv2.Rodrigues(true["R"])[0]
        pr = cv2.projectPoints(Xt, rvec, true["T"].ravel(), true["K2"], true["D2"])[0]
        xr = cv2.undistortPoints(pr, cal["K2"], cal["D2"], R=rect.R2, P=rect.P2).reshape(-1, 2)
        d_ideal = u[m] - xr[:, 0]
        dy = v[m] - xr[:, 1]

        est_all.append(g.backproject(u[m].astype(float), v[m].astype(float),
                                     g.depth_mm(d_ideal)) @ R1)
        true_all.append(Xt)

        def along_normal(d, m=m, n=n, o=o):
            X = g.backproject(u[m].astype(float), v[m].astype(float), g.depth_mm(d)) @ R1
            return X @ n - o

        ok = np.isfinite(stage_d[m]) & (np.abs(stage_d[m] - tr[m]) <= 2)
        rows[REGIONS[k]] = {
            "n": int(m.sum()),
            "truth_minus_plane_px": float(np.nanmean(tr[m] - d_plane)),
            "truth_mm": float(np.nanmean(along_normal(tr[m]))),
            "ideal_minus_truth_px": float(np.nanmean(d_ideal - tr[m])),
            "dy_px": float(np.mean(dy)),
            "calib_mm": float(np.mean(along_normal(d_ideal))),
            "matcher_px": float(np.mean((stage_d[m] - d_ideal)[ok])),
            "stage_minus_truth_px": float(np.mean((stage_d[m] - tr[m])[ok])),
            "stage_mm": float(np.mean(along_normal(stage_d[m])[ok])),
            "mm_per_px": float(np.mean((along_normal(tr[m] + 0.01) - along_normal(tr[m])) / 0.01)),
        }
    rows["similarity"] = similarity(np.concatenate(est_all), np.concatenate(true_all))
    return rows


def similarity(est, true):
    """The similarity ``true ~ s R est + t`` (Umeyama, least squares) that best maps the ideal
    calibrated reconstruction onto the true points: its rotation (deg), translation (mm), scale
    (ppm) and the RMS residual (mm), and the shift it makes at the points' centroid (mm)."""
    me, mt = est.mean(0), true.mean(0)
    a, b = est - me, true - mt
    U, S, Vt = np.linalg.svd(b.T @ a / len(a))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(a * a, 1)))
    t = mt - s * R @ me
    res = true - (s * est @ R.T + t)
    ang = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    return {"R": R.tolist(), "s": s, "t": t.tolist(), "rot_deg": ang, "t_mm": [float(x) for x in t], "scale_ppm": (s - 1) * 1e6,
            "rms_res_mm": float(np.sqrt(np.mean(np.sum(res ** 2, 1)))),
            "shift_at_centroid_mm": [float(x) for x in (me - true.mean(0))]}


def fused_prediction(work: Path, table: dict) -> None:
    """Where the fused box's top and the floor ring would lie if each capture carried only its
    calibration's error (its similarity of :func:`similarity`) and the fuse stage's own
    registration (``fuse.json``'s ``common_from_rect_refined``): true points of the top's inner
    part and of the floor ring 2-30 mm around the box, through every capture, into the common
    frame (capture ``reference``'s calibrated raw left frame), against their true place there;
    mean offset along the floor's normal (mm, + = up), per capture and averaged."""
    fuse = json.loads((work / "fuse" / "fuse.json").read_text())
    ref = fuse["reference"]
    A = {k: np.asarray(v, np.float64) for k, v in fuse["common_from_rect_refined"].items()}

    def truth_of(cap):
        return json.loads((work / "synth" / cap / "truth" / "objects.json").read_text())

    t0 = truth_of(ref)
    W0 = np.asarray(t0["world_from_left"], np.float64)
    box = next(o for o in t0["objects"] if o["type"] == "box")
    axes = W0[:3, :3] @ np.asarray(box["axes_R"], np.float64)       # world box axes
    c = W0[:3, :3] @ np.asarray(box["center_mm"], np.float64) + W0[:3, 3]
    half = np.asarray(box["edges_mm"], np.float64) / 2
    up = W0[:3, :3] @ np.asarray(t0["floor_plane"]["normal"], np.float64)
    k2 = int(np.argmax(np.abs(axes.T @ up)))
    a, b = [j for j in range(3) if j != k2]
    g = np.linspace(-1, 1, 21)
    ga, gb = [x.ravel() for x in np.meshgrid(g, g)]
    top = c + up * half[k2] + np.outer(ga * (half[a] - 8), axes[:, a]) \
        + np.outer(gb * (half[b] - 8), axes[:, b])
    ring = c - up * half[k2] + np.outer(ga * (half[a] + 16), axes[:, a]) \
        + np.outer(gb * (half[b] + 16), axes[:, b])
    ring = ring[(np.abs(ga) * (half[a] + 16) > half[a] + 2) | (np.abs(gb) * (half[b] + 16)
                                                               > half[b] + 2)]
    up0 = np.linalg.inv(W0[:3, :3]) @ up
    rows = []
    for cap, res in table.items():
        if cap not in A or "similarity" not in res:
            continue
        Wk = np.asarray(truth_of(cap)["world_from_left"], np.float64)
        sim = res["similarity"]
        R, s, t = np.asarray(sim["R"]), sim["s"], np.asarray(sim["t"])
        R1 = np.asarray(read_geometry(work / "rectify" / cap / "stereo.yaml").R1, np.float64)
        offs = []
        for X in (top, ring):
            xk = (X - Wk[:3, 3]) @ Wk[:3, :3]                       # true, capture's frame
            est = ((xk - t) @ R) / s                                # calibrated reconstruction
            common = (est @ R1.T) @ A[cap][:3, :3].T + A[cap][:3, 3]
            x0 = (X - W0[:3, 3]) @ W0[:3, :3]                       # true, reference frame
            offs.append(float(np.mean((common - x0) @ up0)))
        rows.append(offs)
        print(f"fused-prediction {cap}: top {offs[0]:+.3f} mm, floor ring {offs[1]:+.3f} mm "
              f"(along up)")
    if rows:
        m = np.mean(rows, axis=0)
        print(f"fused-prediction mean of {len(rows)} captures: top {m[0]:+.3f} mm, floor ring "
              f"{m[1]:+.3f} mm; fuse.json face offsets (medians, box axis {k2}): "
              f"{fuse['truth'][0]['face_offsets_mm'][f'axis{k2}']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("--stage", default="match")
    ap.add_argument("--caps", nargs="*")
    ap.add_argument("--alpha", type=float, default=0.0, help="the rectify stage's alpha")
    ap.add_argument("--swap", nargs="*", default=[], help="calibration entries to replace by "
                    "the true rig's (K1 D1 K2 D2 R T; 'all' = every one: a self-check, the "
                    "ideal columns must read 0)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    caps = args.caps or sorted(p.name for p in (args.work / args.stage).iterdir() if p.is_dir())
    table = {}
    keys = ("truth_minus_plane_px", "truth_mm", "ideal_minus_truth_px", "dy_px", "calib_mm",
            "matcher_px", "stage_minus_truth_px", "stage_mm", "mm_per_px")
    print("cap    face   n      " + " ".join(f"{k:>11.11s}" for k in keys))
    for cap in caps:
        swap = ("K1", "D1", "K2", "D2", "R", "T") if args.swap == ["all"] else tuple(args.swap)
        table[cap] = run_capture(args.work, cap, args.stage, args.alpha, swap)
        for f, r in table[cap].items():
            if f == "similarity":
                print(f"{cap} similarity " + json.dumps({k: v for k, v in r.items()
                                                         if k not in ("R", "s", "t")}))
                continue
            print(f"{cap} {f:4s} {r['n']:6d} " + " ".join(f"{r[k]:+11.4f}" for k in keys),
                  flush=True)
    print("ALL (pixel-weighted)")
    for f in REGIONS:
        rs = [t[f] for t in table.values() if f in t]
        if not rs:
            continue
        n = np.array([r["n"] for r in rs], float)
        print(f"ALL {f:4s} {int(n.sum()):7d} " + " ".join(
            f"{np.average([r[k] for r in rs], weights=n):+11.4f}" for k in keys))
    fused_prediction(args.work, table)
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
