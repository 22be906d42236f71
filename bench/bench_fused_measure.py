"""The measure stage on a project's fused mesh, full and decimated, over several seeds.

    .venv/bin/python bench/bench_fused_measure.py [projects/turntable/project.yaml]
        [--max-error 10 50] [--seeds 0 1 2 3] [--samples 50000]

Reads ``work/fuse/mesh.ply`` of a finished run, decimates it as the fuse stage does
(``max_faces`` 400 000, each ``--max-error``), writes each version to a temporary folder and
runs the measure stage's fused-model objects on it once per seed. Prints faces, file size,
decimation time, the measured quantities (mean and range over the seeds) and closedness.

With synthetic captures (``work/synth/<reference>/truth/objects.json``) it also prints the
surface against the truth (the fuse stage's truth check): per box face the RMS distance of the
vertices over its inner part (8 mm in from its edges, within 5 mm of it) to the true plane,
and the RMS radial distance of the sphere's vertices (within 5 mm, down to 20 deg below its
equator) to the true sphere, in mm.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from workflow.pipeline.config import load_project
from workflow.core.fuse import edge_use, is_closed
from workflow.io.mesh_io import read_ply, write_ply
from workflow.stages.base import StageContext
from workflow.stages import fuse, measure


def measure_all(project, fuse_dir: Path, seeds, samples: int) -> dict[str, list[float]]:
    """{object quantity: [value per seed]} of the objects measured on the fused model."""
    out: dict[str, list[float]] = {}
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            ctx = StageContext(spec=measure.SPEC, project=project,
                               params=measure.MeasureParams(seed=seed, surface_samples=samples),
                               inputs={"fuse": fuse_dir}, out=Path(tmp),
                               log=logging.getLogger("bench"), quiet=True)
            measure.run(ctx)
            for rec in json.loads((Path(tmp) / "measurements.json").read_text()):
                q = rec["quantities"][0] if rec["type"] == "sphere" else None
                for qq in ([q] if q else rec["quantities"]):
                    out.setdefault(f"{rec['name']} {qq['quantity'][:8]}", []).append(
                        qq["measured"] if qq["measured"] is not None else np.nan)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", nargs="?", default="projects/turntable/project.yaml")
    ap.add_argument("--max-error", type=float, nargs="*", default=[])
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3])
    ap.add_argument("--samples", type=int, default=50_000)
    ap.add_argument("--max-faces", type=int, default=400_000)
    args = ap.parse_args()
    project = load_project(Path(args.project))
    full = project.work_dir / "fuse"
    v, f, attrs, comments = read_ply(full / "mesh.ply")
    rows = [("full", len(f), (full / "mesh.ply").stat().st_size, 0.0, is_closed(f),
             measure_all(project, full, args.seeds, args.samples))]
    from scipy.spatial import cKDTree
    for err in args.max_error:
        t0 = time.perf_counter()
        dv, df = fuse.decimate(v, f, args.max_faces, err)
        took = time.perf_counter() - t0
        nn = cKDTree(v).query(dv)[1]           # attributes of the nearest original vertex
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "mesh.ply"
            write_ply(path, dv.astype(np.float32), df, {k: a[nn] for k, a in attrs.items()},
                      tuple(comments))
            closed = is_closed(df) and not (edge_use(df) > 2).any()
            rows.append((f"max error {err:g}", len(df), path.stat().st_size, took, closed,
                         measure_all(project, Path(tmp), args.seeds, args.samples)))
    truth = project.work_dir / "synth" / project.captures[0].name / "truth" / "objects.json"
    for name, faces, size, took, closed, res in rows:
        cells = "  ".join(f"{k} {np.mean(x):.3f} ({np.min(x):.3f}-{np.max(x):.3f})"
                          for k, x in res.items())
        print(f"{name:>14}: {faces:>9} faces {size / 1e6:6.1f} MB {took:6.1f} s "
              f"closed {closed}  {cells}")
    if truth.is_file():
        for t in fuse._truth_check(v, truth):
            if t["type"] == "box":
                rms = "  ".join(f"{k} {x:.3f}" for k, x in sorted(t["face_rms_mm"].items()))
                print(f"truth, {t['name']}: face RMS to the true planes (mm, face = sign and "
                      f"axis of the true edges {t['true_edges_mm']}): {rms}")
            else:
                print(f"truth, {t['name']}: RMS to the true sphere {t['rms_mm']:.3f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
