"""Which ingredient of the turntable's images keeps `refine: lk` off the exact disparity (issue 16).

    .venv/bin/python bench/bench_refine_sources.py WORK CAP [--render all|nonoise|optics]
        [--opts '{"passes": 1}']

``WORK`` = a finished ``projects/turntable/work``. lk (``refine_disparity``) is started from the
exact rectified disparity of capture ``CAP`` (``workflow.io.truth``), so what it ends at is what
the images say, and scored on the pixels it refines (RMS and mean, px; box faces as in
``bench_capture_faces.py``). Image variants: the stage's rectified pair; the capture re-rendered
(``synth.scene.render_capture``, into ``/tmp/bench_refine_sources``) with ``--render all`` (every
pixel 4 x 4 supersampled), ``nonoise`` (no sensor noise) or ``optics`` (the PSF before the
sampling: 36 rays per pixel spread as a Gaussian of sigma 0.76 px, no blur after, no noise),
each rectified with the run's calibration by every ``rectify: interpolation``; and the
``consistent`` pair: the left view and a right view warped from it by the exact disparity
(Lanczos), which leaves only the method's own error. docs/multiview.md, "Why the refined matches
are off on the box faces".
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_capture_faces import FACES, pixel_classes

from workflow.core.costs import to_grey
from workflow.core.rectify import INTERPOLATION, rectification, rectify_maps, remap_view
from workflow.core.refine import REFINED, refine_disparity
from workflow.core.refine_options import RefineOptions
from workflow.io.calibration_io import read_calibration
from workflow.io.images import read_image
from workflow.io.rectified import read_geometry
from workflow.io.truth import read_truth_disparity

OUT = Path("/tmp/bench_refine_sources")


def rerender(cap: str, mode: str) -> Path:
    """Render ``projects/turntable/<cap>.yaml`` with the ``mode`` change patched in."""
    import workflow.synth.render as rd
    import workflow.synth.scene as sc

    out = OUT / mode / cap
    if (out / "left.png").is_file():
        return out
    to_image, render_view = rd.to_image, rd.render_view
    if mode in ("nonoise", "optics"):
        blur = mode != "optics"
        rd.to_image = lambda rad, **kw: to_image(rad, **{**kw, "noise_sigma": 0.0, **(
            {} if blur else {"blur_sigma": 0.0})})
    if mode == "optics":
        from scipy.special import ndtri

        def offsets(_n, n=6, sigma=(0.7 ** 2 + 1 / 12) ** 0.5):
            i, j = [a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n))]
            return (ndtri((i + (j + 0.5) / n) / n) * sigma, ndtri((j + (i + 0.5) / n) / n) * sigma)
        rd.sample_offsets = offsets
    if mode in ("all", "optics"):
        rd.render_view = functools.partial(render_view, edge_threshold=-1.0)
    sc.render_capture(REPO / "projects" / "turntable" / f"{cap}.yaml", out)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("cap")
    ap.add_argument("--render", choices=("all", "nonoise", "optics"))
    ap.add_argument("--opts", default='{"passes": 1}')
    a = ap.parse_args()
    g = read_geometry(a.work / "rectify" / a.cap / "stereo.yaml")
    td = a.work / "synth" / a.cap / "truth"
    truth = read_truth_disparity(td, g).astype(np.float64)
    objects = json.loads((td / "objects.json").read_text())["objects"]
    face, _sphere, _pts = pixel_classes(g, truth, objects)
    opts = replace(RefineOptions(), **json.loads(a.opts))
    pairs = {"stage": (read_image(a.work / "rectify" / a.cap / "left.png"),
                       read_image(a.work / "rectify" / a.cap / "right.png"))}
    if a.render:
        raw = rerender(a.cap, a.render)
        c = read_calibration(a.work / "calibrate" / "calibration.yaml")
        rect = rectification(c.K1, c.D1, c.K2, c.D2, c.R, c.T, c.image_size, alpha=0.0)
        maps = (rectify_maps(c.K1, c.D1, rect.R1, rect.P1, c.image_size),
                rectify_maps(c.K2, c.D2, rect.R2, rect.P2, c.image_size))
        for k in INTERPOLATION:
            pairs[f"{a.render} {k}"] = (remap_view(read_image(raw / "left.png"), maps[0], k),
                                        remap_view(read_image(raw / "right.png"), maps[1], k))
    left = to_grey(pairs[f"{a.render} lanczos4" if a.render else "stage"][0]).astype(np.float32)
    h, w = left.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = np.where(np.isfinite(truth), truth, 0).astype(np.float32)
    d_right = cv2.remap(t, xx + 30, yy, cv2.INTER_LINEAR)
    for _ in range(6):                        # the right view's disparity: x' + d(x') = x
        d_right = cv2.remap(t, xx + d_right, yy, cv2.INTER_LINEAR)
    right = cv2.remap(left, xx + d_right, yy, cv2.INTER_LANCZOS4)
    pairs["consistent"] = tuple(np.clip(np.rint(v), 0, 255).astype(np.uint8) for v in (left, right))
    for name, (lv, rv) in pairs.items():
        out, status = refine_disparity(lv, rv, truth.astype(np.float32), opts)
        e = out - truth
        row = []
        for k, n in enumerate(FACES):
            m = (face == k) & (status == REFINED)
            if m.sum() >= 200:
                row.append(f"{n} {np.sqrt(np.mean(e[m] ** 2)):.3f} ({np.mean(e[m]):+.3f}, "
                           f"{100 * m.sum() / (face == k).sum():.0f} % refined)")
        print(f"{name:18s} " + "  ".join(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
