"""Seed 000's fuzzy filter: exactness against a per-pixel reference, denoising, edges."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from workflow.core.fuzzy import denoise, fuzzy_denoise, median_denoise, pi_membership


def reference_fuzzy(img: np.ndarray, n: int, k: int) -> np.ndarray:
    """The seed's four steps written per pixel (slow; tiny images only)."""
    r = n // 2
    pad = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REFLECT_101).astype(np.float64)
    out = np.empty_like(img)
    for y in range(img.shape[0]):
        for x in range(img.shape[1]):
            vals = np.sort(pad[y:y + n, x:x + n].ravel())            # 1. sort
            lo, hi, mean = vals[0], vals[-1], vals.mean()
            med = len(vals) // 2
            central = vals[med - k:med + k + 1]                        # 3. 2k+1 central values
            if hi == lo:
                out[y, x] = vals[med]
                continue
            memb = []
            for v in central:                                          # 2. Pi membership
                a, c = (lo, mean) if v <= mean else (mean, hi)
                t = 0.0 if c == a else (v - a) / (c - a)
                s = 2 * t * t if t <= 0.5 else 1 - 2 * (1 - t) ** 2
                memb.append((s if v <= mean else 1 - s) if c > a else 1.0)
            out[y, x] = central[int(np.argmax(memb))]                  # 4. highest membership
    return out


@pytest.mark.parametrize("n,k", [(3, 1), (3, 4), (5, 3)])
def test_matches_per_pixel_reference(n, k):
    rng = np.random.RandomState(0)
    img = rng.randint(0, 256, (14, 17)).astype(np.uint8)
    np.testing.assert_array_equal(fuzzy_denoise(img, n, k), reference_fuzzy(img, n, k))


def test_pi_membership_shape():
    x = np.array([0, 2.5, 5, 7.5, 10, 20], np.float32)
    m = pi_membership(x, np.float32(0), np.float32(5), np.float32(20))
    np.testing.assert_allclose(m[[0, 2, 5]], [0, 1, 0])   # 0 at min and max, 1 at the mean
    np.testing.assert_allclose(m[1], 0.5, atol=1e-6)      # S flank is 1/2 half way up
    assert np.all(np.diff(m[2:]) <= 0) and np.all(np.diff(m[:3]) >= 0)


def test_k0_is_the_median():
    rng = np.random.RandomState(1)
    img = rng.randint(0, 256, (40, 50)).astype(np.uint8)
    np.testing.assert_array_equal(fuzzy_denoise(img, 3, 0)[1:-1, 1:-1],
                                  cv2.medianBlur(img, 3)[1:-1, 1:-1])


def _psnr(a, ref):
    return 10 * np.log10(255.0 ** 2 / np.mean((a.astype(np.float64) - ref) ** 2))


def test_psnr_gain_on_additive_noise_against_median():
    rng = np.random.RandomState(2)
    h, w = 160, 200
    yy, xx = np.mgrid[0:h, 0:w]
    clean = 60 + 0.3 * xx + 0.2 * yy                                    # smooth ramp
    noisy = np.clip(np.rint(clean + rng.normal(0, 10, clean.shape)), 0, 255).astype(np.uint8)
    p_noisy = _psnr(noisy, clean)
    p_fuzzy = _psnr(fuzzy_denoise(noisy, 3, 1), clean)
    p_median = _psnr(median_denoise(noisy, 3), clean)
    # measured: noisy 28.2 dB, fuzzy 3x3 k=1 36.4 dB, median 3x3 35.9 dB. A 3x3 filter of
    # Gaussian noise can gain at most ~9.5 dB (the mean); demand 6 dB, and at least the median's
    # PSNR, since picking the central value nearest the mean averages better than the median
    assert p_fuzzy - p_noisy > 6.0
    assert p_fuzzy >= p_median


