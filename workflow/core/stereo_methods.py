"""Named stereo methods: ``METHODS[name](left_bgr, right_bgr, min_disp, max_disp, **opts)``.

Each callable returns a :class:`StereoResult` in the Middlebury convention (left pixel ``x``
matches right pixel ``x - d``; float32, ``inf`` where there is no estimate). The search range is
``min_disp <= d < max_disp``. The plane-fill issue registers its fill methods here too
(:func:`register`), and moves :data:`DEFAULT_METHOD` to the best full pipeline.

Methods defined here
--------------------
window            the matcher without any fill that the match stage uses by default:
                  ``sgm-census`` (docs/matching.md "window is sgm-census")
sgm-census        semi-global matching on a census 9x7 cost (:mod:`workflow.core.sgm`), eight
                  paths (two sweeps), peak-ratio / left-right / local-cost rejection, speckle
                  filter, 3x3 median
census-box        the window pipeline that was ``window`` before issue 14: census 5x5, 9x9 box,
                  LR check, sub-pixel, 3x3 median
window-scanfill   census-box with a 5x5 median, plus a scanline fill of rejected pixels from the
                  background neighbour (dense; filled pixels have confidence 0)
ssd-wta           SSD 7x7, plain winner-take-all (no check, no sub-pixel, no median); seed 000
ssd-wta-pruned    ssd-wta with seed 000's intensity pruning threshold delta = 30
sad-median / ssd-median / zncc-median   fixed 9x9 window, winner-take-all, 3x3 median (seed 001)
adaptive-window   SAD error over adaptive windows (3..11 px, mean + std of |L - R|, bias to
                  large), 3x3 median (seed 001)
opencv-bm         cv2.StereoBM (block 15, OpenCV sample settings)
opencv-sgbm       cv2.StereoSGBM, MODE_SGBM_3WAY, block 5, P1 = 8*3*5^2, P2 = 32*3*5^2
opencv-sgbm-wls   SGBM plus the ximgproc weighted-least-squares filter (dense)
sgm-planefill     sgm-census merged with the Mondrian plane fill (dense)
window-planefill  (default) window (sgm-census) merged with the Mondrian plane fill (dense;
                  docs/planefill.md); the same as sgm-planefill
mondrian          seed 004 alone: planes from matched segment edges, no window matching (dense)

The names of the first version (``seed000-ssd``, ``seed001-adaptive`` ...) said which paper a
method came from, not what it does; they stay accepted as :data:`ALIASES` and :func:`resolve`
turns them into the names above.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class StereoResult:
    """Disparity (float32, inf = none), confidence (float32 [0, 1] or None), source (uint8 or None).

    ``source``: 0 none, 1 matched, 2 plane-filled, 3 interpolated (the scanline fill).
    """

    disparity: np.ndarray
    confidence: np.ndarray | None = None
    source: np.ndarray | None = None
    #: the semi-global methods: the rows' offset field they measured (``RowField.as_dict()``
    #: plus ``applied``: whether they matched again on a right view resampled by it), or None
    rows: dict | None = None
    #: that resampled right view where ``rows["applied"]`` (the plane fill works on it too)
    right: np.ndarray | None = None


METHODS: dict[str, Callable[..., StereoResult]] = {}
DEFAULT_METHOD = "window-planefill"


# old name -> current name; still accepted by `workflow stereo/eval --method` and the match
# stage's `method` (a project file written with an old name keeps working)
ALIASES: dict[str, str] = {
    "seed000-ssd": "ssd-wta",
    "seed000-ssd-pruned": "ssd-wta-pruned",
    "seed001-sad": "sad-median",
    "seed001-ssd": "ssd-median",
    "seed001-ncc": "zncc-median",
    "seed001-adaptive": "adaptive-window",
}


def register(name: str, fn: Callable[..., StereoResult]) -> None:
    """Add (or replace) the method ``name``."""
    METHODS[name] = fn


def resolve(name: str) -> str:
    """The current name of method ``name`` (an old name from :data:`ALIASES` is translated)."""
    return ALIASES.get(name, name)


def aliases_text() -> str:
    """``old = new, ...``: the old names, for help texts and error messages."""
    return ", ".join(f"{old} = {new}" for old, new in ALIASES.items())


def _window_method(**base):
    def run(left, right, min_disp, max_disp, **opts):
        from .matching import MatchOptions, match

        options = replace(MatchOptions(**base), **opts)
        result = match(left, right, int(min_disp), int(max_disp), options)
        source = np.where(result.matched, 1, np.where(result.filled, 3, 0)).astype(np.uint8)
        return StereoResult(result.disparity, result.confidence, source)
    return run


_SEED_PLAIN = dict(lr_check_px=None, subpixel=False, median_px=0)
# median 3 for `window`: with the valid-only median, 5 x 5 kept clusters of confident mismatches on
# solid colours that the plane fill then trusted (synthetic Mondrian fill bad-2 7.9 % vs 1.1 %;
# Middlebury, 21 scenes: window 15.82 vs 15.68 % non-occluded bad-2, window-planefill 12.55 vs
# 12.79 % all-pixel bad-2)
register("census-box", _window_method(cost="census", census_px=5, window_px=9, median_px=3))
register("window-scanfill", _window_method(cost="census", census_px=5, window_px=9, fill=True,
                                          median_px=5))
register("ssd-wta", _window_method(cost="ssd", window_px=7, **_SEED_PLAIN))
register("ssd-wta-pruned", _window_method(cost="ssd", window_px=7, prune_delta=30.0,
                                          **_SEED_PLAIN))
for _cost in ("sad", "ssd", "zncc"):
    register(f"{_cost}-median", _window_method(cost=_cost, window_px=9, lr_check_px=None,
                                               subpixel=False, median_px=3))
register("adaptive-window", _window_method(cost="sad", aggregation="adaptive", lr_check_px=None,
                                           subpixel=False, median_px=3))


def _num_disp(min_disp: int, max_disp: int) -> int:
    n = max_disp - min_disp
    return 16 * ((n + 15) // 16)


def _sgbm(min_disp, max_disp, block=5):
    import cv2

    return cv2.StereoSGBM_create(minDisparity=int(min_disp),
                                 numDisparities=_num_disp(min_disp, max_disp), blockSize=block,
                                 P1=8 * 3 * block ** 2, P2=32 * 3 * block ** 2,
                                 disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=32, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def _from_fixed(raw: np.ndarray, min_disp: int, max_disp: int) -> StereoResult:
    disp = raw.astype(np.float32) / 16.0
    bad = (raw < 16 * min_disp) | (disp >= max_disp)
    disp[bad] = np.inf
    return StereoResult(disp, None, np.where(bad, 0, 1).astype(np.uint8))


def opencv_bm(left, right, min_disp, max_disp, block=15):
    """cv2.StereoBM on grey images (OpenCV sample settings)."""
    import cv2

    bm = cv2.StereoBM_create(numDisparities=_num_disp(min_disp, max_disp), blockSize=block)
    bm.setMinDisparity(int(min_disp))
    bm.setUniquenessRatio(10)
    bm.setSpeckleWindowSize(100)
    bm.setSpeckleRange(32)
    bm.setDisp12MaxDiff(1)
    grey = [cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) if x.ndim == 3 else x for x in (left, right)]
    return _from_fixed(bm.compute(*grey), min_disp, max_disp)


def opencv_sgbm(left, right, min_disp, max_disp, block=5):
    """cv2.StereoSGBM in 3-way mode."""
    return _from_fixed(_sgbm(min_disp, max_disp, block).compute(left, right), min_disp, max_disp)


def opencv_sgbm_wls(left, right, min_disp, max_disp, block=5, lam=8000.0, sigma=1.5):
    """SGBM left and right disparities filtered by ximgproc's WLS filter (dense output)."""
    import cv2

    left_m = _sgbm(min_disp, max_disp, block)
    right_m = cv2.ximgproc.createRightMatcher(left_m)
    dl = left_m.compute(left, right)
    dr = right_m.compute(right, left)
    wls = cv2.ximgproc.createDisparityWLSFilter(left_m)
    wls.setLambda(lam)
    wls.setSigmaColor(sigma)
    filtered = wls.filter(dl, left, disparity_map_right=dr)
    conf = wls.getConfidenceMap().astype(np.float32) / 255.0
    res = _from_fixed(filtered, min_disp, max_disp)
    return StereoResult(res.disparity, conf, res.source)


