"""The one RANSAC harness (workflow/core/fit/robust.py) against synthetic truth."""

import numpy as np
import pytest

from workflow.core.fit import fit_plane, fit_sphere
from workflow.core.fit.plane import PlaneModel
from workflow.core.fit.robust import MAD_TO_SIGMA, ransac


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _plane_with_outliers(normal, offset, n_in=7000, n_out=3000, noise=0.1, seed=0):
    """Points on the plane ``normal . x = offset`` (200 x 200 mm patch, Gaussian noise along
    the normal) and 30 % outliers uniform in the 200 mm cube around it."""
    rng = np.random.default_rng(seed)
    t1 = _unit(np.cross(normal, [1.0, 0, 0]))
    t2 = np.cross(normal, t1)
    uv = rng.uniform(-100, 100, (n_in, 2))
    centre = offset * normal
    inl = centre + uv[:, :1] * t1 + uv[:, 1:] * t2 + rng.normal(0, noise, (n_in, 1)) * normal
    out = centre + rng.uniform(-100, 100, (n_out, 3))
    return np.r_[inl, out], n_in


def test_mad_to_sigma_is_the_normal_quantile():
    from scipy.stats import norm

    # sigma / MAD of a normal distribution is 1 / Phi^-1(3/4) = 1.482602...; 4 digits are kept
    assert MAD_TO_SIGMA == pytest.approx(1 / norm.ppf(0.75), abs=1e-4)


def test_plane_with_30_percent_outliers():
    normal, offset = _unit([0.3, -0.5, 0.81]), 600.0
    pts, n_in = _plane_with_outliers(normal, offset)
    found = ransac(pts, PlaneModel(), 0.5, iterations=300, seed=0)
    n, d = found.model
    if n @ normal < 0:
        n, d = -n, -d
    # least squares on 7000 points with 0.1 mm noise over a 200 mm patch (coordinate std 58 mm):
    # the normal is good to 0.1 / (sqrt(7000) x 58) rad = 0.0012 deg, the offset to 0.0012 mm;
    # the ~15 outliers inside the 0.5 mm band add less. 0.01 deg and 0.01 mm are > 8 x that.
    assert np.degrees(np.arccos(min(n @ normal, 1.0))) < 0.01
    assert abs(d - offset) < 0.01
    # the band (0.5 mm = 5 sigma) keeps every inlier; outliers in it: 3000 x 1 / 200 = 15
    # expected (Poisson sd ~4), so at most 40
    assert found.inliers[:n_in].all()
    assert found.inliers[n_in:].sum() < 40
    # the public fit runs the same harness: the same plane
    fit = fit_plane(pts, 0.5)
    assert np.allclose(abs(fit.normal @ n), 1.0) and fit.points_used == found.inliers.sum()


def test_sphere_of_known_radius_with_30_percent_outliers():
    rng = np.random.default_rng(1)
    centre, radius = np.array([20.0, -10.0, 500.0]), 25.0
    dirs = rng.normal(size=(3500, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    on = centre + dirs * (radius + rng.normal(0, 0.05, (3500, 1)))
    out = centre + rng.uniform(-50, 50, (1500, 3))
    fit = fit_sphere(np.r_[on, out], 0.5)
    # 3500 points, 0.05 mm radial noise: radius and centre good to 0.05 / sqrt(3500) ~ 0.001 mm;
    # the ~12 outliers in the 1 mm shell (1500 x 4 pi r^2 x 1 mm / 100^3 mm^3) shift it by
    # less than 0.5 mm x 12 / 3500 = 0.002 mm; 0.01 mm is 3 x their sum
    assert fit.radius == pytest.approx(radius, abs=0.01)
    assert np.linalg.norm(fit.centre - centre) < 0.01
    assert fit.inliers[:3500].all() and fit.inliers[3500:].sum() < 40


class _PointModel:
    """The simplest model: a point (sample of 1), its inliers a ball around it."""

    sample_size = 1
    score_chunk = 16

    def propose(self, pts, rng, iterations):
        return (pts[rng.integers(0, len(pts), iterations)],)

    def distances(self, pts, hypotheses):
        return np.linalg.norm(pts[None] - hypotheses[0][:, None], axis=2)

    def residuals(self, pts, model):
        return np.linalg.norm(pts - model[0], axis=1)

    def refit(self, pts, model):
        return (pts.mean(axis=0),)


def test_harness_takes_any_model_and_refuses_too_few_points():
    rng = np.random.default_rng(2)
    truth = np.array([5.0, 5.0, 5.0])
    pts = np.r_[truth + rng.normal(0, 0.2, (700, 3)), rng.uniform(-100, 100, (300, 3))]
    found = ransac(pts, _PointModel(), 1.0, iterations=50, seed=0, adapt=False)
    # the mean of the ~700 cluster points within 1 mm (5 sigma in 3D: all but none): its
    # standard error is 0.2 / sqrt(700) = 0.008 mm per axis; 0.05 mm
    assert np.linalg.norm(found.model[0] - truth) < 0.05
    assert found.threshold_mm == 1.0 and 690 <= found.inliers.sum() <= 705
    assert ransac(pts[:2], PlaneModel(), 1.0, iterations=10) is None
    assert ransac(pts, PlaneModel(), 1.0, iterations=10, min_points=len(pts) + 1) is None
