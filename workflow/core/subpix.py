"""Sub-pixel offset of a cost minimum from the costs at the winner and its two neighbours.

Pure numpy on arrays of costs ``cm, c0, cp`` (disparity ``d - 1, d, d + 1``); the fits of
:func:`workflow.core.sgm.subpixel` (docs/matching.md, "Sub-pixel fit of the semi-global
matcher"). Every fit returns an offset clipped to ``[-0.5, 0.5]`` px where the three costs
bend upwards (:func:`valid`), 0 elsewhere.

- ``parabola``: the vertex of the parabola through the three costs; exact for a quadratic
  (SSD-like) cost, pulled towards whole pixels on an L1-like one (a census Hamming cost).
- ``equiangular``: the crossing of two lines of equal and opposite slope, the steeper one through
  the winner and the higher neighbour (Shimizu & Okutomi's equiangular line fitting); exact for a
  V-shaped (SAD-like) cost.

The bias correction of the parabola by the inverse of its locking curve on a V-shaped cost (on
an exact V the parabola gives ``p = s / (2 (1 - |s|))`` for a true offset ``s``, so ``s = 2 p /
(1 + 2 |p|)``) is the equiangular fit itself: substituting the parabola's ``p`` gives
``(cm - cp) / (2 (max(cm, cp) - c0))`` for any three costs, so it is not a fit of its own.
"""

from __future__ import annotations

import numpy as np

#: The fits :func:`offset` knows.
FITS = ("parabola", "equiangular")


def valid(cm: np.ndarray, c0: np.ndarray, cp: np.ndarray) -> np.ndarray:
    """Where the three costs are finite and bend upwards (``cm + cp - 2 c0 > 0``)."""
    with np.errstate(invalid="ignore"):       # inf - inf where a cost has no partner
        return (np.isfinite(cm) & np.isfinite(cp) & np.isfinite(c0)
                & (cm + cp - 2 * c0 > 0))


def offset(cm: np.ndarray, c0: np.ndarray, cp: np.ndarray, fit: str = "parabola") -> np.ndarray:
    """Offset (px, float32, in ``[-0.5, 0.5]``) of the minimum from the winner; 0 where the costs
    are not :func:`valid`."""
    ok = valid(cm, c0, cp)
    one = np.float32(1)
    cm = np.where(ok, cm, one)
    cp = np.where(ok, cp, one)
    c0 = np.where(ok, c0, 0)
    if fit == "parabola":
        den = 2 * (cm + cp - 2 * c0)
    elif fit == "equiangular":
        # the line through the winner and the higher neighbour sets the slope; its mirror image
        # through the lower neighbour crosses it at the minimum
        den = 2 * (np.maximum(cm, cp) - c0)
    else:
        raise ValueError(f"unknown sub-pixel fit {fit!r}; one of {', '.join(FITS)}")
    off = np.clip((cm - cp) / np.where(ok, den, 1), -0.5, 0.5)
    return np.where(ok, off, 0).astype(np.float32)
