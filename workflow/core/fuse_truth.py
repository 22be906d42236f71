"""A fused model against the true objects of a synthetic scene: per-face offsets and flatness,
sphere fit, and the same after one rigid motion of the whole model onto the truth.

The truth (``objects.json`` of the reference capture, read by the caller) is in the reference
camera's *true* frame; the fused model is in the frame its calibration gives, which can sit a
fraction of a millimetre away as a whole (the turntable's calibrated cy, docs/multiview.md).
:func:`align_to_truth` fits the best rigid motion of the model onto the true box faces, sphere
and floor together, so that :func:`truth_check` on the moved vertices measures the model's
shape, not its frame.
"""

from __future__ import annotations

import cv2
import numpy as np

# A vertex is counted on a face when it lies over the face's inner part (this far in from its
# edges: the rounding the volume gives an edge is not flatness) and within BAND_MM of the plane
# (bumps up to that size count). The same selections feed the rigid fit.
INNER_MM = 8.0
BAND_MM = 5.0
#: The floor samples of the rigid fit: the ring 2 to RING_MM outside the objects' footprints,
#: the surface they stand on (the box's unseen bottom face is measured there too). Further out
#: the fused floor is the region's rim, seen by fewer captures at grazing angles (0.8-1.4 mm
#: RMS on the turntable); with all of it, five times the box's samples, the fit lifted the
#: floor ring to +0.15 mm and the top to +0.22 mm above the truth (with the ring: -0.06, +0.03).
RING_MM = 30.0
#: The largest frame offset :func:`align_to_truth` is for (mm): its samples are chosen once,
#: with every band this much wider.
MARGIN_MM = 3.0


def _up(truth: dict) -> np.ndarray:
    return np.asarray(truth.get("floor_plane", {}).get("normal", np.zeros(3)), dtype=np.float64)


def truth_check(vertices: np.ndarray, truth: dict) -> list[dict]:
    """Fused surface against the true objects (``truth``: objects.json's content).

    Box: the median offset of the mesh from each true face plane (inner part of the face; for
    the face it stands on, the supporting surface around it), the edge lengths they give, and
    the RMS distance to the plane of the vertices over the face's inner part within
    ``BAND_MM`` of it (``face_rms_mm``); sphere: a least-squares sphere through the vertices
    within 3 mm of the true surface and the RMS radial distance of the seen part.
    """
    from .fit.sphere import sphere_lsq

    out = []
    up = _up(truth)
    for obj in truth["objects"]:
        if obj["type"] == "box":
            axes, centre = np.array(obj["axes_R"]), np.array(obj["center_mm"])
            half = np.array(obj["edges_mm"]) / 2
            q = (vertices - centre) @ axes                        # box coordinates
            faces, edges, rms = {}, [], {}
            for a in range(3):
                inner = np.all(np.abs(np.delete(q, a, 1)) < np.delete(half, a) - INNER_MM, axis=1)
                off = []
                others = np.abs(np.delete(q, a, 1)) - np.delete(half, a)
                # where the box stands on a surface, that face is not seen: its plane is the
                # surface just around the footprint (2 to 30 mm outside)
                ring = np.any(others > 2, axis=1) & np.all(others < 30, axis=1)
                for sgn in (-1, 1):
                    on = np.abs(q[:, a] - sgn * half[a]) < 3
                    # the face standing on the floor (outward normal opposite to the floor's):
                    # always the ring; carved tunnels leave surface inside its footprint
                    standing = sgn * axes[:, a] @ up < -0.9
                    m = ring & on if standing or (inner & on).sum() <= 50 else inner & on
                    off.append(float(np.median(q[m, a]) - sgn * half[a]) if m.sum() > 50
                               else None)
                    band = inner & (np.abs(q[:, a] - sgn * half[a]) < BAND_MM)
                    if not standing and band.sum() > 50:
                        rms[f"{'-+'[sgn > 0]}{a}"] = float(
                            np.sqrt(np.mean((q[band, a] - sgn * half[a]) ** 2)))
                faces[f"axis{a}"] = off
                if None not in off:
                    edges.append(2 * half[a] + off[1] - off[0])
                else:
                    edges.append(None)
            out.append({"name": obj["name"], "type": "box", "true_edges_mm": obj["edges_mm"],
                        "face_offsets_mm": faces, "edges_mm": edges, "face_rms_mm": rms})
        elif obj["type"] == "sphere":
            c, r = np.array(obj["center_mm"]), obj["diameter_mm"] / 2
            radial = np.linalg.norm(vertices - c, axis=1) - r
            near = vertices[np.abs(radial) < 3]
            # the part the cameras (35 deg above the floor) see: up to 20 deg below the equator
            upper = (np.abs(radial) < BAND_MM) & ((vertices - c) @ up > -r * np.sin(np.radians(20)))
            if len(near) > 50:
                cf, rf = sphere_lsq(near, c, r)
                out.append({"name": obj["name"], "type": "sphere",
                            "true_diameter_mm": 2 * r, "diameter_mm": 2 * float(rf),
                            "centre_error_mm": float(np.linalg.norm(cf - c)),
                            "rms_mm": (float(np.sqrt(np.mean(radial[upper] ** 2)))
                                       if upper.sum() > 50 else None)})
    return out


