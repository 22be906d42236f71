"""The fuse stage's normal filter (core/normal_filter.py) on a finished run's fused mesh, measured.

    .venv/bin/python bench/bench_mesh_denoise.py [projects/turntable/project.yaml]
        SIGMA_MM,ANGLE_DEG,PASSES,VERTEX_UPDATES[,PATCH_MM] ...

For each setting: filters ``work/fuse/mesh.ply`` (what ``denoise_*`` would do after the Taubin
passes), writes it to ``/tmp/bench_mesh_denoise/<setting>/``, and prints one JSON line: the
filter's seconds, the fuse stage's truth check (face RMS per true box face -x +x -y +y top,
sphere RMS; synthetic projects) and the measure stage's quantities (seed 0). With no setting
it prints the mesh as it is.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fused_measure import measure_all

from workflow.core.normal_filter import denoise_mesh
from workflow.io.mesh_io import read_ply, write_ply
from workflow.pipeline.config import load_project
from workflow.stages.fuse import _truth_check


def main() -> int:
    args = sys.argv[1:]
    project_path = Path(args.pop(0)) if args and args[0].endswith(".yaml") else Path(
        "projects/turntable/project.yaml")
    project = load_project(project_path)
    fuse_dir = project.work_dir / "fuse"
    v, f, attrs, comments = read_ply(fuse_dir / "mesh.ply")
    reg = json.loads((project.work_dir / "register" / "registration.json").read_text())
    truth = project.work_dir / "synth" / reg["reference"] / "truth" / "objects.json"
    for spec in args or ["none"]:
        t0 = time.perf_counter()
        w = np.asarray(v, np.float64)
        if spec != "none":
            a = spec.split(",")
            w = denoise_mesh(w, f, sigma_s_mm=float(a[0]), sigma_r_deg=float(a[1]),
                             normal_iterations=int(a[2]), vertex_iterations=int(a[3]),
                             patch_mm=float(a[4]) if len(a) > 4 else 0.0)
        row = {"setting": spec, "filter_s": round(time.perf_counter() - t0, 1)}
        for t in (_truth_check(w, truth) if truth.is_file() else []):
            if t["type"] == "box":
                row["face_rms"] = {k: round(t["face_rms_mm"][k], 3) for k in
                                   ("-0", "+0", "-1", "+1", "+2") if k in t["face_rms_mm"]}
            elif t.get("rms_mm") is not None:
                row["sphere_rms"] = round(t["rms_mm"], 3)
        out = Path("/tmp/bench_mesh_denoise") / spec.replace(",", "_")
        out.mkdir(parents=True, exist_ok=True)
        write_ply(out / "mesh.ply", w.astype(np.float32), f, attrs, tuple(comments))
        shutil.copy(fuse_dir / "fuse.json", out / "fuse.json")
        row["measure"] = {k: round(float(x[0]), 3) for k, x in
                          measure_all(project, out, [0], 50_000).items()}
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
