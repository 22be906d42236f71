"""Robust geometric fits for checking a model against measured dimensions (VDI/VDE 2634-style).

Every fit runs RANSAC on minimal samples, then least squares on the inliers (the one harness,
:func:`~.robust.ransac`), and reports how many points it used. Points are ``(N, 3)`` float
arrays in mm. Pure functions: no files, no YAML.

Quantities (ALGORITHMS.md section 6):

* sphere: probing error size = fitted minus true diameter; probing error form = range
  (max - min) of the radial residuals of the points used (:mod:`.sphere`).
* ball bar: sphere-spacing error = distance of the two fitted centres minus the true distance
  (:mod:`.sphere`).
* plane: flatness = range of the signed distances to the best-fit plane (:mod:`.plane`).
* box: three edge lengths from the visible faces (2 or 3) of an oriented box (:mod:`.box`), or
  from every face of a complete model (:mod:`.closed_box`).

Range statistics are taken after dropping the :data:`~.robust.RANGE_EXCLUDE` most extreme
fraction of the residuals, in the spirit of the guideline's allowance for excluding a small
share of outliers. Related: :mod:`workflow.core.outline` (a box's outline in the image),
:mod:`workflow.core.sampling` (surface samples, signed distances), and the board's square size
in :mod:`workflow.core.checkerboard`.
"""

from .box import BoxFit, fit_box, match_edges
from .closed_box import ClosedBoxFit, dominant_axes, fit_closed_box
from .plane import PlaneFit, fit_plane, model_up, plane_lsq, without_dominant_plane
from .robust import MAD_TO_SIGMA, RANGE_EXCLUDE, adaptive_threshold, ransac, robust_range
from .sphere import (
    BallBarFit,
    SphereFit,
    fit_ball_bar,
    fit_sphere,
    incidence_deg,
    radius_range,
    refine_sphere,
    sphere_lsq,
)

__all__ = [
    "MAD_TO_SIGMA", "RANGE_EXCLUDE", "BallBarFit", "BoxFit", "ClosedBoxFit", "PlaneFit",
    "SphereFit", "adaptive_threshold", "dominant_axes", "fit_ball_bar", "fit_box",
    "fit_closed_box", "fit_plane", "fit_sphere", "incidence_deg", "match_edges", "model_up",
    "plane_lsq", "radius_range", "ransac", "refine_sphere", "robust_range", "sphere_lsq",
    "without_dominant_plane",
]
