"""ICP variants on a finished synthetic multi-capture run, scored against the true poses.

    .venv/bin/python bench/bench_edge_bias.py projects/turntable/project.yaml \\
        --write-poses /tmp/true_poses.json
    .venv/bin/python bench/bench_icp_poses.py '{"r1": {"icp_rounds": 1}, "mw":
        {"icp_method": "multiway"}}' [--project projects/turntable/project.yaml]
        [--truth /tmp/true_poses.json] [--write DIR]

Runs the fuse stage of this tree up to its ICP (to get the exact clouds it gives
:func:`workflow.core.fuse.refine_poses`: region only), then ``refine_poses`` once per named
override set of ``stages.fuse``. Prints per variant the pose error: the mean displacement of the
8 corners of a 200 mm cube around the objects (``--centre``, true reference frame, mm) mapped by
the estimated and the true pose, mean and largest over the captures; the registration alone
first. Each variant takes seconds instead of a whole fuse.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

import workflow.core.fuse as core_fuse
from workflow.pipeline.config import load_project
from workflow.stages import fuse
from workflow.stages.base import StageContext


class _Got(Exception):
    pass


def region_clouds(project, params=None) -> tuple[list, list, object]:
    """The clouds and poses the fuse stage hands to ``refine_poses``, and its options
    (``params``: the fuse stage's, e.g. with ``depth_source: truth``)."""
    got = {}
    real = core_fuse.refine_poses

    def grab(clouds, poses, options):
        got.update(clouds=clouds, poses=poses, options=options)
        raise _Got

    work = project.work_dir
    inputs = {s: work / s for s in ("register", "triangulate", "match", "rectify", "synth")}
    core_fuse.refine_poses = grab
    try:
        with tempfile.TemporaryDirectory() as out:
            ctx = StageContext(spec=fuse.SPEC, project=project, params=params or
                               project.stage_params["fuse"], inputs=inputs, out=Path(out), log=logging.getLogger("bench"),
                quiet=True)
            fuse.run(ctx)
    except _Got:
        pass
    finally:
        core_fuse.refine_poses = real
    return got["clouds"], got["poses"], got["options"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", help='JSON {"name": {overrides}, ...}')
    ap.add_argument("--project", default="projects/turntable/project.yaml")
    ap.add_argument("--truth", type=Path, default=Path("/tmp/true_poses.json"))
    ap.add_argument("--write", type=Path, help="write each variant's poses to DIR/NAME.json "
                    "(fuse.json-like: bench_edge_bias.py --poses, bench_fuse_variants.py "
                    "--poses)")
    ap.add_argument("--centre", type=float, nargs=3, default=[10.0, -7.0, 710.0],
                    help="between the turntable's box and sphere centres")
    ap.add_argument("--depth", choices=("points", "truth"), default="points",
                    help="the clouds: the triangulated points, or the exact rendered depth")
    args = ap.parse_args()
    project = load_project(Path(args.project))
    names = [c.name for c in project.captures]
    reg = json.loads((project.work_dir / "register" / "registration.json").read_text())
    names.remove(reg["reference"])
    names.insert(0, reg["reference"])                # the stage's order
    good = json.loads(args.truth.read_text())["common_from_rect_refined"]
    true = [np.array(good[n]) for n in names]
    clouds, poses, options = region_clouds(project, dataclasses.replace(
        project.stage_params["fuse"], depth_source=args.depth))
    corners = np.array(np.meshgrid(*[[-100, 100]] * 3)).reshape(3, -1).T + args.centre

    def error(est):
        G = true[0] @ np.linalg.inv(est[0])
        d = []
        for E, T in zip(est, true):
            x = np.c_[corners, np.ones(8)] @ np.linalg.inv(T).T @ (G @ E).T
            d.append(np.linalg.norm(x[:, :3] - corners, axis=1).mean())
        return {"mean_mm": round(float(np.mean(d)), 3), "max_mm": round(float(np.max(d)), 3)}

    print(json.dumps({"name": "registration", "pose_error": error(poses)}))
    for name, kw in json.loads(args.variants).items():
        t0 = time.perf_counter()
        est, res = core_fuse.refine_poses(clouds, poses, dataclasses.replace(options, **kw))
        print(json.dumps({"name": name, "overrides": kw, "pose_error": error(est),
                          "seconds": round(time.perf_counter() - t0, 1),
                          "last_moves_mm": [round(r.correction_mm, 3) for r in res]}))
        if args.write:
            args.write.mkdir(parents=True, exist_ok=True)
            (args.write / f"{name}.json").write_text(json.dumps({"common_from_rect_refined": {
                n: T.tolist() for n, T in zip(names, est)}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
