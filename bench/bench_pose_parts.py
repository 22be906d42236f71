"""Each capture's pose error split into parts a turntable rig can name.

    .venv/bin/python bench/bench_pose_parts.py [--project projects/turntable/project.yaml]
        [--truth /tmp/true_poses.json] [--depth truth] POSES.json [POSES2.json ...]

``POSES`` are fuse.json-like files (``common_from_rect_refined``: fuse.json itself,
``bench_icp_poses.py --write``, or registration.json, whose ``common_from_rect`` is read);
``--truth`` the true poses of ``bench_edge_bias.py --write-poses``. Per capture, the error
motion ``E = G est true^-1`` (a true point -> where the estimated pose puts it; ``G`` anchors
the reference capture) in the turntable's frame: ``up`` the floor's normal, ``rad`` the
horizontal direction from the ring's centre to the camera, ``tan`` = up x rad. Printed: the
rotation vector (deg) about up / rad / tan, the move of the objects' centre (mm) along rad /
tan / up and along the camera's line of sight (+ away from it), the camera centre's radius
change (mm, scale of the ring), the mean move of the box's 8 corners, and the mean outward
offset of each box face the capture sees (box axes 0, 1, 2; mm); then per face the mean over
the captures and the edge sums (the offsets of the two faces of an axis: about the change of
that edge of the fused box). ``--anchor all`` fits ``G`` to all captures (the shape's error).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np


def load_poses(path: Path) -> dict:
    d = json.loads(path.read_text())
    if "common_from_rect_refined" in d:
        return {k: np.array(v) for k, v in d["common_from_rect_refined"].items()}
    return {k: np.array(v["common_from_rect"]) for k, v in d["captures"].items()
            if v.get("registered")}


def _tf(x, T):
    return x @ T[:3, :3].T + T[:3, 3]


def parts(work: Path, truth_file: Path, est: dict, anchor: str = "reference") -> list[dict]:
    """Rows of the table above; ``anchor`` "all": ``G`` the one rigid motion that fits all
    captures' box corners best instead (the shape's error, without the reference's own)."""
    reg = json.loads((work / "register" / "registration.json").read_text())
    ref = reg["reference"]
    good = {k: np.array(v) for k, v in
            json.loads(truth_file.read_text())["common_from_rect_refined"].items()}
    obj = json.loads((work / "synth" / ref / "truth" / "objects.json").read_text())
    box = next(o for o in obj["objects"] if o["type"] == "box")
    axes, bc, half = np.array(box["axes_R"]), np.array(box["center_mm"]), np.array(
        box["edges_mm"]) / 2
    up = np.array(obj["floor_plane"]["normal"])
    pivot = np.mean([o["center_mm"] for o in obj["objects"]], axis=0)
    cams = {c: T[:3, 3] for c, T in good.items()}
    ring = np.mean(list(cams.values()), axis=0)
    G = good[ref] @ np.linalg.inv(est[ref])
    corners = bc + (np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * half) @ axes.T
    if anchor == "all":
        src = np.concatenate([_tf(corners, est[c] @ np.linalg.inv(good[c])) for c in est])
        dst = np.tile(corners, (len(est), 1))
        ms, md = src.mean(0), dst.mean(0)
        U, _, Vt = np.linalg.svd((dst - md).T @ (src - ms))
        G = np.eye(4)
        G[:3, :3] = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        G[:3, 3] = md - G[:3, :3] @ ms
    rows = []
    for c in sorted(est):
        E = G @ est[c] @ np.linalg.inv(good[c])
        h = cams[c] - ring
        rad = h - (h @ up) * up
        rad /= np.linalg.norm(rad)
        tan = np.cross(up, rad)
        B = np.stack([up, rad, tan])
        rv = np.degrees(cv2.Rodrigues(E[:3, :3])[0].ravel())
        move = E[:3, :3] @ pivot + E[:3, 3] - pivot
        sight = (pivot - cams[c]) / np.linalg.norm(pivot - cams[c])
        cam_e = (G @ est[c])[:3, 3] - ring
        r_e = np.linalg.norm(cam_e - (cam_e @ up) * up) - np.linalg.norm(h - (h @ up) * up)
        cx = corners @ E[:3, :3].T + E[:3, 3]
        faces = {}
        for a in range(3):
            for s in (-1, 1):
                n = s * axes[:, a]
                fc = bc + n * half[a]
                if a == 2 and s < 0 or (cams[c] - fc) @ n / np.linalg.norm(cams[c] - fc) < 0.15:
                    continue
                faces[f"{'-+'[s > 0]}{a}"] = round(float((E[:3, :3] @ fc + E[:3, 3] - fc) @ n), 3)
        rows.append({"capture": c,
                     "rot_deg_up_rad_tan": np.round(B @ rv, 4).tolist(),
                     "move_mm_rad_tan_up": np.round([move @ rad, move @ tan, move @ up], 3).tolist(),
                     "along_sight_mm": round(float(move @ sight), 3),
                     "radius_mm": round(float(r_e), 3),
                     "corners_mm": round(float(np.linalg.norm(cx - corners, axis=1).mean()), 3),
                     "faces_mm": faces})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("poses", type=Path, nargs="+")
    ap.add_argument("--project", default="projects/turntable/project.yaml")
    ap.add_argument("--truth", type=Path, default=Path("/tmp/true_poses.json"))
    ap.add_argument("--anchor", choices=("reference", "all"), default="reference",
                    help="anchor the estimated frame at the reference capture, or fit it to "
                    "all captures at once")
    args = ap.parse_args()
    from workflow.pipeline.config import load_project

    work = load_project(Path(args.project)).work_dir
    for p in args.poses:
        rows = parts(work, args.truth, load_poses(p), args.anchor)
        print(f"== {p} (anchor: {args.anchor})")
        for r in rows:
            print(json.dumps(r))
        face = {}
        for r in rows:
            for k, v in r["faces_mm"].items():
                face.setdefault(k, []).append(v)
        print("mean face offsets: " + "  ".join(f"{k} {np.mean(v):+.3f}" for k, v in
                                                sorted(face.items()))
              + f"; edge sums 0: {sum(np.mean(face[k]) for k in ('+0', '-0') if k in face):+.3f}, "
              f"1: {sum(np.mean(face[k]) for k in ('+1', '-1') if k in face):+.3f}"
              + f"; corners mean {np.mean([r['corners_mm'] for r in rows]):.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