register("opencv-bm", opencv_bm)
register("opencv-sgbm", opencv_sgbm)
register("opencv-sgbm-wls", opencv_sgbm_wls)


#: The plane-fill methods start the fill's work on the views alone (segments, edge lines) beside
#: the matcher on pairs of at most this many pixels; on larger ones the matcher's peak memory
#: and the views' would add up (6 MP, 256 disparities: 1.10 GB instead of 0.94 GB), so there a
#: semi-global matcher starts them after its sweep, beside its rejection tests.
OVERLAP_MAX_PIXELS = 2**21


def _planefill(window: str):
    """A window method merged with the plane fill (:func:`workflow.core.mondrian.fill`)."""
    def run(left, right, min_disp, max_disp, **opts):
        from . import sgm_kernels  # noqa: F401  (numba without scipy.linalg: before any thread)
        from .mondrian import fill, range_top, start_views

        # the fill's segmentation and edge lines of the views run beside the matcher, on pairs
        # where the two peaks of memory fit together; on larger ones beside the semi-global
        # matcher's rejection tests, after the sweep has freed its buffers
        started = []
        if left.shape[0] * left.shape[1] <= OVERLAP_MAX_PIXELS:
            started.append(start_views(left, right))
        elif resolve(window) in SGM_BASED:
            # a pair whose rows get lined up is matched again: the views' threads finish first,
            # so that their peak and the sweep's do not add up (6 MP: 1062 -> 1016 MB)
            opts = {**opts, "after_sweep": lambda: started.append(start_views(left, right)),
                    "before_again": lambda: [f.result() for f in started[0][1:]]
                    if started else None}
        base = METHODS[window](left, right, min_disp, max_disp, **opts)
        views = started[0] if started else None
        if base.right is not None:   # matched on a right view whose rows were lined up
            right = base.right
            if views is not None:    # the left view's segments stand; the right view's not
                from .mondrian import _bgr, view_lines
                views = (views[0], views[0].submit(view_lines, _bgr(right)), views[2])
        dense, source = fill(left, right, base.disparity, base.confidence, min_disp,
                            range_top(max_disp), views=views)
        return StereoResult(dense, base.confidence, source, base.rows, base.right)
    return run


