"""The fuse stage with parameter overrides on a finished project's upstream outputs, measured.

    .venv/bin/python bench/bench_fuse_variants.py NAME '{"incidence_power": 0}' [--seeds 0 1]
        [--project projects/turntable/project.yaml] [--poses FUSE_JSON]

Runs the fuse stage of this tree (the project's ``stages.fuse`` with the overrides, a JSON
mapping) on ``work/register``, ``work/triangulate``, ``work/match``, ``work/rectify`` and
``work/synth`` into ``/tmp/bench_fuse_variants/NAME``, then prints one JSON line: fuse seconds,
faces, the truth check of fuse.json (edges, sphere diameter, face RMS per box face, sphere RMS;
synthetic projects) and the measure stage's quantities on the fused model (mean, min, max over
``--seeds``). ``--poses`` takes the ICP poses of an earlier run's fuse.json and turns ICP off:
a quicker comparison of the volume alone (the region's centre then comes from the refined
poses, so its grid is placed a fraction of a voxel differently from a run with ICP).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fused_measure import measure_all

from workflow.pipeline.config import load_project
from workflow.stages import fuse
from workflow.stages.base import StageContext


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name")
    ap.add_argument("overrides", nargs="?", default="{}")
    ap.add_argument("--project", default="projects/turntable/project.yaml")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--samples", type=int, default=50_000)
    ap.add_argument("--poses", type=Path)
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = project.work_dir
    params = dataclasses.replace(project.stage_params["fuse"], **json.loads(args.overrides))
    inputs = {s: work / s for s in ("register", "triangulate", "match", "rectify", "synth")}
    tmp = None
    if args.poses:
        reg = json.loads((work / "register" / "registration.json").read_text())
        for name, T in json.loads(args.poses.read_text())["common_from_rect_refined"].items():
            reg["captures"][name]["common_from_rect"] = T
        tmp = tempfile.TemporaryDirectory()
        (Path(tmp.name) / "registration.json").write_text(json.dumps(reg))
        inputs["register"] = Path(tmp.name)
        params = dataclasses.replace(params, icp_rounds=0)
    out = Path("/tmp/bench_fuse_variants") / args.name
    out.mkdir(parents=True, exist_ok=True)
    ctx = StageContext(spec=fuse.SPEC, project=project, params=params, inputs=inputs, out=out,
                       log=logging.getLogger("bench"), quiet=True)
    t0 = time.perf_counter()
    fuse.run(ctx)
    row = {"name": args.name, "overrides": json.loads(args.overrides),
           "fuse_s": round(time.perf_counter() - t0, 1)}
    info = json.loads((out / "fuse.json").read_text())
    row["faces"] = info["faces"]
    for t in info.get("truth", []):
        if t["type"] == "box":
            row["truth_edges"] = [round(e, 3) if e is not None else None for e in t["edges_mm"]]
            row["face_rms"] = {k: round(v, 3) for k, v in sorted(t["face_rms_mm"].items())}
        else:
            row["truth_sphere"] = round(t["diameter_mm"], 3)
            row["sphere_rms"] = round(t["rms_mm"], 3) if t["rms_mm"] is not None else None
    for t in info.get("truth_aligned", []):        # after the one rigid motion onto the truth
        if t["type"] == "box":
            row["face_rms_aligned"] = {k: round(v, 3) for k, v in sorted(t["face_rms_mm"].items())}
        elif t["rms_mm"] is not None:
            row["sphere_rms_aligned"] = round(t["rms_mm"], 3)
    if "truth_alignment" in info:
        a = info["truth_alignment"]
        row["alignment"] = {"shift_mm": [round(x, 3) for x in a["shift_at_pivot_mm"]],
                            "rotation_deg": round(a["rotation_deg"], 4)}
    meas = measure_all(project, out, args.seeds, args.samples)
    row["measure"] = {k: [round(float(f(v)), 3) for f in (np.mean, np.min, np.max)]
                      for k, v in meas.items()}
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