def _residuals(v: np.ndarray, truth: dict, widen: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """The indices of the selected vertices, their signed distances to their true surface and the surface's
    outward unit normal there: the box faces' inner parts, the seen part of each sphere, the
    floor ring around the objects (``RING_MM``); all within ``BAND_MM``. Also the count per
    group. ``widen`` (mm) widens every band and ring and narrows the faces' inset by as much.
    """
    band, ring, inset = BAND_MM + widen, RING_MM + widen, INNER_MM - widen
    up = _up(truth)
    pts, res, nrm, counts = [], [], [], {"box faces": 0, "sphere": 0, "floor": 0}
    outside = np.ones(len(v), bool)            # not over an object's footprint (floor samples)
    near = np.zeros(len(v), bool)              # within RING_MM of one
    for obj in truth["objects"]:
        if obj["type"] == "box":
            axes, centre = np.array(obj["axes_R"]), np.array(obj["center_mm"])
            half = np.array(obj["edges_mm"]) / 2
            q = (v - centre) @ axes
            # footprint on the floor: the two axes across the floor's normal
            flat = [k for k in range(3) if abs(axes[:, k] @ up) < 0.5]
            gap = np.max(np.abs(q[:, flat]) - half[flat], axis=1)
            outside &= gap > 2 - widen
            near |= gap < ring
            for a in range(3):
                inner = np.all(np.abs(np.delete(q, a, 1)) < np.delete(half, a) - inset, axis=1)
                for sgn in (-1, 1):
                    if sgn * axes[:, a] @ up < -0.9:          # stands on the floor: unseen
                        continue
                    d = sgn * (q[:, a] - sgn * half[a])       # along the outward normal
                    m = np.flatnonzero(inner & (np.abs(d) < band))
                    pts.append(m)
                    res.append(d[m])
                    nrm.append(np.broadcast_to(sgn * axes[:, a], (len(m), 3)))
                    counts["box faces"] += len(m)
        elif obj["type"] == "sphere":
            c, r = np.array(obj["center_mm"]), obj["diameter_mm"] / 2
            rel = v - c
            dist = np.linalg.norm(rel, axis=1)
            gap = np.linalg.norm(rel - np.outer(rel @ up, up), axis=1) - r
            outside &= gap > 2 - widen
            near |= gap < ring
            m = np.flatnonzero((np.abs(dist - r) < band)
                               & (rel @ up > -r * np.sin(np.radians(20)) - widen))
            pts.append(m)
            res.append(dist[m] - r)
            nrm.append(rel[m] / dist[m, None])
            counts["sphere"] += len(m)
    if "floor_plane" in truth and np.any(up):
        d = v @ up - float(truth["floor_plane"]["offset_mm"])
        m = np.flatnonzero(outside & near & (np.abs(d) < band))
        pts.append(m)
        res.append(d[m])
        nrm.append(np.broadcast_to(up, (len(m), 3)))
        counts["floor"] = len(m)
    if not res:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), counts
    return np.concatenate(pts), np.concatenate(res), np.concatenate(nrm), counts