def mondrian(left, right, min_disp, max_disp):
    """Seed 004 alone: planes from matched segment edges (:mod:`workflow.core.mondrian`)."""
    from .mondrian import mondrian_disparity

    dense, source = mondrian_disparity(left, right, min_disp, max_disp - 1)
    return StereoResult(dense, None, source)


def _sgm_method(**base):
    """:func:`workflow.core.sgm.semi_global` with :class:`SgmOptions` ``base``; the keyword
    options the match stage passes are the :class:`SgmOptions` fields it shares with the window
    options (``lr_check_px``, ``uniqueness``, ``median_px``)."""
    def run(left, right, min_disp, max_disp, *, after_sweep=None, before_again=None, **opts):
        from .sgm import semi_global
        from .sgm_options import SgmOptions

        if opts.get("fill") is False:   # the semi-global matcher never fills
            opts = {k: v for k, v in opts.items() if k != "fill"}
        names = set(SgmOptions.__dataclass_fields__)
        foreign = sorted(set(opts) - names)
        if foreign:
            raise ValueError(f"the semi-global matcher has no option {', '.join(foreign)}; "
                             f"use method census-box for window options")
        o = replace(SgmOptions(**base), **opts)
        disp, conf = semi_global(left, right, int(min_disp), int(max_disp), o, after_sweep)
        rows, fixed = None, None
        if o.row_correction_px > 0:
            def again(r):
                if before_again is not None:
                    before_again()
                return semi_global(left, r, int(min_disp), int(max_disp), o)

            first = [disp, conf]
            del disp, conf                 # _lined_up frees the first match before the next
            rows, fixed, disp, conf = _lined_up(left, right, first, o.row_correction_px, again)
        return StereoResult(disp, conf, np.isfinite(disp).astype(np.uint8), rows, fixed)
    return run


