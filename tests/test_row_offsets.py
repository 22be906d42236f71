"""Rows that do not line up (workflow.core.row_offsets): the field measured on synthetic pairs
with an exact, known row offset, and the semi-global methods matching on the lined-up view."""

from __future__ import annotations

import json

import numpy as np
import pytest

from workflow.core.row_offsets import RowField, measure, shift_rows
from workflow.core.stereo_methods import METHODS

H, W, D = 150, 220, 12.0
#: the known field: (a, b, c) of dy = a + b (x - w/2) / w + c (y - h/2) / h, px
FIELD = (0.6, 0.3, -0.2)


def _texture(x, y, seed=3, waves=60, amplitude=107.5):
    """A band-limited texture known at any real position: a sum of sinusoids (periods 8-40 px),
    127.5 +- ``amplitude`` grey levels, so a sub-pixel shift of it is exact. Two thirds of the waves are stripes
    within 15 deg of the rows (wood grain, shelves, blinds): along them a row offset reads as a
    column offset of up to four times its size, which is what makes offset rows cost matches; the
    others run in any direction."""
    rng = np.random.default_rng(seed)
    t = np.zeros(np.broadcast(x, y).shape)
    for i in range(waves):
        period, phase = rng.uniform(8, 40), rng.uniform(0, 2 * np.pi)
        angle = rng.uniform(0, np.pi) if i % 3 == 0 else \
            np.pi / 2 + rng.uniform(-1, 1) * np.deg2rad(15)
        kx, ky = 2 * np.pi * np.cos(angle) / period, 2 * np.pi * np.sin(angle) / period
        t += np.cos(kx * x + ky * y + phase)
    return 127.5 + amplitude * t / np.abs(t).max()