def align_to_truth(vertices: np.ndarray, truth: dict, iterations: int = 30,
                   tol_mm: float = 1e-6) -> tuple[np.ndarray, dict]:
    """The rigid motion (4x4, ``x' = R x + t``) that best moves the whole model onto the true
    objects, and a summary of it.

    Least squares of the point-to-surface distances of the vertices :func:`truth_check`
    measures (box faces' inner parts, the sphere's seen part) and of the floor around the
    objects, all within ``BAND_MM`` of the truth, each vertex weighted equally, so it
    minimises the sum of squares the per-face RMS are made of. Gauss-Newton on the small
    rotation about the samples' centroid and the translation, the samples chosen again after
    each step; a degenerate scene (no box: the spin about the floor's normal is free) gets the
    minimum-norm step (``lstsq``).
    """
    v0 = np.asarray(vertices, np.float64)
    T = np.eye(4)
    # the fit is for frame offsets of a fraction of a millimetre: the samples it can reach
    # are those the selection takes with bands MARGIN_MM wider (one pass over the whole mesh
    # instead of one per step)
    v0 = v0[np.unique(_residuals(v0, truth, widen=MARGIN_MM)[0])]
    before = None
    steps = 0
    for steps in range(1, iterations + 1):
        v = v0 @ T[:3, :3].T + T[:3, 3]
        idx, res, nrm, counts = _residuals(v, truth)
        if len(res) < 6:
            break
        if before is None:
            before = float(np.sqrt(np.mean(res ** 2)))
        samples = v[idx]
        pivot = samples.mean(axis=0)
        # residual of each sample after x -> x + w x (x - pivot) + t, to first order (the
        # distance to the tangent plane at its nearest surface point)
        J = np.hstack([np.cross(samples - pivot, nrm), nrm])
        x, *_ = np.linalg.lstsq(J, -res, rcond=None)
        w, t = x[:3], x[3:]
        dT = np.eye(4)
        dT[:3, :3] = cv2.Rodrigues(w.reshape(3, 1))[0]
        dT[:3, 3] = pivot + t - dT[:3, :3] @ pivot
        T = dT @ T
        if np.linalg.norm(t) + np.linalg.norm(w) * 100.0 < tol_mm:   # 100 mm lever
            break
    v = v0 @ T[:3, :3].T + T[:3, 3]
    idx, res, _, counts = _residuals(v, truth)
    pivot = v[idx].mean(axis=0) if len(idx) else np.zeros(3)
    R = T[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    moved = np.linalg.norm(v0 - (v0 @ R.T + T[:3, 3]), axis=1) if len(v0) else np.zeros(1)
    summary = {
        "model_from_fused": T.tolist(),
        "note": "x_aligned = R x_fused + t; the rotation is reported about the samples' "
                "centroid (pivot_mm), where the shift is shift_at_pivot_mm",
        "pivot_mm": pivot.tolist(),
        "shift_at_pivot_mm": (R @ pivot + T[:3, 3] - pivot).tolist(),
        "rotation_deg": angle,
        "rotation_axis": (axis / np.linalg.norm(axis)).tolist() if angle > 0 else None,
        "largest_move_mm": float(moved.max()),
        "within_margin": bool(moved.max() <= MARGIN_MM),
        "samples": counts, "iterations": steps,
        "rms_before_mm": before,
        "rms_after_mm": float(np.sqrt(np.mean(res ** 2))) if len(res) else None,
    }
    return T, summary