#: At most this many corrections of the rows per pair: the matches on misaligned rows take up
#: part of a row offset as a column offset, so the first field measured is short of the truth
#: (by 5-20 % at 1 px, more at 3 px: docs/matching.md, "Rows that do not line up"); each later
#: round measures what is left.
ROW_ROUNDS = 3


def _lined_up(left, right, matches: list, limit_px: float, match):
    """Rows lined up where they are offset (:mod:`workflow.core.row_offsets`).

    The field is measured from the first match, ``matches = [disp, conf]`` (the list is emptied,
    so that a match again does not hold the first one's maps: 48 MB at 6 MP); while its RMS over
    the image is at least ``limit_px`` (at most :data:`ROW_ROUNDS` times) the right view is
    resampled by the fields found so far together (once, from the original view) and
    ``match(right view)`` matches again. Returns ``(rows dict or None, resampled right view or
    None, disp, conf)``.
    """
    from .row_offsets import measure, shift_rows

    disp, conf = matches
    matches.clear()
    first = measure(left, right, disp, conf)
    if first is None:
        return None, None, disp, conf
    total, fixed, field, rounds = None, None, first, 0
    while field is not None and field.rms_px >= limit_px and rounds < ROW_ROUNDS:
        total = field if total is None else total.plus(field)
        fixed = None                    # the previous resampled view, before the next one
        fixed = shift_rows(right, total)
        disp = conf = None
        disp, conf = match(fixed)
        rounds += 1
        field = measure(left, fixed, disp, conf) if rounds < ROW_ROUNDS else None
    if total is None:
        return {**first.as_dict(), "applied": False, "first_rms_px": float(first.rms_px)}, \
            None, disp, conf
    rows = {**total.as_dict(), "applied": True, "rounds": rounds,
            "first_rms_px": float(first.rms_px)}
    if field is not None:
        rows["left_rms_px"] = float(field.rms_px)
    return rows, fixed, disp, conf


#: Methods built on the semi-global matcher: they take only the options of SgmOptions.
SGM_BASED = ("sgm-census", "sgm-planefill", "window", "window-planefill")
#: The match stage's window-option keys the semi-global methods accept.
#: The keys only the semi-global methods take.
SGM_ONLY_KEYS = ("subpixel_fit", "subpixel_window_px", "subpixel_step_px", "subpixel_centre_px",
                 "row_correction_px")
SGM_KEYS = ("lr_check_px", "uniqueness", "median_px", "refine", *SGM_ONLY_KEYS)


def option_problem(method: str, options: dict) -> tuple[str, str] | None:
    """``(key, one-line message)`` for an option in ``options`` that ``method`` cannot take, or
    None. ``fill: false`` is accepted everywhere: the semi-global methods never fill."""
    if resolve(method) in SGM_BASED:
        foreign = [k for k, v in options.items()
                   if k not in SGM_KEYS and not (k == "fill" and v is False)]
        if foreign:
            return foreign[0], (f"method {method} (semi-global matching) has no option "
                                f"{foreign[0]}; it takes {', '.join(SGM_KEYS)}, or use method "
                                f"census-box")
    else:
        for k in SGM_ONLY_KEYS:
            if k in options:
                return k, (f"method {method} has no option {k}; only the semi-global methods "
                           f"({', '.join(SGM_BASED)}) take it")
    return None


register("sgm-census", _sgm_method())
register("window", METHODS["sgm-census"])
register("window-planefill", _planefill("window"))
register("sgm-planefill", _planefill("sgm-census"))
register("mondrian", mondrian)
