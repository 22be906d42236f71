"""Stage ``planefill``: 100 % dense disparity from window matches plus the Mondrian plane fill.

Inputs: ``match`` (``<cap>/disparity.pfm``, ``<cap>/confidence.pfm``) and ``rectify``
(``<cap>/left.png``, ``<cap>/right.png``: the colour views that are segmented).
Outputs per capture ``<cap>/``: ``disparity.pfm`` (float32, finite everywhere) and
``source.png`` (uint8 per pixel: 1 matched, 2 plane-filled, 3 interpolated; 0 is not used
because every pixel gets a value). See docs/planefill.md.

Give it the match stage's holes: with ``method: window-scanfill`` (a scanline fill before this
one) the Middlebury all-pixel bad-2 is 14.8 % instead of 13.2 % with ``window`` (the match
stage's default, which leaves holes); a warning says so.
The search range of the edge matching follows from the window disparities (their 0.5 and 99.5
percentiles, widened by ``range_margin_px``), so it needs no extra configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import InputError
from ..core.options import param
from .base import StageSpec


@dataclass(frozen=True)
class PlanefillParams:
    confidence_min: float = param(0.1, "window matches below this confidence are refilled",
                                  min=0.0, max=1.0)
    segment_scale: float = param(300.0, "colour segmentation scale (larger = bigger segments)",
                                 min=1.0)
    segment_min_px: int = param(40, "smallest colour segment (pixels)", min=1)
    colour_tol: float = param(45.0, "BGR distance under which two colours are the same "
                              "(grey levels)", min=1.0, max=442.0)
    plane_tol_px: float = param(1.0, "plane fit tolerance (px of disparity)", min=0.1, max=10.0)
    override_px: float = param(3.0, "kept matches farther than this from their segment's plane "
                               "are replaced by the plane (px)", min=0.5)
    range_margin_px: int = param(8, "margin added to the window disparity range for edge "
                                 "matching (px)", min=0, max=256)


def _options(p: PlanefillParams):
    from ..core.mondrian import FillOptions

    return FillOptions(confidence_min=p.confidence_min, seg_k=p.segment_scale,
                       seg_min_size_px=p.segment_min_px, colour_tol=p.colour_tol,
                       plane_tol_px=p.plane_tol_px, override_px=p.override_px)


def run(ctx) -> None:
    import time

    import numpy as np

    from ..core.mondrian import INTERPOLATED, MATCHED, PLANE, fill
    from ..io.images import read_image, read_pfm, write_image, write_pfm

    p = ctx.params
    opts = _options(p)
    for cap in ctx.progress(ctx.project.captures, desc="planefill"):
        mdir, rdir = ctx.input("match") / cap.name, ctx.input("rectify") / cap.name
        left, right = read_image(rdir / "left.png"), read_image(rdir / "right.png")
        disp = read_pfm(mdir / "disparity.pfm")
        conf = read_pfm(mdir / "confidence.pfm")
        if disp.shape != left.shape[:2] or conf.shape != disp.shape or right.shape != left.shape:
            raise InputError(f"{cap.name}: disparity {disp.shape[1]}x{disp.shape[0]}, confidence "
                             f"{conf.shape[1]}x{conf.shape[0]} and images "
                             f"{left.shape[1]}x{left.shape[0]} differ in size",
                             path=str(mdir / "disparity.pfm"),
                             fix="rerun the match stage on the current rectified images")
        prefilled = float((np.isfinite(disp) & (conf <= 0)).mean())
        # unfilled window matching already leaves 0.9-1.4 % of its pixels finite with zero
        # confidence (a flat or concave cost curve at the winner; the 8 turntable captures),
        # a scanline-filled one tens of percent: 5 % separates them
        if prefilled > 0.05:
            ctx.warn(f"{cap.name}: the match output is already filled ({100 * prefilled:.0f} % of "
                     "pixels finite with confidence 0); the fill works best on holes: set "
                     "stages.match.method: window")
        finite = disp[np.isfinite(disp)]
        if finite.size:
            lo, hi = np.percentile(finite, [0.5, 99.5])
            d_min = max(float(np.floor(lo)) - p.range_margin_px, -left.shape[1] + 1)
            d_max = float(np.ceil(hi)) + p.range_margin_px
        else:
            d_min, d_max = 0.0, left.shape[1] / 4.0
            ctx.warn(f"{cap.name}: no window match at all; the fill searches 0-{d_max:.0f} px")
        t0 = time.perf_counter()
        dense, source = fill(left, right, disp, conf, d_min, d_max, opts)
        seconds = time.perf_counter() - t0
        out = ctx.out / cap.name
        out.mkdir(parents=True, exist_ok=True)
        write_pfm(out / "disparity.pfm", dense)
        write_image(out / "source.png", source)
        n = source.size
        for code, name in ((MATCHED, "matched"), (PLANE, "plane_filled"),
                           (INTERPOLATED, "interpolated")):
            ctx.metric(f"{cap.name}.{name}_share", round(float((source == code).sum()) / n, 4))
        ctx.metric(f"{cap.name}.seconds", round(seconds, 3))
        if (source == MATCHED).mean() < 0.2:
            ctx.warn(f"{cap.name}: only {100 * (source == MATCHED).mean():.0f} % of pixels come "
                     "from matching; the rest is filled (check source.png)")


SPEC = StageSpec(
    name="planefill",
    run=run,
    params=PlanefillParams,
    inputs=("match", "rectify"),
    libraries=("numpy", "opencv-contrib-python-headless"),
    description="dense disparity: confident window matches + Mondrian plane fill (seed 004)",
)