def _pair(field=FIELD, noise=1.0, seed=0, amplitude=107.5):
    """A fronto-parallel textured plane at disparity ``D``: left pixel (x, y) shows T(x, y); the
    right view shows at (x_r, y + dy(x_r, y)) what the left shows at (x_r + D, y)."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    a, b, c = field
    dy = a + b * (xx - W / 2) / W + c * (yy - H / 2) / H
    rng = np.random.default_rng(seed)
    left = _texture(xx, yy, amplitude=amplitude) + rng.normal(0, noise, (H, W))
    right = _texture(xx + D, yy - dy, amplitude=amplitude) + rng.normal(0, noise, (H, W))
    grey = [np.clip(np.round(v), 0, 255).astype(np.uint8) for v in (left, right)]
    return grey[0], grey[1], np.full((H, W), D, np.float32)


def _bad2(disp, truth):
    """% of pixels (those whose partner is inside the right view) off by > 2 px, missing = bad."""
    m = np.zeros(truth.shape, bool)
    m[:, int(D) + 2:] = True
    with np.errstate(invalid="ignore"):
        return 100.0 * float((m & ~(np.abs(disp - truth) <= 2)).sum()) / m.sum()


def test_field_from_the_exact_disparity():
    left, right, truth = _pair()
    f = measure(left, right, truth, None)
    assert f is not None and f.blocks >= 100
    # 0.03 px: the cubic sampling of a texture with periods down to 5 px and 1 grey level of
    # noise per view; the fit's coefficients came out within 0.01 px here
    assert np.allclose(f.coef, FIELD, atol=0.03), f.coef
    assert f.rms_px == pytest.approx(np.sqrt(0.6 ** 2 + (0.3 ** 2 + 0.2 ** 2) / 12), abs=0.03)


def test_no_offset_reads_near_zero():
    left, right, truth = _pair(field=(0.0, 0.0, 0.0))
    f = measure(left, right, truth, None)
    # well under the methods' 0.15 px limit, so an aligned pair is matched once, as before
    assert f is not None and f.rms_px < 0.03, f.coef


#: a weak texture (+-15 grey levels, camera noise 1) offset by a whole pixel and more: where
#: offset rows cost matches (on strong texture the semi-global paths hold them)
WEAK = {"field": (1.0, 0.3, -0.2), "amplitude": 15.0}


def test_matcher_finds_the_field_from_its_own_matches():
    left, right, truth = _pair()
    on = METHODS["window"](left, right, 0, 32)
    assert on.rows["applied"]
    # the first match takes up part of the offset as column errors; the correction stops once
    # what is left reads below the 0.15 px limit, so each coefficient is within 0.1 px
    # (measured: 0.04, 0.02, 0.02)
    assert on.rows.get("left_rms_px", 0) < 0.15, on.rows
    assert np.allclose(on.rows["coef_px"], FIELD, atol=0.1), on.rows


def test_rows_offset_by_three_pixels_are_lined_up():
    left, right, truth = _pair(field=(3.0, 0.3, -0.2))
    off = METHODS["window"](left, right, 0, 32, row_correction_px=0)
    on = METHODS["window"](left, right, 0, 32)
    # the search reaches 4 px: the first round finds 2.8 px, the second what is left; the field
    # within 0.1 px per coefficient, as for 0.6 px (measured 0.02, 0.004, 0.002)
    assert on.rows["applied"] and on.rows["rounds"] >= 2, on.rows
    assert np.allclose(on.rows["coef_px"], (3.0, 0.3, -0.2), atol=0.1), on.rows
    # without the correction a quarter of the pixels is off by more than 2 px (measured 24.8 %),
    # lined up about 1 %, as the aligned pair (0.82 %)
    assert _bad2(off.disparity, truth) > 10.0
    assert _bad2(on.disparity, truth) < 2.0


def test_matcher_lines_up_offset_rows():
    left, right, truth = _pair(**WEAK)
    off = METHODS["window"](left, right, 0, 32, row_correction_px=0)
    on = METHODS["window"](left, right, 0, 32)
    assert off.rows is None and on.rows["applied"]
    aligned = METHODS["window"](*_pair(field=(0.0, 0.0, 0.0), amplitude=15.0)[:2], 0, 32)
    b_off, b_on, b_aligned = (_bad2(r.disparity, truth) for r in (off, on, aligned))
    # lined up, the offset pair matches within a point of the aligned one (on this weak texture
    # the field's slopes are measured to about 0.3 px from 40-odd blocks, so part of the offset
    # stays; measured 6.71 against 5.99 %) and clearly better than without the correction
    assert b_on <= b_aligned + 1.0, (b_on, b_aligned)
    assert b_off > b_on + 2.0, (b_off, b_on)


def test_aligned_pair_is_matched_once_and_unchanged():
    left, right, truth = _pair(field=(0.0, 0.0, 0.0))
    on = METHODS["window"](left, right, 0, 32)
    off = METHODS["window"](left, right, 0, 32, row_correction_px=0)
    assert on.rows is not None and not on.rows["applied"] and on.right is None
    assert np.array_equal(on.disparity, off.disparity, equal_nan=True)


def test_plane_fill_works_on_the_lined_up_view():
    left, right, truth = _pair()
    res = METHODS["window-planefill"](left, right, 0, 32)
    assert res.rows["applied"] and res.right is not None
    assert np.isfinite(res.disparity).all()
    # the fill of a textured plane keeps the lined-up matches: as good as the matcher's result
    assert _bad2(res.disparity, truth) <= 2.0


def test_field_record_round_trip_and_sum():
    f = RowField((0.5, -0.2, 0.1), 40, 0.05, (100, 200))
    g = RowField.from_dict(json.loads(json.dumps(f.as_dict())))
    assert g == f
    s = f.plus(RowField((0.1, 0.2, -0.1), 30, 0.02, (100, 200)))
    assert s.coef == pytest.approx((0.6, 0.0, 0.0)) and s.blocks == 30
    assert s.rms_px == pytest.approx(0.6)
    # the closed form of the RMS against the field's mean square over the pixel centres: the
    # grid's mean square differs from the continuous one by (b^2 / w^2 + c^2 / h^2) / 12, under
    # 1e-5 px^2 here, and at() rounds to float32 (1e-7 relative), so 1e-4 px
    yy, xx = np.mgrid[0:100, 0:200] + 0.5
    assert f.rms_px == pytest.approx(
        float(np.sqrt(np.mean(f.at(xx, yy).astype(np.float64) ** 2))), abs=1e-4)


def test_shift_rows_moves_content_by_the_field():
    left, right, truth = _pair()
    fixed = shift_rows(right, RowField(FIELD, 1, 0, (H, W)))
    aligned = _pair(field=(0.0, 0.0, 0.0))[1].astype(np.float64)
    inner = (slice(5, -5), slice(5, -5))
    # against the exactly aligned view: the views are rounded to whole grey levels, and
    # resampling the rounded view alone differs from the rounded aligned one by about 1 grey
    # level RMS (measured 1.09; without noise 1.14), so 1.5; the view as it came is 3.85 off
    rms = lambda a: float(np.sqrt(np.mean((a[inner] - aligned[inner]) ** 2)))   # noqa: E731
    assert rms(fixed.astype(np.float64)) < 1.5
    assert rms(right.astype(np.float64)) > 3.0


def test_planefill_stage_resamples_as_the_match_did(tmp_path):
    from workflow.stages.planefill import _matched_right

    left, right, truth = _pair()
    f = RowField(FIELD, 10, 0.01, (H, W))
    (tmp_path / "rows.json").write_text(json.dumps({**f.as_dict(), "applied": True}))
    assert np.array_equal(_matched_right(right, tmp_path / "rows.json"), shift_rows(right, f))
    (tmp_path / "rows.json").write_text(json.dumps({**f.as_dict(), "applied": False}))
    assert _matched_right(right, tmp_path / "rows.json") is right
    assert _matched_right(right, tmp_path / "none.json") is right


def test_stereo_command_says_when_it_lined_up_the_rows(tmp_path, capsys):
    from workflow.cli import main
    from workflow.io.images import read_pfm, write_image

    for name, field in (("offset", FIELD), ("aligned", (0.0, 0.0, 0.0))):
        left, right, truth = _pair(field=field)
        lp, rp, out = tmp_path / f"{name}_l.png", tmp_path / f"{name}_r.png", tmp_path / "d.pfm"
        write_image(lp, left)
        write_image(rp, right)
        assert main(["stereo", str(lp), str(rp), "--max-disparity", "32", "--out", str(out)]) == 0
        said = capsys.readouterr().out
        assert ("rows of the pair are offset" in said) == (name == "offset"), said
        # the default (window-planefill) on the lined-up view: as good as on the aligned one
        assert _bad2(read_pfm(out), truth) <= 2.0


def test_project_option_is_for_the_semi_global_methods_only():
    from workflow.core.errors import ConfigError
    from workflow.core.options import params_from_mapping
    from workflow.stages.match import MatchParams

    assert params_from_mapping(MatchParams, {"row_correction_px": 0},
                               key="stages.match").overrides() == {"row_correction_px": 0}
    # a window method has no such step: the one-line error names the key and a method that has
    with pytest.raises(ConfigError, match="row_correction_px.*choose method window"):
        params_from_mapping(MatchParams, {"method": "census-box", "row_correction_px": 0.2},
                            key="stages.match")
