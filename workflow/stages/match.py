"""Stage ``match``: disparity of every rectified (optionally denoised) pair.

Inputs: ``images=denoise|rectify`` (``<cap>/left.png``, ``<cap>/right.png``: denoised when the
denoise stage is active, else rectified) and ``rectify``
(``<cap>/stereo.yaml`` for a search range given as depths).
Outputs per capture ``<cap>/``: ``disparity.pfm`` (float32, Middlebury convention, ``inf`` = no
estimate), ``confidence.pfm`` (float32 in [0, 1]; 0 where there is no estimate) and
``search_range.json`` (the range searched, see :func:`capture_range`); with a semi-global
method also ``rows.json``, the offset field of the pair's rows it measured and whether it matched
on a right view lined up by it (:mod:`workflow.core.row_offsets`; the planefill stage resamples
its right view the same way). With ``synth?`` (a
synthetic capture) also ``truth_error.pfm`` (estimate - exact rectified truth, NaN without truth,
inf without an estimate) and the metrics ``truth_bad1``, ``truth_bad2`` (% of pixels with truth,
missing = bad), ``truth_matched_bad1``, ``truth_matched_bad2`` (% of matched pixels with truth)
and ``truth_matched_mae_px``, ``truth_matched_rms_px`` (px, matched pixels within 2 px of the truth),
``truth_visible_bad2``, ``truth_occluded_bad2``, ``truth_border_bad2`` (bad-2 over the pixels the
right camera sees / that a nearer surface hides from it / left of its image).

Parameters
----------
method : a name of :data:`workflow.core.stereo_methods.METHODS` (``window`` is the best window
    pipeline; ``ssd-wta``, ``adaptive-window``, ``opencv-sgbm`` ... see docs/matching.md); the
    old names of :data:`~workflow.core.stereo_methods.ALIASES` (``seed000-ssd`` ...) still work.
    The name enters the cache key as written, so a project keeps its cached results.
cost, window_px, census_px, colour, lr_check_px, uniqueness, median_px, fill : overrides of the
    window method's options (null = the method's own value); not accepted by OpenCV methods; the
    semi-global methods (``window``, ``sgm-census``, ``window-planefill``) take only
    ``lr_check_px``, ``uniqueness`` and ``median_px``.
min_disparity_px, max_disparity_px : search range ``min <= d < max`` (px).
depth_min_mm, depth_max_mm : alternatively the depth range to search; converted with the
    rectified geometry, ``d = f * B / Z - doffs``. Given both ways, the depth range wins.
When neither a maximum disparity nor a depth range is given, the range of each capture is found
automatically from feature matches on its rectified pair (:mod:`workflow.core.search_range`;
a ``min_disparity_px`` given alone replaces its low end). Where none can be found (a view
without texture) the stage warns, naming the capture, and searches a quarter of the image width.
Each capture's range and where it came from are in ``<cap>/search_range.json`` and the metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..core.errors import InputError
from ..core.match_options import MatchOptions
from ..core.options import override, param
from ..core.sgm_options import SgmOptions
from .base import StageSpec


@dataclass(frozen=True)
class MatchParams:
    method: str = param("window", "stereo method (workflow.core.stereo_methods.METHODS)")
    # window-method options: bounds and help from MatchOptions; null keeps the method's value
    cost: str | None = override(MatchOptions, "cost", "window methods: ")
    window_px: int | None = override(MatchOptions, "window_px", "window methods: ")
    census_px: int | None = override(MatchOptions, "census_px", "census cost: ")
    colour: bool | None = override(MatchOptions, "colour", "window methods: ")
    lr_check_px: float | None = override(MatchOptions, "lr_check_px", "window methods: ")
    uniqueness: float | None = override(MatchOptions, "uniqueness", "window methods: ")
    median_px: int | None = override(MatchOptions, "median_px", "window methods: ")
    fill: bool | None = override(MatchOptions, "fill", "window methods: ")
    refine: str | None = override(MatchOptions, "refine", "window and semi-global methods: ")
    subpixel_fit: str | None = override(SgmOptions, "subpixel_fit", "semi-global methods: ")
    subpixel_window_px: int | None = override(SgmOptions, "subpixel_window_px",
                                              "semi-global methods: ")
    subpixel_step_px: int | None = override(SgmOptions, "subpixel_step_px",
                                            "semi-global methods: ")
    subpixel_centre_px: int | None = override(SgmOptions, "subpixel_centre_px",
                                              "semi-global methods: ")
    row_correction_px: float | None = override(SgmOptions, "row_correction_px",
                                               "semi-global methods: ")
    min_disparity_px: int | None = param(None, "smallest disparity searched (px); null: 0 with "
                                         "max_disparity_px, else the automatic range's",
                                         min=-4096, max=4096, nullable=True)
    max_disparity_px: int | None = param(None, "search disparities below this (px)", min=1,
                                         max=8192, nullable=True)
    depth_min_mm: float | None = param(None, "nearest depth to search (mm)", min=0.0,
                                       nullable=True)
    depth_max_mm: float | None = param(None, "farthest depth to search (mm); null = infinity",
                                       min=0.0, nullable=True)

    def check(self):
        from ..core.stereo_methods import METHODS, option_problem, resolve

        if resolve(self.method) not in METHODS:
            return ("method", f"unknown method (got {self.method!r})",
                    "choose one of " + ", ".join(METHODS))
        if self.method.startswith("opencv-") and self.overrides():
            return (next(iter(self.overrides())), "only window methods take this option",
                    "remove it or choose a window method")
        problem = option_problem(self.method, self.overrides())
        if problem:
            from ..core.stereo_methods import SGM_ONLY_KEYS

            other = "window" if problem[0] in SGM_ONLY_KEYS else "census-box"
            return (*problem, f"remove it or choose method {other}")
        sub = {k: v for k, v in self.overrides().items() if k.startswith("subpixel_")}
        if sub:
            from dataclasses import replace

            problem = replace(SgmOptions(), **sub).check()
            if problem:
                return (next(iter(sub)), problem,
                        "give a window whose half side is a multiple of the step (9 and 2)")
        if self.max_disparity_px is not None and self.max_disparity_px <= self.low_px:
            return ("max_disparity_px", f"must be above min_disparity_px "
                    f"({self.low_px}) (got {self.max_disparity_px})",
                    "give a larger maximum")
        if (self.depth_max_mm is not None and self.depth_min_mm is not None
                and self.depth_max_mm <= self.depth_min_mm):
            return ("depth_max_mm", f"must be above depth_min_mm ({self.depth_min_mm}) "
                    f"(got {self.depth_max_mm})", "give a larger maximum depth")
        return None

    @property
    def low_px(self) -> int:
        """The low end of an explicit disparity range (0 when not given)."""
        return 0 if self.min_disparity_px is None else self.min_disparity_px

    @property
    def automatic(self) -> bool:
        """No range set in project.yaml: each capture's is found from feature matches."""
        return self.max_disparity_px is None and self.depth_min_mm is None

    def overrides(self) -> dict:
        """The window-method options set in the project (not null)."""
        return {k: getattr(self, k) for k in _OVERRIDES if getattr(self, k) is not None}


