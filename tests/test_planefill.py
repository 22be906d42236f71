"""The planefill stage: match + rectify folders in, dense disparity + source map out."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import numpy as np
import pytest

from tests.tolerances import MONDRIAN_BAD2_PCT
from workflow.core.mondrian import INTERPOLATED, MATCHED, PLANE
from workflow.synth.mondrian_panels import mondrian_scene, render_pair
from workflow.core.errors import InputError
from workflow.io.images import read_image, read_pfm, write_image, write_pfm
from workflow.stages.base import StageContext
from workflow.stages import planefill


def _context(tmp_path, left, right, disp, conf, params=None):
    match, rect, out = tmp_path / "match", tmp_path / "rectify", tmp_path / "out"
    for d in (match / "cap", rect / "cap", out):
        d.mkdir(parents=True)
    write_image(rect / "cap" / "left.png", left)
    write_image(rect / "cap" / "right.png", right)
    write_pfm(match / "cap" / "disparity.pfm", disp)
    write_pfm(match / "cap" / "confidence.pfm", conf)
    project = SimpleNamespace(captures=[SimpleNamespace(name="cap")])
    params = planefill.SPEC.params() if params is None else params
    return StageContext(spec=planefill.SPEC, project=project, params=params,
                        inputs={"match": match, "rectify": rect}, out=out,
                        log=logging.getLogger("test"), quiet=True)


def test_stage_writes_dense_disparity_and_sources(tmp_path):
    from workflow.core.stereo_methods import METHODS

    left, right, truth, _ = render_pair(mondrian_scene(), (400, 300), noise=1.0, seed=5)
    win = METHODS["window-scanfill"](left, right, 0, 64)  # pre-filled input
    ctx = _context(tmp_path, left, right, win.disparity, win.confidence)
    planefill.SPEC.run(ctx)
    dense = read_pfm(ctx.out / "cap" / "disparity.pfm")
    source = read_image(ctx.out / "cap" / "source.png", grey=True)
    assert np.isfinite(dense).all()
    assert set(np.unique(source)) <= {MATCHED, PLANE, INTERPOLATED}
    # the bound for synthetic Mondrian scenes (bad-2 <= 3 % of all pixels)
    assert 100 * np.mean(np.abs(dense - truth) > 2) <= MONDRIAN_BAD2_PCT
    shares = [ctx.metrics[f"cap.{k}_share"] for k in ("matched", "plane_filled", "interpolated")]
    assert abs(sum(shares) - 1) < 1e-3
    assert ctx.metrics["cap.plane_filled_share"] > 0.3  # the solid panels are plane-filled
    assert any("method: window" in w for w in ctx.warnings)  # the input was already filled


def test_stage_rejects_mismatched_sizes(tmp_path):
    img = np.zeros((40, 60, 3), np.uint8)
    ctx = _context(tmp_path, img, img, np.zeros((30, 60), np.float32),
                   np.zeros((30, 60), np.float32))
    with pytest.raises(InputError, match="differ in size"):
        planefill.SPEC.run(ctx)


def test_stage_output_stays_in_the_match_search_range(tmp_path):
    """The stage clamps into the match's search_range.json, not into the edge-matching range
    (the window disparities' percentiles widened by 8 px: 14..48 px here, beyond [20, 40))."""
    from workflow.stages.planefill import PlanefillParams
    from tests.test_fill_trust import _one_segment_ramp

    img, disp, conf = _one_segment_ramp()
    disp = np.where(np.isfinite(disp), disp - 18, np.inf).astype(np.float32)   # 22..40 px
    for variant in ("trusted", "seed004"):
        ctx = _context(tmp_path / variant, img, img, disp, conf, PlanefillParams(variant=variant))
        (tmp_path / variant / "match" / "cap" / "search_range.json").write_text(
            json.dumps({"d_min": 20, "d_max": 40}))
        planefill.SPEC.run(ctx)
        dense = read_pfm(ctx.out / "cap" / "disparity.pfm")
        assert np.isfinite(dense).all() and dense.min() >= 20 and dense.max() < 40


_FORKED_FILL = r"""
import sys
import numpy as np, cv2
from workflow.core.sgm import semi_global
from workflow.core.mondrian import fill
from workflow.io.workers import parallel_map

def pair(seed):
    rng = np.random.RandomState(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (160, 260)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    grey = np.ascontiguousarray(tex[:, 4:244]), np.ascontiguousarray(tex[:, 12:252])
    return tuple(cv2.cvtColor(g, cv2.COLOR_GRAY2BGR) for g in grey)

def job(left, right, d, c):
    dense, _ = fill(left, right, d, c, 0, 31)
    return float(np.median(dense))

jobs = []
for seed in (1, 2):          # the parent runs the matcher (numba's parallel kernels) first
    left, right = pair(seed)
    jobs.append((left, right, *semi_global(left, right, 0, 32)))
print(parallel_map(job, jobs, workers=2))
"""


@pytest.mark.slow
def test_fill_runs_in_forked_workers_after_the_matcher():
    """The planefill stage fills its captures in forked workers (io/workers.py) after the match
    stage ran numba's parallel kernels in the same process. With numba's OpenMP threading layer
    a forked child that opens a parallel region aborts ("fork() called from a process already
    using GNU OpenMP"), so no kernel the fill calls may be ``parallel=True``: the fill's batched
    plane fits once were, and the Bumblebee2 project's planefill stage died with
    BrokenProcessPool."""
    import ast
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, "-c", _FORKED_FILL], capture_output=True, text=True,
                         cwd=repo, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    medians = ast.literal_eval(run.stdout.strip().splitlines()[-1])
    assert [round(m) for m in medians] == [8, 8]          # both pairs: d = 12 - 4 = 8 px