def test_step_edge_stays_in_place():
    rng = np.random.RandomState(3)
    h, w, x_edge = 80, 120, 60
    clean = np.where(np.arange(w) >= x_edge, 180.0, 70.0)[None, :].repeat(h, 0)
    noisy = np.clip(np.rint(clean + rng.normal(0, 8, clean.shape)), 0, 255).astype(np.uint8)
    out = fuzzy_denoise(noisy, 5, 2).astype(np.float64)
    # sub-pixel position of the mid-level crossing in each row, from the row profile
    mid = 125.0
    crossings = []
    for row in out:
        i = int(np.argmax(row >= mid))
        crossings.append(i - 1 + (mid - row[i - 1]) / (row[i] - row[i - 1]))
    # the true crossing lies half way between columns 59 and 60 (59.5); an edge-keeping filter
    # leaves it within 0.5 px on average and never blurs the step wider than the window
    assert abs(np.mean(crossings) - (x_edge - 0.5)) < 0.5
    assert np.all(out[:, :x_edge - 3] < mid) and np.all(out[:, x_edge + 2:] > mid)
    # and keeps it sharp: on average at most 1 column per row lies in the 20-80 % transition
    # band (a 5x5 box filter spreads the step over ~3-4 columns)
    transition = (out > 70 + 0.2 * 110) & (out < 70 + 0.8 * 110)
    assert transition.sum(axis=1).mean() <= 1.0


def test_colour_is_filtered_per_channel():
    rng = np.random.RandomState(4)
    img = rng.randint(0, 256, (20, 24, 3)).astype(np.uint8)
    out = fuzzy_denoise(img, 3, 1)
    assert out.shape == img.shape and out.dtype == np.uint8
    for c in range(3):  # each channel alone is the seed's filter of that channel
        np.testing.assert_array_equal(out[:, :, c], reference_fuzzy(np.ascontiguousarray(img[:, :, c]), 3, 1))


@pytest.mark.parametrize("n,k", [(4, 1), (1, 0), (3, 5), (3, -1)])
def test_bad_parameters(n, k):
    with pytest.raises(ValueError):
        fuzzy_denoise(np.zeros((8, 8), np.uint8), n, k)


def test_denoise_dispatch():
    img = np.random.RandomState(5).randint(0, 256, (10, 10)).astype(np.uint8)
    assert denoise(img, "none") is img
    np.testing.assert_array_equal(denoise(img, "median", 3), cv2.medianBlur(img, 3))
    with pytest.raises(ValueError):
        denoise(img, "gauss")


def test_denoise_stage_writes_filtered_pairs(tmp_path):
    import logging
    from types import SimpleNamespace

    from workflow.io.images import read_image, write_image
    from workflow.stages.base import StageContext
    from workflow.stages.denoise import SPEC

    rect = tmp_path / "rectify" / "cap1"
    rect.mkdir(parents=True)
    rng = np.random.RandomState(6)
    imgs = {v: rng.randint(0, 256, (30, 40, 3)).astype(np.uint8) for v in ("left", "right")}
    for v, im in imgs.items():
        write_image(rect / f"{v}.png", im)
    project = SimpleNamespace(captures=(SimpleNamespace(name="cap1"),))
    ctx = StageContext(spec=SPEC, project=project, params=SPEC.params(), inputs={
        "rectify": tmp_path / "rectify"}, out=tmp_path / "out", log=logging.getLogger("t"),
        quiet=True)
    ctx.out.mkdir()
    SPEC.run(ctx)
    for v, im in imgs.items():
        out = read_image(ctx.out / "cap1" / f"{v}.png")
        # the stage's defaults are the seed's 3 x 3 window with k = 1 (docs/denoise.md), per
        # channel: compare with the per-pixel reference, not with the filter the stage calls
        for c in range(3):
            np.testing.assert_array_equal(out[:, :, c], reference_fuzzy(np.ascontiguousarray(im[:, :, c]), 3, 1))
