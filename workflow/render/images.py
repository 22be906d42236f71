"""2D report figures (matplotlib, Agg backend): rectified pair with epipolar lines, scalar maps
with colour bars, object regions drawn on the left image."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_bytes

_DPI = 100


def _figure(width_px: int, height_px: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(width_px / _DPI, height_px / _DPI), dpi=_DPI)


def _save(plt, fig, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight", pad_inches=0.08,
                facecolor="white", metadata={"Software": None})
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _rgb(bgr: np.ndarray) -> np.ndarray:
    return bgr[..., ::-1] if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, axis=2)


def epipolar_pair(left_bgr: np.ndarray, right_bgr: np.ndarray, path: str | Path, *,
                  n_lines: int = 14, title: str = "") -> Path:
    """Rectified left and right image side by side with horizontal epipolar lines.

    In a good rectification every feature lies on the same line in both images.
    """
    h, w = left_bgr.shape[:2]
    pair = np.concatenate([_rgb(left_bgr), _rgb(right_bgr)], axis=1)
    width = min(1400, 2 * w)
    plt, fig = _figure(width, int(width * h / (2 * w)) + 40)
    ax = fig.add_axes([0, 0, 1, 0.94])
    ax.imshow(pair, interpolation="antialiased")
    colours = plt.get_cmap("tab10")(np.arange(n_lines) % 10)
    for y, c in zip(np.linspace(0.04 * h, 0.96 * h, n_lines), colours):
        ax.axhline(y, color=c, lw=0.9, alpha=0.9)
    ax.axvline(w - 0.5, color="white", lw=2)
    ax.set_axis_off()
    ax.text(0.01, 0.99, "left", transform=ax.transAxes, va="top", color="white", fontsize=12,
            bbox=dict(fc="black", alpha=0.5, lw=0))
    ax.text(0.51, 0.99, "right", transform=ax.transAxes, va="top", color="white", fontsize=12,
            bbox=dict(fc="black", alpha=0.5, lw=0))
    if title:
        fig.suptitle(title, fontsize=13, y=0.995)
    return _save(plt, fig, path)


def scalar_map(data: np.ndarray, path: str | Path, *, title: str, label: str,
               cmap: str = "turbo", vmin: float | None = None, vmax: float | None = None,
               width_px: int = 760, show_valid: bool = True) -> Path:
    """A float image with a labelled colour bar; non-finite pixels are drawn grey (their share
    is printed with ``show_valid``)."""
    d = np.asarray(data, dtype=np.float64)
    finite = d[np.isfinite(d)]
    if vmin is None or vmax is None:
        lo, hi = np.quantile(finite, [0.01, 0.99]) if finite.size else (0.0, 1.0)
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    h, w = d.shape
    plt, fig = _figure(width_px, int(width_px * h / w * 0.92) + 60)
    ax = fig.add_axes([0.0, 0.0, 0.86, 0.92])
    cm = plt.get_cmap(cmap).with_extremes(bad="#b0b0b0")
    im = ax.imshow(np.where(np.isfinite(d), d, np.nan), cmap=cm, vmin=vmin, vmax=vmax,
                   interpolation="nearest")
    ax.set_axis_off()
    ax.set_title(title, fontsize=12)
    cax = fig.add_axes([0.88, 0.08, 0.03, 0.76])
    bar = fig.colorbar(im, cax=cax)
    bar.set_label(label, fontsize=11)
    share = 100.0 * finite.size / d.size
    if show_valid:
        ax.text(0.01, 0.01, f"valid {share:.1f} % (grey: none)", transform=ax.transAxes,
                fontsize=9, color="white", bbox=dict(fc="black", alpha=0.5, lw=0))
    return _save(plt, fig, path)


def regions_overlay(left_bgr: np.ndarray, regions: list[tuple[str, np.ndarray]],
                    path: str | Path, *, title: str = "", width_px: int = 760) -> Path:
    """The left image with each object's region outlined and named.

    ``regions``: (name, (K, 2) polygon in pixels) pairs; a polygon may be empty (not drawn).
    """
    h, w = left_bgr.shape[:2]
    plt, fig = _figure(width_px, int(width_px * h / w) + 40)
    ax = fig.add_axes([0, 0, 1, 0.94])
    ax.imshow(_rgb(left_bgr))
    colours = plt.get_cmap("tab10")
    for k, (name, poly) in enumerate(regions):
        poly = np.asarray(poly, dtype=float).reshape(-1, 2)
        if len(poly) == 0:
            continue
        c = colours(k % 10)
        closed = np.vstack([poly, poly[:1]]) if len(poly) > 2 else poly
        ax.plot(closed[:, 0], closed[:, 1], color=c, lw=2,
                marker="o" if len(poly) <= 2 else None)
        # regions: name above the top-left; picked point pairs: below the lower point
        below = len(poly) <= 2
        ax.text(poly[:, 0].min(), poly[:, 1].max() + 6 if below else poly[:, 1].min() - 4, name,
                color="white", fontsize=10, va="top" if below else "bottom",
                bbox=dict(fc=c, alpha=0.85, lw=0))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=13, y=0.995)
    return _save(plt, fig, path)