#: The MatchParams keys that override a MatchOptions field of the window methods or an
#: SgmOptions field of the semi-global ones.
_OVERRIDES = tuple(f.name for f in fields(MatchParams)
                   if f.name in {o.name for o in fields(MatchOptions) + fields(SgmOptions)})


def disparity_range(p: MatchParams, geometry, width: int) -> tuple[int, int]:
    """``(min, max)`` search range in px from explicit values or the depth range (mm); without
    either, the fallback: a quarter of the image width above ``min_disparity_px``."""
    if p.depth_min_mm is not None:
        fb, doffs = geometry.f_px * geometry.baseline_mm, geometry.doffs_px
        d_max = math.ceil(fb / p.depth_min_mm - doffs) + 1
        d_min = 0 if p.depth_max_mm is None else math.floor(fb / p.depth_max_mm - doffs)
        return max(d_min, -width + 1), d_max
    d_max = p.max_disparity_px if p.max_disparity_px is not None else \
        p.low_px + 16 * math.ceil(width / 4 / 16)
    return p.low_px, d_max


#: The fix named when no automatic range is found.
RANGE_FIX = "set stages.match.depth_min_mm/depth_max_mm or min/max_disparity_px"


def capture_range(p: MatchParams, geometry, left, right, name: str) -> dict:
    """The search range of one capture and where it came from: ``d_min``, ``d_max`` (px,
    ``d_min <= d < d_max``), ``source`` (``project.yaml``, ``automatic`` or ``fallback``),
    ``matches`` (feature matches of an automatic range) and, for the fallback, ``warning``.

    ``left``, ``right`` are the rectified views (grey or BGR).
    """
    width = left.shape[1]
    if not p.automatic:
        d_min, d_max = disparity_range(p, geometry, width)
        return {"d_min": d_min, "d_max": d_max, "source": "project.yaml"}
    from ..core.search_range import search_range

    r = search_range(left, right, floor_px=-geometry.doffs_px)
    if r.found:
        d_min = r.d_min if p.min_disparity_px is None else p.min_disparity_px
        return {"d_min": d_min, "d_max": max(r.d_max, d_min + 1), "source": "automatic",
                "matches": r.matches}
    d_min, d_max = disparity_range(p, geometry, width)
    return {"d_min": d_min, "d_max": d_max, "source": "fallback", "matches": r.matches,
            "warning": f"{name}: no automatic search range ({r.reason}); {RANGE_FIX}; searching "
                       f"a quarter of the image width, {d_min}..{d_max} px"}


