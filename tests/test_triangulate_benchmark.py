"""Triangulation accuracy with real matchers (Middlebury 2014 quarter, synthetic plane at 1 m).

Run as a script for the tables in docs/triangulation.md::

    .venv/bin/python -m tests.test_triangulate_benchmark
    .venv/bin/python -m tests.test_triangulate_benchmark --demo projects/demo/work  # after a run

The test below checks one scene so that the numbers in the docs cannot silently rot.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.synthetic import matchers, plane_disparity, textured_plane_pair, tilted_plane
from workflow.core import triangulate as T
from workflow.io.images import read_image, read_pfm
from workflow.io.middlebury_calib import read_middlebury_calib
from workflow.core.camera import RectifiedGeometry

#: The statistical filter's threshold the tables of docs/triangulation.md were measured with
#: (then remove_outliers' own default; the triangulate stage uses 3.0).
STD_RATIO = 2.0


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
    kept, removed = T.remove_outliers(cloud, statistical_std_ratio=STD_RATIO)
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
    kept, removed = T.remove_outliers(cloud, statistical_std_ratio=STD_RATIO)
    rms = lambda c: float(np.sqrt(np.mean((c.points_mm @ n - dist) ** 2)))  # noqa: E731
    exact = T.points_from_disparity(plane_disparity(g, n, dist).astype(np.float32), g)
    return {"valid": float(np.isfinite(disp).mean()), "rms_raw_mm": rms(cloud),
            "rms_mm": rms(kept), "removed": removed["statistical"], "rms_exact_mm": rms(exact)}


def demo_accuracy(work: Path, capture: str = "objects") -> None:
    """Print the demo capture's point accuracy against the synth stage's true scene mesh.

    Compares the pipeline's disparity (``match``), matchers run on the rectified pair and the
    triangulate stage's points per source: the true depth of each point's pixel comes from
    casting its ray (original left frame, via R1) onto ``synth/<capture>/truth/scene.ply``.
    """
    import open3d as o3d

    from dataclasses import replace

    from workflow.io.mesh_io import ply_comment_value, read_ply
    from workflow.io.rectified import read_geometry

    tv, tf, _, _ = read_ply(work / "synth" / capture / "truth" / "scene.ply")
    g = read_geometry(work / "rectify" / capture / "stereo.yaml")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(tv.astype(np.float32)),
                        o3d.core.Tensor(tf.astype(np.uint32)))
    left = read_image(work / "rectify" / capture / "left.png")
    right = read_image(work / "rectify" / capture / "right.png")
    runs = {"pipeline (work/match)": read_pfm(work / "match" / capture / "disparity.pfm")}
    disp_size = g.image_size[0] * g.image_size[1]
    runs.update({f"{n} on the rectified pair": m(left, right, 0, 256)
                 for n, m in matchers().items()})
    fb = g.f_px * g.baseline_mm
    clouds = {name: T.remove_outliers(T.points_from_disparity(disp, g),
                                    statistical_std_ratio=STD_RATIO)[0]
              for name, disp in runs.items()}
    v, _, attrs, comments = read_ply(work / "triangulate" / capture / "points.ply")
    ply = T.cloud_from_vertex_attributes(v, attrs, ply_comment_value(comments, "frame"))
    for k, label in ((1, "matched"), (2, "plane-filled"), (3, "interpolated")):
        if (ply.source == k).any():
            clouds[f"triangulate points.ply, source {k} ({label})"] = ply.subset(ply.source == k)
    for name, cloud in clouds.items():
        cloud = replace(cloud, points_mm=T.to_rectified(cloud.points_mm, g, cloud.frame),
                        frame="rectified")
        r, c = cloud.pixel_rc.T
        rays = np.stack([(c - g.cx_px) / g.f_px, (r - g.cy_px) / g.f_px, np.ones(len(r))], 1)
        rays = np.hstack([np.zeros((len(r), 3)), rays @ g.R1]).astype(np.float32)
        z_true = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()  # ray has z_rect = 1
        ok = np.isfinite(z_true)
        z, zt = cloud.points_mm[ok, 2], z_true[ok]
        dd = fb / z - fb / zt
        dist = scene.compute_distance(o3d.core.Tensor(
            T.to_frame(cloud.points_mm, g, "original").astype(np.float32))).numpy()
        print(f"{name}: {len(cloud) / disp_size:.2f} of pixels, median |dZ| "
              f"{np.median(np.abs(z - zt)):.2f} mm, median Z ratio {np.median(z / zt):.4f}, "
              f"disparity error median {np.median(dd):+.3f} px, median abs "
              f"{np.median(np.abs(dd)):.3f} px; distance to the true surface median "
              f"{np.median(dist):.2f} mm, share < 5 mm {(dist < 5).mean():.2f}")


@pytest.mark.data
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
    if len(sys.argv) == 3 and sys.argv[1] == "--demo":
        demo_accuracy(Path(sys.argv[2]))
    else:
        main()
