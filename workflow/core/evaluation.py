"""Disparity accuracy against ground truth, Middlebury style.

``bad-t`` is the percentage of evaluated pixels whose estimate is off by more than ``t`` px; a
missing estimate (non-finite) counts as bad. Average error and RMS are over the evaluated pixels
that have an estimate; density is the share of evaluated pixels with an estimate.
"""

from __future__ import annotations

import numpy as np

#: Error thresholds (px) of the bad-t columns.
BAD_THRESHOLDS_PX = (0.5, 1.0, 2.0, 4.0)


def disparity_errors(disparity: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """bad-0.5/1/2/4 (%), avg error and RMS (px) and density (%) over ``mask``.

    Parameters
    ----------
    disparity : (H, W) float estimate, non-finite = no estimate.
    gt : (H, W) float ground truth.
    mask : (H, W) bool pixels to evaluate (must have finite GT).
    """
    est = disparity[mask].astype(np.float64)
    ref = gt[mask].astype(np.float64)
    have = np.isfinite(est)
    err = np.abs(np.where(have, est, 0) - ref)
    n = max(int(mask.sum()), 1)
    out = {f"bad{t:g}": 100.0 * float(np.sum(~have | (err > t))) / n for t in BAD_THRESHOLDS_PX}
    e = err[have]
    out["avgerr"] = float(e.mean()) if e.size else float("nan")
    out["rms"] = float(np.sqrt(np.mean(e * e))) if e.size else float("nan")
    out["density"] = 100.0 * float(have.sum()) / n
    return out