def run(ctx) -> None:
    import time

    import numpy as np

    from ..core.stereo_methods import METHODS, resolve
    from ..io.atomic import atomic_write_json
    from ..io.images import check_pair, read_image, write_pfm
    from ..io.rectified import read_geometry
    from ..io.truth import score_capture

    p = ctx.params
    fn = METHODS[resolve(p.method)]
    src = ctx.input("images")
    for cap in ctx.progress(ctx.project.captures, desc="match"):
        left_path, right_path = src / cap.name / "left.png", src / cap.name / "right.png"
        left, right = read_image(left_path), read_image(right_path)
        rect = ctx.input("rectify") / cap.name
        geometry = read_geometry(rect / "stereo.yaml")
        if p.automatic and src != ctx.input("rectify"):   # the range from the rectified views
            rng = capture_range(p, geometry, read_image(rect / "left.png", grey=True),
                                read_image(rect / "right.png", grey=True), cap.name)
        else:
            rng = capture_range(p, geometry, left, right, cap.name)
        d_min, d_max = rng["d_min"], rng["d_max"]
        if "warning" in rng:
            ctx.warn(rng["warning"])
        try:
            check_pair(left, right, d_min, d_max, left_path, right_path)
        except InputError as exc:
            raise InputError(f"{cap.name}: {exc.raw_message}", path=str(ctx.project.path),
                             key="stages.match", fix="set max_disparity_px / depth_min_mm so that "
                             "the range fits the image") from None
        t0 = time.perf_counter()
        result = fn(left, right, d_min, d_max, **p.overrides())
        seconds = time.perf_counter() - t0
        out = ctx.out / cap.name
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "search_range.json", rng)
        write_pfm(out / "disparity.pfm", result.disparity)
        conf = result.confidence if result.confidence is not None else \
            np.isfinite(result.disparity).astype(np.float32)
        write_pfm(out / "confidence.pfm", np.where(np.isfinite(result.disparity), conf, 0))
        density = float(np.isfinite(result.disparity).mean())
        ctx.metric(f"{cap.name}.density", round(density, 4))
        ctx.metric(f"{cap.name}.disparity_range_px", [d_min, d_max])
        ctx.metric(f"{cap.name}.search_range", {k: v for k, v in rng.items() if k != "warning"})
        ctx.metric(f"{cap.name}.seconds", round(seconds, 3))
        if result.rows is not None:   # the rows' offset field (core/row_offsets.py)
            atomic_write_json(out / "rows.json", result.rows)
            ctx.metric(f"{cap.name}.row_offset_rms_px", round(result.rows["first_rms_px"], 3))
            ctx.metric(f"{cap.name}.rows_lined_up", result.rows["applied"])
            if result.rows["applied"]:
                ctx.warn(f"{cap.name}: the rectified rows are offset by "
                         f"{result.rows['first_rms_px']:.2f} px RMS (a calibration a little "
                         "off); matched on a right view lined up by the measured field "
                         f"(match/{cap.name}/rows.json); recalibrate to remove it")
        if density < 0.5:
            ctx.warn(f"{cap.name}: only {100 * density:.0f} % of pixels matched")
        scores = score_capture(ctx.optional("synth"), cap.name, geometry, result.disparity, out)
        for k in ("bad1", "bad2", "matched_bad1", "matched_bad2", "matched_mae_px",
                  "matched_rms_px", "visible_bad2", "occluded_bad2", "border_bad2"):
            if scores is not None:
                ctx.metric(f"{cap.name}.truth_{k}", scores[k])


SPEC = StageSpec(
    name="match",
    run=run,
    params=MatchParams,
    inputs=("images=denoise|rectify", "rectify", "synth?"),
    libraries=("numpy", "opencv-contrib-python-headless"),
    description="stereo matching (semi-global on census, window census/SAD/SSD/ZNCC) or OpenCV",
)
