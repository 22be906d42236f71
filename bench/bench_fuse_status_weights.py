"""The turntable's fuse stage with each matched pixel's vote scaled by what `refine: lk` found
there: a diagnostic for "the volume's vote weights by the depth's predicted error".

    .venv/bin/python bench/bench_fuse_status_weights.py WORK NAME '{"2": 0.02, "4": 0.02}'
        [--project projects/turntable/project.yaml]

For every capture of a finished run (``WORK`` = ``projects/turntable/work``, census-box with
``refine: lk``) the matcher's parabola disparity is recomputed from ``WORK/denoise`` and refined
again (``refine_disparity``, the match stage's last step; cached in ``/tmp/bench_status``), which
must give the stored ``match/<cap>/disparity.pfm`` exactly (checked). Its status map
(1 REFINED, 2 NO_SUPPORT, 3 FLAT, 4 DIVERGED; ``core/refine.py``) then scales the vote weights
of the fuse stage (``view_weights``, patched here) by the factor given per status (JSON; others
1), and the fuse stage runs on the project's own inputs into ``/tmp/bench_fuse_variants/NAME``.
Prints one JSON line: the share of each face's pixels per status and fuse.json's truth check,
unaligned and aligned (``truth_aligned``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from workflow.core import fuse_weights
from workflow.core.costs import to_grey
from workflow.core.refine import predict_unrefined, refine_disparity
from workflow.core.stereo_methods import METHODS, resolve
from workflow.io.images import read_image, read_pfm
from workflow.pipeline.config import load_project
from workflow.stages import fuse
from workflow.stages.base import StageContext

CACHE = Path("/tmp/bench_status")


def status_map(work: Path, cap: str) -> np.ndarray:
    """uint8 lk status of every rectified pixel of ``cap`` (cached)."""
    path = CACHE / f"{work.resolve().as_posix().replace('/', '_')}_{cap}.npy"
    if path.is_file():
        return np.load(path)
    left = read_image(work / "denoise" / cap / "left.png")
    right = read_image(work / "denoise" / cap / "right.png")
    rng = json.loads((work / "match" / cap / "search_range.json").read_text())
    base = METHODS[resolve("census-box")](left, right, rng["d_min"], rng["d_max"], fill=False,
                                          refine="parabola").disparity
    refined, status = refine_disparity(to_grey(left), to_grey(right),
                                       np.ascontiguousarray(base, np.float32))
    # refine: lk's last step, as refine_matches takes it: the unconfirmed matches take the
    # plane of their refined neighbours (the status stays that of the refinement)
    refined, _ = predict_unrefined(refined, status)
    stored = read_pfm(work / "match" / cap / "disparity.pfm")
    same = np.array_equal(np.isfinite(stored), np.isfinite(refined)) and np.array_equal(
        stored[np.isfinite(stored)], refined[np.isfinite(refined)])
    if not same:
        raise SystemExit(f"{cap}: the recomputed lk disparity differs from the stored one")
    CACHE.mkdir(exist_ok=True)
    np.save(path, status)
    return status


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("name")
    ap.add_argument("factors", help="JSON {status code: weight factor}")
    ap.add_argument("--project", default="projects/turntable/project.yaml")
    args = ap.parse_args()
    project = load_project(Path(args.project))
    work = args.work
    factors = {int(k): float(v) for k, v in json.loads(args.factors).items()}
    reg = json.loads((work / "register" / "registration.json").read_text())
    names = [c.name for c in project.captures
             if reg["captures"].get(c.name, {}).get("registered")]
    names.remove(reg["reference"])
    names.insert(0, reg["reference"])          # the fuse stage's order of views
    scale = []
    for cap in names:
        st = status_map(work, cap)
        f = np.ones(st.shape, np.float32)
        for code, k in factors.items():
            f[st == code] = k
        scale.append(f)
    calls = iter(scale)
    plain = fuse_weights.view_weights

    def weighted(depth, *a, **kw):
        return plain(depth, *a, **kw) * next(calls)

    fuse_weights.view_weights = weighted
    out = Path("/tmp/bench_fuse_variants") / args.name
    out.mkdir(parents=True, exist_ok=True)
    inputs = {s: work / s for s in ("register", "triangulate", "match", "rectify", "synth")}
    ctx = StageContext(spec=fuse.SPEC, project=project, params=project.stage_params["fuse"],
                       inputs=inputs, out=out, log=logging.getLogger("bench"), quiet=True)
    fuse.run(ctx)
    info = json.loads((out / "fuse.json").read_text())
    row = {"name": args.name, "factors": factors}
    for key in ("truth", "truth_aligned"):
        for t in info.get(key, []):
            if t["type"] == "box":
                row[f"{key}_face_rms"] = {k: round(v, 3) for k, v in sorted(t["face_rms_mm"].items())}
                row[f"{key}_edges"] = [round(e, 3) for e in t["edges_mm"] if e is not None]
            elif t["rms_mm"] is not None:
                row[f"{key}_sphere_rms"] = round(t["rms_mm"], 3)
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
