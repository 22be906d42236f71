"""Stage ``denoise``: filter every rectified pair (seed 000's fuzzy filter, a median, or nothing).

Inputs: ``rectify`` (``<cap>/left.png``, ``<cap>/right.png``).
Outputs per capture ``<cap>/``: ``left.png``, ``right.png`` (same size and type as the input).

Parameters
----------
method : ``fuzzy`` (seed 000: Pi-membership pick among the 2k+1 central sorted values of each
    n x n window), ``median`` or ``none`` (copy).
window_px : window side n (odd, px).
k : fuzzy filter: values kept on each side of the median (0 = median; at most (n^2 - 1) / 2).
"""

from __future__ import annotations

from ..core.fuzzy import DenoiseOptions
from .base import StageSpec


def run(ctx) -> None:
    from ..core.fuzzy import denoise
    from ..io.images import read_image, write_image

    p = ctx.params
    src = ctx.input("rectify")
    for cap in ctx.progress(ctx.project.captures, desc="denoise"):
        out = ctx.out / cap.name
        out.mkdir(parents=True, exist_ok=True)
        for view in ("left", "right"):
            img = read_image(src / cap.name / f"{view}.png")
            write_image(out / f"{view}.png", denoise(img, p.method, p.window_px, p.k))
    ctx.metric("method", p.method)


SPEC = StageSpec(
    name="denoise",
    run=run,
    params=DenoiseOptions,
    inputs=("rectify",),
    libraries=("numpy", "numba", "opencv-contrib-python-headless"),
    description="denoise rectified pairs (seed 000 fuzzy filter, median or none)",
)
