"""The ``match`` stage: outputs per capture; the search range from a depth range, from
project.yaml, or found automatically (and the warning when it cannot be)."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import numpy as np
import pytest

from tests.synthetic import slanted_pair
from tests.tolerances import SLANTED_PLANE_MEDIAN_ERROR_PX
from workflow.core.errors import ConfigError, InputError
from workflow.io.images import read_pfm, write_image
from workflow.core.camera import RectifiedGeometry
from workflow.io.rectified import write_geometry
from workflow.core.options import params_from_mapping
from workflow.stages.base import StageContext
from workflow.stages.match import SPEC, MatchParams, disparity_range

GEOM = RectifiedGeometry(f_px=500.0, cx_px=60.0, cy_px=40.0, cx_right_px=60.0, baseline_mm=100.0,
                         image_size=(120, 80))


def _ctx(tmp_path, params, pair=None):
    rect = tmp_path / "rectify" / "cap"
    rect.mkdir(parents=True)
    left, right, gt = pair if pair is not None else slanted_pair(h=80, w=120)
    write_image(rect / "left.png", left)
    write_image(rect / "right.png", right)
    write_geometry(rect / "stereo.yaml", GEOM)
    project = SimpleNamespace(captures=(SimpleNamespace(name="cap"),), path=tmp_path / "p.yaml")
    out = tmp_path / "out"
    out.mkdir()
    ctx = StageContext(spec=SPEC, project=project, params=params,
                       inputs={"rectify": tmp_path / "rectify"}, out=out,
                       log=logging.getLogger("t"), quiet=True)
    return ctx, gt


def test_depth_range_converts_with_geometry():
    # f B = 50000 px mm: 2000 mm -> d = 25, 5000 mm -> d = 10
    p = MatchParams(depth_min_mm=2000.0, depth_max_mm=5000.0)
    assert disparity_range(p, GEOM, 120) == (10, 26)
    assert disparity_range(MatchParams(max_disparity_px=40), GEOM, 120) == (0, 40)
    assert disparity_range(MatchParams(), GEOM, 120) == (0, 32)  # a quarter of 120, to 16


def test_stage_writes_disparity_and_confidence(tmp_path):
    ctx, gt = _ctx(tmp_path, MatchParams(max_disparity_px=24))
    SPEC.run(ctx)
    disp = read_pfm(ctx.out / "cap" / "disparity.pfm")
    conf = read_pfm(ctx.out / "cap" / "confidence.pfm")
    inner = np.s_[8:-8, 30:-8]
    # the default method ('window') leaves rejected pixels as holes (inf), few of them on this
    # textured plane; where it matched, it is sub-pixel accurate
    ok = np.isfinite(disp[inner])
    assert ok.mean() > 0.9, ok.mean()
    assert np.median(np.abs(disp[inner][ok] - gt[inner][ok])) < SLANTED_PLANE_MEDIAN_ERROR_PX
    assert conf.dtype == np.float32 and 0 <= conf.min() and conf.max() <= 1
    assert ctx.metrics["cap.disparity_range_px"] == [0, 24]


def test_stage_range_too_wide_is_one_line(tmp_path):
    ctx, _ = _ctx(tmp_path, MatchParams(max_disparity_px=400))
    with pytest.raises(InputError) as e:
        SPEC.run(ctx)
    assert "wider than the image" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("data,text", [({"method": "nope"}, "unknown method"),
                                       ({"method": "opencv-sgbm", "window_px": 5},
                                        "only window methods"),
                                       ({"min_disparity_px": 10, "max_disparity_px": 5},
                                        "must be above min_disparity_px")])
def test_bad_params(data, text):
    with pytest.raises(ConfigError) as e:
        params_from_mapping(MatchParams, data, path="p.yaml", key="stages.match")
    assert text in str(e.value)


def test_old_method_name_still_accepted_in_a_project(tmp_path):
    # project files written before the rename keep working (docs/matching.md lists the aliases)
    p = params_from_mapping(MatchParams, {"method": "seed001-adaptive"}, path="p.yaml",
                            key="stages.match")
    assert p.method == "seed001-adaptive"
    out = {}
    for name in ("seed000-ssd", "ssd-wta"):
        ctx, _ = _ctx(tmp_path / name, MatchParams(method=name, max_disparity_px=24))
        SPEC.run(ctx)
        out[name] = (ctx.out / "cap" / "disparity.pfm").read_bytes()
    assert out["seed000-ssd"] == out["ssd-wta"]


def test_automatic_range_when_none_is_set(tmp_path):
    ctx, gt = _ctx(tmp_path, MatchParams())
    SPEC.run(ctx)
    rec = json.loads((ctx.out / "cap" / "search_range.json").read_text())
    assert rec["source"] == "automatic" and rec["matches"] >= 30
    # the exact disparities of the slanted plane (8 .. 14.3 px) lie inside the range searched
    assert rec["d_min"] <= gt.min() and gt.max() < rec["d_max"]
    assert ctx.metrics["cap.search_range"] == rec        # in the manifest, through the metrics
    assert ctx.metrics["cap.disparity_range_px"] == [rec["d_min"], rec["d_max"]]
    assert ctx.warnings == []


def test_an_explicit_range_wins(tmp_path):
    ctx, _ = _ctx(tmp_path / "a", MatchParams(max_disparity_px=24))
    SPEC.run(ctx)
    assert ctx.metrics["cap.search_range"] == {"d_min": 0, "d_max": 24, "source": "project.yaml"}
    # a minimum alone replaces the automatic range's low end only
    ctx, _ = _ctx(tmp_path / "b", MatchParams(min_disparity_px=5))
    SPEC.run(ctx)
    rec = ctx.metrics["cap.search_range"]
    assert rec["source"] == "automatic" and rec["d_min"] == 5 and rec["d_max"] > 14


def test_textureless_capture_warns_and_searches_a_quarter_width(tmp_path):
    from tests.synthetic import bgr

    flat = bgr(np.full((80, 120), 128.0))
    ctx, _ = _ctx(tmp_path, MatchParams(), pair=(flat, flat, None))
    SPEC.run(ctx)                        # no exception: a warning and the old default range
    assert len(ctx.warnings) >= 1
    w = ctx.warnings[0]
    assert w.startswith("cap: no automatic search range") and "\n" not in w
    assert "set stages.match.depth_min_mm/depth_max_mm or min/max_disparity_px" in w
    rec = ctx.metrics["cap.search_range"]
    assert rec["source"] == "fallback" and [rec["d_min"], rec["d_max"]] == [0, 32]  # 120 / 4
