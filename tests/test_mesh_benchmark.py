"""Grid mesh on Middlebury 2014 quarter: size, clean-up and timings; GT check of the jump rule.

Run as a script for the table in docs/mesh.md::

    .venv/bin/python -m tests.test_mesh_benchmark
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from tests.synthetic import matchers
from workflow.core import mesh as M
from workflow.core import triangulate as T
from workflow.io.images import read_image, read_pfm
from workflow.io.middlebury_calib import read_middlebury_calib


def scene_mesh(scene: Path, matcher=None, jump_k: float = 3.0) -> dict:
    """Mesh one scene (GT disparity when ``matcher`` is None) and measure it against GT."""
    calib = read_middlebury_calib(scene / "calib.txt")
    g = calib.geometry()
    left = read_image(scene / "im0.png")
    gt = read_pfm(scene / "disp0GT.pfm")
    disp = gt if matcher is None else matcher(left, read_image(scene / "im1.png"), 0,
                                              int(np.ceil(calib.ndisp / 16) * 16))
    # std ratio 2.0: the tables of docs/mesh.md were measured with it (the stage uses 3.0)
    cloud, _ = T.remove_outliers(T.points_from_disparity(disp, g, left_bgr=left),
                                 statistical_std_ratio=2.0)
    t0 = time.perf_counter()
    mesh = M.grid_mesh(cloud, g, jump_k=jump_k)
    t1 = time.perf_counter()
    clean, removed = M.clean_mesh(mesh)
    t2 = time.perf_counter()
    gt_at = gt[cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]][mesh.faces]  # (M, 3) GT disparity
    ok = np.isfinite(gt_at).all(axis=1)
    return {"scene": scene.name, "points": len(cloud), "faces": len(clean.faces),
            "removed": removed, "grid_s": t1 - t0, "clean_s": t2 - t1,
            "bridging": float((np.ptp(gt_at[ok], axis=1) > 3.0).mean())}


@pytest.mark.data
@pytest.mark.slow
def test_gt_mesh_of_teddy_is_clean_and_breaks_at_depth_jumps(shared_data):
    r = scene_mesh(shared_data / "middlebury_2014_quarter" / "Teddy")
    # A grid mesh is manifold by construction: clean-up finds nothing but tiny pieces.
    assert r["removed"]["degenerate"] == r["removed"]["non_manifold"] == 0
    # Teddy: f B = 1500 * 80, Z <= 1.8 m, so 3 steps + 1 mm < 3.2 px of disparity: no kept face
    # may span a GT jump of more than 3.2 px; 3 px is the test's measure, so allow 0.5 % (faces
    # between 3 and 3.2 px on steep slants).
    assert r["bridging"] < 0.005
    assert r["faces"] > 1.5 * r["points"]  # nearly 2 faces per pixel: the surface is kept


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    root = Path(__file__).resolve().parents[2] / "shared" / "data" / "middlebury_2014_quarter"
    print("| scene | disparity | points | faces | small-piece faces removed | faces spanning a "
          "GT jump > 3 px | grid s | clean s |")
    print("|---|---|---|---|---|---|---|---|")
    for scene in sorted(p.parent for p in root.glob("*/calib.txt")):
        for name, m in [("GT", None)] + list(matchers().items()):
            r = scene_mesh(scene, m)
            print(f"| {r['scene']} | {name} | {r['points']} | {r['faces']} | "
                  f"{r['removed']['small_components']} | {100 * r['bridging']:.2f} % | "
                  f"{r['grid_s']:.2f} | {r['clean_s']:.2f} |")


if __name__ == "__main__":
    main()
