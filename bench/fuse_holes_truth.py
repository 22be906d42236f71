"""Where the fused box's bumps come from: the fuse stage on the exact rendered depth, but only
at the pixels the matcher matched (each capture's holes kept), against a finished run.

    .venv/bin/python bench/fuse_holes_truth.py [projects/turntable/project.yaml]

Runs the fuse stage of this tree with ``depth_source: truth`` and every pixel without a
matched point in ``work/triangulate/<cap>/points.ply`` blanked, into
``/tmp/fuse_holes_truth/``, and prints fuse.json's truth check (face RMS per true box face,
edges, sphere). Compare with the plain run (matched depth) and ``depth_source: truth`` (exact
depth everywhere): docs/multiview.md, "Holes in the depth and the box sides".
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from pathlib import Path

import numpy as np

import workflow.io.truth as truth_io
from workflow.io.points_io import read_points
from workflow.pipeline.config import load_project
from workflow.stages import fuse
from workflow.stages.base import StageContext


def run_fuse_stage(project, params, out: Path) -> None:
    """The fuse stage of this tree with ``params`` on the project's finished upstream outputs,
    into ``out``."""
    work = project.work_dir
    ctx = StageContext(spec=fuse.SPEC, project=project, params=params,
                       inputs={s: work / s for s in ("register", "triangulate", "match",
                                                     "rectify", "synth")},
                       out=out, log=logging.getLogger("bench"), quiet=True)
    fuse.run(ctx)


def main() -> int:
    project = load_project(Path(sys.argv[1] if len(sys.argv) > 1
                                else "projects/turntable/project.yaml"))
    work = project.work_dir
    exact = truth_io.read_truth_depth

    def matched_only(truth_dir, geometry):
        depth = exact(truth_dir, geometry)
        cloud = read_points(work / "triangulate" / Path(truth_dir).parent.name / "points.ply")
        rc = cloud.pixel_rc[cloud.source == 1]
        keep = np.zeros(depth.shape, bool)
        keep[rc[:, 0], rc[:, 1]] = True
        return np.where(keep, depth, np.nan).astype(np.float32)

    truth_io.read_truth_depth = matched_only       # the stage imports it when it runs
    params = dataclasses.replace(project.stage_params["fuse"], depth_source="truth")
    out = Path("/tmp/fuse_holes_truth")
    out.mkdir(parents=True, exist_ok=True)
    run_fuse_stage(project, params, out)
    print(json.dumps(json.loads((out / "fuse.json").read_text())["truth"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
