"""The turntable's per-capture stages: serial `workflow run` against `workflow batch` on a
local cluster of 2 workers (one thread each), on the same machine, one after the other.

    PYTHONPATH=. nice .venv/bin/python bench/bench_batch_turntable.py [--until mesh]

Fresh copies of projects/turntable under /tmp/batch/turntable-{serial,batch}/ (the shared
calibration session calibrated before: not in the time). Prints each stage's seconds in both
(lock.json: wall time of the stage, all its capture tasks), the sum of the per-capture stage
group and of the rest, the speed-ups, the load average, and whether every output file of the
stages run is byte-identical between the two.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.batch_projects import REPO as _R, project_copy  # noqa: E402
from workflow.pipeline.tasks import PER_CAPTURE  # noqa: E402


def tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.startswith(".")}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--until", default="mesh")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", type=Path, default=Path("/tmp/batch"))
    a = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    runs = {}
    for mode in ("serial", "batch"):
        root = a.root / f"turntable-{mode}"
        shutil.rmtree(root, ignore_errors=True)
        project = project_copy(_R / "projects" / "turntable", root)
        cmd = ([sys.executable, "-m", "workflow", "run", str(project), "--until", a.until]
               if mode == "serial" else
               [sys.executable, "-m", "workflow", "batch", str(project), "--until", a.until,
                "--workers", str(a.workers)])
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True)
        seconds = time.monotonic() - t0
        if r.returncode:
            print(r.stderr[-3000:])
            return 1
        lock = json.loads((root / "work" / "lock.json").read_text())
        runs[mode] = (seconds, {k: v["seconds"] for k, v in lock.items()}, root)
        print(f"{mode}: {seconds:.1f} s wall; load average {load0:.1f} before, "
              f"{os.getloadavg()[0]:.1f} after", flush=True)
    (ts, ss, sroot), (tb, sb, broot) = runs["serial"], runs["batch"]
    print(f"{'stage':<12} {'serial s':>9} {'batch s':>9} {'speed-up':>8}")
    for k in ss:
        print(f"{k:<12} {ss[k]:9.1f} {sb.get(k, 0):9.1f} {ss[k] / max(sb.get(k, 1e-9), 1e-9):8.2f}")
    for name, group in (("per-capture", [k for k in ss if k in PER_CAPTURE]),
                        ("whole-project", [k for k in ss if k not in PER_CAPTURE])):
        s, b = sum(ss[k] for k in group), sum(sb[k] for k in group)
        print(f"{name} group ({', '.join(group)}): serial {s:.1f} s, batch {b:.1f} s, "
              f"speed-up {s / b:.2f}x")
    print(f"whole run: serial {ts:.1f} s, batch {tb:.1f} s, speed-up {ts / tb:.2f}x")
    same = True
    for k in ss:
        a_, b_ = tree(sroot / "work" / k), tree(broot / "work" / k)
        diff = sorted(f for f in set(a_) | set(b_) if a_.get(f) != b_.get(f))
        same &= not diff
        print(f"{k}: {len(a_)} files, " + ("byte-identical" if not diff else
                                         f"{len(diff)} differ, e.g. {diff[:3]}"))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
