"""Stage ``planefill``: 100 % dense disparity from window matches plus the Mondrian plane fill.

Inputs: ``match`` (``<cap>/disparity.pfm``, ``<cap>/confidence.pfm``) and ``rectify``
(``<cap>/left.png``, ``<cap>/right.png``: the colour views that are segmented).
Outputs per capture ``<cap>/``: ``disparity.pfm`` (float32, finite everywhere) and
``source.png`` (uint8 per pixel: 1 matched, 2 plane-filled, 3 interpolated; 0 is not used
because every pixel gets a value) and, with ``plane_support: true``, ``plane_support.pfm`` (float32 H x W x 3, per pixel: the
distance in px to the nearest kept match on the pixel's own plane, inf where the pixel is not
plane-filled inside its plane's support; the RMS residual in px of the plane's on-plane matches;
their number; core/fill_sigma.py, read by the triangulate stage's opt-in ``fill_support``). See
docs/planefill.md. For a synthetic capture (``synth?``)
also ``truth_error.pfm`` (dense - exact rectified truth, NaN without truth) and the metrics
``truth_bad1``, ``truth_bad2`` (% of pixels with truth off by more than 1 / 2 px) and
``truth_visible_bad2``, ``truth_occluded_bad2``, ``truth_border_bad2`` (bad-2 over the pixels
the right camera sees / that a nearer surface hides from it / left of its image;
``core.truth.visibility``).

Every output value lies in the match stage's search range ``[d_min, d_max)`` (its
``search_range.json``); the edge matching searches the part of it where the window disparities
are (their 0.5 and 99.5 percentiles, widened by ``range_margin_px``).

Give it the match stage's holes: with ``method: window-scanfill`` (a scanline fill before this
one) the Middlebury all-pixel bad-2 is 14.8 % instead of 13.2 % with ``window`` (the match
stage's default, which leaves holes); a warning says so.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import InputError
from ..core.fill_options import FillOptions
from ..core.options import param
from .base import StageSpec


def run(ctx) -> None:
    from ..io.workers import parallel_map

    synth = ctx.optional("synth")
    jobs = [(cap.name, ctx.input("match") / cap.name, ctx.input("rectify") / cap.name,
             ctx.out / cap.name, synth, ctx.params) for cap in ctx.project.captures]
    # the captures are independent: two worker processes (results in capture order)
    for metrics, warnings in parallel_map(_fill_capture, jobs,
                                          progress=lambda it, total=None: ctx.progress(
                                              it, desc="planefill", total=total)):
        for k, v in metrics:
            ctx.metric(k, v)
        for w in warnings:
            ctx.warn(w)


def _matched_right(right, rows_path):
    """The right view as the match stage matched it: resampled by the rows' offset field it
    measured where it applied one (``match/<cap>/rows.json``, core/row_offsets.py)."""
    import json

    if not rows_path.is_file():
        return right
    rows = json.loads(rows_path.read_text())
    if not rows.get("applied"):
        return right
    from ..core.row_offsets import RowField, shift_rows

    return shift_rows(right, RowField.from_dict(rows))


def _fill_capture(name, mdir, rdir, out, synth, p):
    """One capture's fill: writes ``out``; returns its metrics (name, value) and warnings."""
    import time

    import numpy as np

    from ..core.fill_sigma import plane_support
    from ..core.mondrian import INTERPOLATED, MATCHED, PLANE, edge_search_range, fill, range_top
    from ..io.images import read_image, read_pfm, write_image, write_pfm
    from ..io.rectified import read_geometry
    from ..io.truth import score_capture

    metrics, warnings = [], []
    left, right = read_image(rdir / "left.png"), read_image(rdir / "right.png")
    right = _matched_right(right, mdir / "rows.json")
    disp = read_pfm(mdir / "disparity.pfm")
    conf = read_pfm(mdir / "confidence.pfm")
    if disp.shape != left.shape[:2] or conf.shape != disp.shape or right.shape != left.shape:
        raise InputError(f"{name}: disparity {disp.shape[1]}x{disp.shape[0]}, confidence "
                         f"{conf.shape[1]}x{conf.shape[0]} and images "
                         f"{left.shape[1]}x{left.shape[0]} differ in size",
                         path=str(mdir / "disparity.pfm"),
                         fix="rerun the match stage on the current rectified images")
    prefilled = float((np.isfinite(disp) & (conf <= 0)).mean())
    # unfilled window matching already leaves 0.9-1.4 % of its pixels finite with zero
    # confidence (a flat or concave cost curve at the winner; the 8 turntable captures),
    # a scanline-filled one tens of percent: 5 % separates them
    if prefilled > 0.05:
        warnings.append(f"{name}: the match output is already filled ({100 * prefilled:.0f} % "
                        "of pixels finite with confidence 0); the fill works best on holes: set "
                        "stages.match.method: window")
    edges = edge_search_range(disp, left.shape[1], p)
    d_min, d_max = _search_range(mdir / "search_range.json", edges, left.shape[1])
    if edges is None:
        warnings.append(f"{name}: no window match at all; the fill searches "
                        f"{d_min:g}-{d_max:g} px")
    t0 = time.perf_counter()
    # inside the match's [d_min, d_max) (core.mondrian.range_top)
    info = {} if p.plane_support else None
    dense, source = fill(left, right, disp, conf, d_min, range_top(d_max), p, edge_range=edges,
                         info=info)
    seconds = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_pfm(out / "disparity.pfm", dense)
    write_image(out / "source.png", source)
    if p.plane_support:
        write_pfm(out / "plane_support.pfm", plane_support(dense, source, info, p.plane_tol_px))
    n = source.size
    for code, label in ((MATCHED, "matched"), (PLANE, "plane_filled"),
                        (INTERPOLATED, "interpolated")):
        metrics.append((f"{name}.{label}_share", round(float((source == code).sum()) / n, 4)))
    metrics.append((f"{name}.seconds", round(seconds, 3)))
    rect_geom = rdir / "stereo.yaml"
    if rect_geom.is_file():
        scores = score_capture(synth, name, read_geometry(rect_geom), dense, out)
        for k in ("bad1", "bad2", "visible_bad2", "occluded_bad2", "border_bad2"):
            if scores is not None:
                metrics.append((f"{name}.truth_{k}", scores[k]))
    if (source == MATCHED).mean() < 0.2:
        warnings.append(f"{name}: only {100 * (source == MATCHED).mean():.0f} % of pixels come "
                        "from matching; the rest is filled (check source.png)")
    return metrics, warnings


def _search_range(path, edges, width: int) -> tuple[float, float]:
    """``(d_min, d_max)`` searched by the match stage (``search_range.json``); without that file
    (a match folder from elsewhere) the range of the window disparities ``edges`` (inclusive),
    else 0 to a quarter of the image width."""
    import json

    try:
        rng = json.loads(path.read_text())
        return float(rng["d_min"]), float(rng["d_max"])
    except (OSError, ValueError, KeyError, TypeError):
        if edges is not None:
            return edges[0], edges[1] + 1
        return 0.0, float(max(2, width // 4))


@dataclass(frozen=True)
class PlanefillParams(FillOptions):
    """The fill's options (:class:`workflow.core.fill_options.FillOptions`) and one file."""

    plane_support: bool = param(False, "also write plane_support.pfm (per pixel: the support of "
                                "its plane; ~12 bytes per pixel), which triangulate's "
                                "fill_support reads; off: no file, no cost")


SPEC = StageSpec(
    name="planefill",
    run=run,
    params=PlanefillParams,  # the fill's options are the stage's parameters, and one file
    inputs=("match", "rectify", "synth?"),
    libraries=("numpy", "opencv-contrib-python-headless"),
    description="dense disparity: confident window matches + Mondrian plane fill (seed 004)",
)
