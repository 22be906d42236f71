"""What a capture's mesh covers, two runs side by side (e.g. before and after a change).

Per capture: the share of the rectified image whose pixels hold a mesh vertex, the enclosed
holes (4-connected uncovered regions of 20-2000 px that do not touch the image border: count
and area in px) and the mesh's pieces (connected components of its faces).

Usage::

    .venv/bin/python bench/mesh_coverage.py BEFORE/work AFTER/work chair01,chair02
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workflow.io.mesh_io import read_ply
from workflow.io.rectified import read_geometry


def coverage(work: Path, cap: str) -> str:
    v, f, _, _ = read_ply(work / "mesh" / cap / "mesh.ply")
    g = read_geometry(work / "rectify" / cap / "stereo.yaml")
    w, h = g.image_size
    u = np.rint(g.f_px * v[:, 0] / v[:, 2] + g.cx_px).astype(int)
    r = np.rint(g.f_px * v[:, 1] / v[:, 2] + g.cy_px).astype(int)
    covered = np.zeros((h, w), np.uint8)
    covered[np.clip(r, 0, h - 1), np.clip(u, 0, w - 1)] = 1
    n, lab, stats, _ = cv2.connectedComponentsWithStats(1 - covered, connectivity=4)
    border = set(np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]]).tolist())
    holes = [stats[i, cv2.CC_STAT_AREA] for i in range(1, n)
             if i not in border and 20 <= stats[i, cv2.CC_STAT_AREA] <= 2000]
    edges = (np.r_[f[:, 0], f[:, 1], f[:, 2]], np.r_[f[:, 1], f[:, 2], f[:, 0]])
    adj = coo_matrix((np.ones(3 * len(f)), edges), shape=(len(v), len(v)))
    used = np.zeros(len(v), bool)
    used[f.ravel()] = True
    labels = connected_components(adj, directed=False)[1]
    pieces = len(np.unique(labels[used]))
    return (f"cover {100 * covered.mean():.1f} %, {len(holes)} holes ({int(sum(holes))} px), "
            f"{pieces} pieces")


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    before, after, caps = Path(args[0]), Path(args[1]), args[2]
    for cap in caps.split(","):
        print(f"{cap}: {coverage(before, cap)} | {coverage(after, cap)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
