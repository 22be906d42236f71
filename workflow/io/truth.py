"""The exact rectified disparity of a synthetic capture, from the synth stage's ``truth/``.

:func:`read_truth_disparity` and :func:`read_truth_depth` (fuse's ``depth_source: truth``)
read ``<synth>/<cap>/truth/depth_left.pfm`` and ``rig_true.yaml`` (K1, D1) and convert them with :mod:`workflow.core.truth` into the rectified
left frame of ``stereo.yaml``'s geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.camera import RectifiedGeometry


def _read_truth(truth_dir: Path):
    """``(raw depth, K1, D1)`` of ``truth_dir`` (depth_left.pfm, rig_true.yaml), or None when
    it holds no rendered depth (not a synthetic capture)."""
    from .filestorage import read_storage
    from .images import read_pfm

    depth, rig = Path(truth_dir) / "depth_left.pfm", Path(truth_dir) / "rig_true.yaml"
    if not depth.is_file() or not rig.is_file():
        return None
    with read_storage(rig, what="true rig", fix_missing="rerun the synth stage",
                      fix_key="rerun the synth stage") as (_, node):
        K1, D1 = node("K1").mat(), node("D1").mat()
    return read_pfm(depth), K1, D1


def read_truth_depth(truth_dir: Path, geometry: RectifiedGeometry) -> np.ndarray | None:
    """Exact Z (mm, NaN = no surface) in the rectified left view; None when ``truth_dir`` holds
    no rendered depth (not a synthetic capture)."""
    from ..core.truth import rectified_truth_depth

    truth = _read_truth(truth_dir)
    return None if truth is None else rectified_truth_depth(*truth, geometry)


def read_truth_disparity(truth_dir: Path, geometry: RectifiedGeometry) -> np.ndarray | None:
    """Exact disparity (float32, inf = none) in the rectified left view; None when
    ``truth_dir`` holds no rendered depth (not a synthetic capture)."""
    from ..core.truth import rectified_truth_disparity

    truth = _read_truth(truth_dir)
    return None if truth is None else rectified_truth_disparity(*truth, geometry)


def score_capture(synth: Path | None, cap: str, geometry: RectifiedGeometry,
                  disparity: np.ndarray, out_dir: Path) -> dict | None:
    """Scores of ``disparity`` against the exact truth of synthetic capture ``cap``
    (:func:`workflow.core.truth.truth_scores`); writes ``out_dir/truth_error.pfm`` (estimate -
    truth, NaN without truth, +inf without an estimate) for the report. None (nothing written)
    without a synth stage or without truth for this capture."""
    from ..core.truth import signed_error, truth_scores
    from .images import write_pfm

    if synth is None:
        return None
    truth = read_truth_disparity(Path(synth) / cap / "truth", geometry)
    if truth is None or truth.shape != disparity.shape:
        return None
    write_pfm(Path(out_dir) / "truth_error.pfm", signed_error(disparity, truth))
    return truth_scores(disparity, truth)
