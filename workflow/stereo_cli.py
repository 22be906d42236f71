"""``workflow stereo LEFT RIGHT --max-disparity N [...] --out OUT.pfm``: disparity of a pair.

The output follows the Middlebury convention: float32 PFM (little-endian, rows bottom to top),
``inf`` where there is no estimate, left pixel ``x`` matches right pixel ``x - d``. The search
range is ``min <= d < max``. ``--confidence`` writes the per-pixel confidence as an 8-bit PNG
(0..255 for 0..1).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .errors import InputError

HELP = "disparity of a rectified pair (Middlebury PFM, inf = no estimate)"


def check_pair(left: np.ndarray, right: np.ndarray, min_disp: int, max_disp: int,
               left_path=None, right_path=None) -> None:
    """One-line :class:`InputError` for a pair or a disparity range that cannot be matched."""
    if left.shape[:2] != right.shape[:2]:
        raise InputError(f"left and right images differ in size ({left.shape[1]}x{left.shape[0]} "
                         f"vs {right.shape[1]}x{right.shape[0]})", path=right_path,
                         fix="give both views of one rectified pair (rectify them first)")
    if max_disp <= min_disp:
        raise InputError(f"maximum disparity {max_disp} is not above the minimum {min_disp}",
                         key="--max-disparity", fix="give a maximum larger than the minimum")
    width = left.shape[1]
    if max_disp - min_disp > width:
        raise InputError(f"disparity range {min_disp}..{max_disp} ({max_disp - min_disp} px) is "
                         f"wider than the image ({width} px)", path=left_path,
                         key="--max-disparity", fix=f"use a range of at most {width} px")


def method_function(name: str):
    """The stereo method ``name`` from :mod:`workflow.stereo_methods` (InputError if unknown)."""
    import difflib

    from .stereo_methods import METHODS

    if name not in METHODS:
        close = difflib.get_close_matches(name, list(METHODS), n=1)
        hint = f"did you mean '{close[0]}'?" if close else "choose one of " + ", ".join(METHODS)
        raise InputError(f"unknown method {name!r}", key="--method", fix=hint)
    return METHODS[name]


def add_arguments(parser) -> None:
    from .stereo_methods import DEFAULT_METHOD

    parser.add_argument("left", help="left rectified image")
    parser.add_argument("right", help="right rectified image")
    parser.add_argument("--max-disparity", type=int, required=True, metavar="N",
                        help="search disparities below N px")
    parser.add_argument("--min-disparity", type=int, default=0, metavar="M",
                        help="smallest disparity searched, px (default 0)")
    parser.add_argument("--method", default=DEFAULT_METHOD,
                        help=f"stereo method (default {DEFAULT_METHOD}); see docs/matching.md")
    parser.add_argument("--out", required=True, metavar="OUT.pfm", help="disparity PFM to write")
    parser.add_argument("--confidence", metavar="CONF.png", help="also write the confidence")


def run(args) -> int:
    from .io.images import read_image, write_image, write_pfm

    fn = method_function(args.method)
    left = read_image(args.left)
    right = read_image(args.right)
    check_pair(left, right, args.min_disparity, args.max_disparity, args.left, args.right)
    t0 = time.perf_counter()
    result = fn(left, right, args.min_disparity, args.max_disparity)
    seconds = time.perf_counter() - t0
    write_pfm(args.out, result.disparity)
    if args.confidence:
        conf = result.confidence if result.confidence is not None else \
            np.isfinite(result.disparity).astype(np.float32)
        write_image(args.confidence, np.round(255 * np.clip(conf, 0, 1)).astype(np.uint8))
    density = 100.0 * float(np.isfinite(result.disparity).mean())
    print(f"{Path(args.out)}: {left.shape[1]}x{left.shape[0]}, disparities "
          f"{args.min_disparity}..{args.max_disparity}, method {args.method}, "
          f"density {density:.1f} %, {seconds:.2f} s")
    return 0
