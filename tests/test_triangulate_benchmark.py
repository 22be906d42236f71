"""Triangulation accuracy with real matchers (Middlebury 2014 quarter, synthetic plane at 1 m).

Run as a script for the tables in docs/triangulation.md::

    .venv/bin/python tests/test_triangulate_benchmark.py

The test below checks one scene so that the numbers in the docs cannot silently rot.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from test_triangulate import (sgbm, textured_plane_pair, tilted_plane,  # noqa: E402
                              plane_disparity)
from workflow.core import triangulate as T  # noqa: E402
from workflow.io.images import read_image, read_pfm  # noqa: E402
from workflow.io.middlebury_calib import read_middlebury_calib  # noqa: E402
from workflow.io.rectified import RectifiedGeometry  # noqa: E402


def matchers() -> dict:
    """SGBM (baseline), the project's default stereo method and its no-fill variant."""
    from workflow.stereo_methods import DEFAULT_METHOD, METHODS

    def method(name):
        return lambda left, right, lo, hi: METHODS[name](left, right, lo, hi).disparity

    out = {"sgbm": lambda left, right, lo, hi: sgbm(left, right, lo, hi - lo)}
    out.update({name: method(name) for name in (DEFAULT_METHOD, "window-nofill")
                if name in METHODS})
    return out


def middlebury_dz(scene: Path, matcher) -> dict:
    """Median |Z - Z_gt| (mm) over non-occluded GT pixels, before/after the outlier filter."""
    calib = read_middlebury_calib(scene / "calib.txt")
    g = calib.geometry()
    left, right = read_image(scene / "im0.png"), read_image(scene / "im1.png")
    z_gt = g.depth_mm(read_pfm(scene / "disp0GT.pfm"))
    nonocc = read_image(scene / "mask0nocc.png", grey=True) == 255
    t0 = time.perf_counter()
    disp = matcher(left, right, 0, int(np.ceil(calib.ndisp / 16) * 16))
    seconds = time.perf_counter() - t0

    def dz(cloud):
        r, c = cloud.pixel_rc.T
        ok = nonocc[r, c] & np.isfinite(z_gt[r, c])
        return np.abs(cloud.points_mm[ok, 2] - z_gt[r[ok], c[ok]])

    cloud = T.points_from_disparity(disp, g)
    kept, removed = T.remove_outliers(cloud)
    gone = np.ones(disp.shape, bool)
    gone[kept.pixel_rc[:, 0], kept.pixel_rc[:, 1]] = False
    dropped = cloud.subset(gone[cloud.pixel_rc[:, 0], cloud.pixel_rc[:, 1]])
    finite = z_gt[np.isfinite(z_gt)]
    return {"scene": scene.name, "points": len(cloud), "match_s": seconds,
            "median_dz_mm": float(np.median(dz(cloud))),
            "median_dz_filtered_mm": float(np.median(dz(kept))),
            "removed": removed["statistical"],
            "median_dz_removed_mm": float(np.median(dz(dropped))) if len(dropped) else np.nan,
            "step_mm": float(np.median(finite ** 2 / (g.f_px * g.baseline_mm)))}


def plane_rms(matcher) -> dict:
    """RMS point-to-plane distance (mm) of a matched textured plane at 1 m (320x240, f 500)."""
    g = RectifiedGeometry(500.0, 160.0, 120.0, 160.0, 100.0, (320, 240))
    n, dist = tilted_plane()
    left, right = textured_plane_pair(g, n, dist)
    disp = matcher(left, right, 32, 64)
    cloud = T.points_from_disparity(disp, g)
    kept, removed = T.remove_outliers(cloud)
    rms = lambda c: float(np.sqrt(np.mean((c.points_mm @ n - dist) ** 2)))  # noqa: E731
    exact = T.points_from_disparity(plane_disparity(g, n, dist).astype(np.float32), g)
    return {"valid": float(np.isfinite(disp).mean()), "rms_raw_mm": rms(cloud),
            "rms_mm": rms(kept), "removed": removed["statistical"], "rms_exact_mm": rms(exact)}


def test_sgbm_teddy_median_depth_error(shared_data):
    r = middlebury_dz(shared_data / "middlebury_2014_quarter" / "Teddy", matchers()["sgbm"])
    # Measured 4.4 mm = 0.25 disparity steps of 17.5 mm; half a step means the triangulation or
    # the geometry (doffs, f, B) has gone wrong, not the matcher's sub-pixel noise.
    assert r["median_dz_mm"] < 0.5 * r["step_mm"]
    assert r["median_dz_filtered_mm"] <= r["median_dz_mm"]


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    root = Path(__file__).resolve().parents[2] / "shared" / "data" / "middlebury_2014_quarter"
    for name, m in matchers().items():
        p = plane_rms(m)
        print(f"plane at 1 m, {name}: valid {p['valid']:.3f}, RMS {p['rms_raw_mm']:.2f} mm raw, "
              f"{p['rms_mm']:.2f} mm after the statistical filter ({p['removed']} removed); "
              f"exact disparity {p['rms_exact_mm']:.1e} mm")
    print("| scene | 1-px step (mm) | " + " | ".join(
        f"{n} median abs dZ (mm) raw / filtered" for n in matchers()) + " |")
    print("|---|---|" + "---|" * len(matchers()))
    for scene in sorted(p.parent for p in root.glob("*/calib.txt")):
        rs = [middlebury_dz(scene, m) for m in matchers().values()]
        print(f"| {scene.name} | {rs[0]['step_mm']:.1f} | " + " | ".join(
            f"{r['median_dz_mm']:.2f} / {r['median_dz_filtered_mm']:.2f}" for r in rs) + " |")
        print("  statistical filter removed: " + "; ".join(
            f"{n} {r['removed']} points ({100 * r['removed'] / r['points']:.1f} %), median abs dZ "
            f"{r['median_dz_removed_mm']:.0f} mm" for n, r in zip(matchers(), rs)))


if __name__ == "__main__":
    main()
