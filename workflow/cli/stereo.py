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

from ..core.errors import InputError, did_you_mean
from ..io.images import check_pair

HELP = "disparity of a rectified pair (Middlebury PFM, inf = no estimate)"


def method_function(name: str):
    """The stereo method ``name`` from :mod:`workflow.core.stereo_methods` (InputError if unknown).

    An old name (:data:`~workflow.core.stereo_methods.ALIASES`) gives the method it now names.
    """
    from ..core.stereo_methods import ALIASES, METHODS, resolve

    if resolve(name) not in METHODS:
        # old names are suggested as the method they now name
        close = did_you_mean(name, list(METHODS) + list(ALIASES), listing="choose one of ")
        for old in ALIASES:
            close = close.replace(f"'{old}'", f"'{resolve(old)}'")
        if close.startswith("choose one of "):
            close = "choose one of " + ", ".join(METHODS)
        raise InputError(f"unknown method {name!r}", key="--method", fix=close)
    return METHODS[resolve(name)]


def method_help(default: str, more: str = "") -> str:
    """``--method`` help: the default, every method, the old names still accepted."""
    from ..core.stereo_methods import METHODS, aliases_text

    return (f"stereo method (default {default}){more}: {', '.join(METHODS)}; old names still "
            f"accepted: {aliases_text()}; see docs/matching.md")


def add_arguments(parser) -> None:
    from ..core.stereo_methods import DEFAULT_METHOD

    parser.add_argument("left", help="left rectified image")
    parser.add_argument("right", help="right rectified image")
    parser.add_argument("--max-disparity", type=int, required=True, metavar="N",
                        help="search disparities below N px")
    parser.add_argument("--min-disparity", type=int, default=0, metavar="M",
                        help="smallest disparity searched, px (default 0)")
    parser.add_argument("--method", default=DEFAULT_METHOD, help=method_help(DEFAULT_METHOD))
    parser.add_argument("--out", required=True, metavar="OUT.pfm", help="disparity PFM to write")
    parser.add_argument("--confidence", metavar="CONF.png", help="also write the confidence")


#: what ``--confidence`` may be written as (8-bit, lossless)
CONFIDENCE_SUFFIXES = (".png", ".pgm", ".tif", ".tiff", ".bmp")


def check_output(path: str, key: str, suffixes: tuple) -> Path:
    """Refuse before any work an output path with the wrong suffix, that is a folder, or whose
    folder cannot be written (one-line :class:`InputError`)."""
    import os

    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise InputError(f"must end with {' or '.join(suffixes)} (got {out.name!r})",
                         path=str(out), key=key, fix=f"name the file e.g. {out.stem or 'out'}"
                         f"{suffixes[0]}")
    if out.is_dir():
        raise InputError("is a folder", path=str(out), key=key, fix="give a file path")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("the folder does not exist", path=str(parent), key=key,
                         fix="create it first or give another path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError("cannot write into this folder (permission denied or read-only)",
                         path=str(parent), key=key, fix="give a path in a folder you can write")
    return out


def _import_numba_without_yaml() -> None:
    """numba imports yaml only to read a ``.numba_config.yaml`` in the working folder; where
    there is none, a semi-global method's command (which reads no YAML) starts without it
    (numba itself is imported by :mod:`workflow.core.sgm_kernels`, without scipy)."""
    import os
    import sys

    if "yaml" in sys.modules or "numba" in sys.modules or os.path.isfile(".numba_config.yaml"):
        return
    sys.modules["yaml"] = None                  # "import yaml" raises ImportError
    try:
        from ..core import sgm_kernels  # noqa: F401
    finally:
        if "yaml" in sys.modules and sys.modules["yaml"] is None:
            del sys.modules["yaml"]


def run(args) -> int:
    from ..core.stereo_methods import SGM_BASED, resolve
    from ..io.images import read_image, write_image, write_pfm

    check_output(args.out, "--out", (".pfm",))
    if resolve(args.method) in SGM_BASED:
        _import_numba_without_yaml()
    if args.confidence:
        check_output(args.confidence, "--confidence", CONFIDENCE_SUFFIXES)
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
          f"{args.min_disparity}..{args.max_disparity}, method {resolve(args.method)}, "
          f"density {density:.1f} %, {seconds:.2f} s")
    if result.rows is not None and result.rows["applied"]:
        print(f"note: the rows of the pair are offset by {result.rows['first_rms_px']:.2f} px "
              "RMS (the rectification is a little off); matched on a right view lined up by "
              "the measured field (docs/matching.md, Rows that do not line up)")
    return 0
