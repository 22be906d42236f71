"""Projects per hour of `workflow batch` on a local cluster: N demo copies, 1 and 2 workers.

    PYTHONPATH=. .venv/bin/python bench/bench_batch_throughput.py [--copies 4] [--workers 1 2]

Each setting gets fresh copies of the demo under /tmp/batch/throughput-<workers>/ (their
calibration session is the repository's calib/demo-rig, calibrated once before: calibration is
not in the time) and one `workflow batch --workers W` process, timed from start to exit, so
the time includes starting the cluster, and the CPU time of the batch process and its
workers (children waited for). Prints one line per setting and the time of each
stage summed over the copies (seconds of wall time while it ran, from lock.json).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.batch_projects import demo_copies  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--copies", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[2, 1])
    ap.add_argument("--root", type=Path, default=Path("/tmp/batch"))
    a = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    rows = []
    for w in a.workers:
        root = a.root / f"throughput-{w}"
        shutil.rmtree(root, ignore_errors=True)
        projects = demo_copies(root, a.copies)
        t0 = time.monotonic()
        c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = subprocess.run([sys.executable, "-m", "workflow", "batch", *map(str, projects),
                            "--workers", str(w)], env=env, cwd=REPO, capture_output=True,
                           text=True)
        seconds = time.monotonic() - t0
        c1 = resource.getrusage(resource.RUSAGE_CHILDREN)   # the batch and its workers
        cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
        stages: dict[str, float] = {}
        for p in projects:
            for k, v in json.loads((p.parent / "work" / "lock.json").read_text()).items():
                stages[k] = stages.get(k, 0.0) + v["seconds"]
        rows.append((w, seconds, r.returncode))
        print(f"workers {w}: {a.copies} projects in {seconds:.1f} s = "
              f"{3600 * a.copies / seconds:.1f} projects/hour (exit {r.returncode}); "
              f"CPU {cpu:.0f} s = {cpu / a.copies:.0f} s per project; "
              f"load {os.getloadavg()[0]:.1f}", flush=True)
        print("  stage seconds summed over the copies: "
              + ", ".join(f"{k} {v:.0f}" for k, v in sorted(stages.items(), key=lambda kv: -kv[1])))
        if r.returncode:
            print(r.stderr[-2000:])
    if len(rows) > 1:
        lo, hi = min(rows), max(rows)   # fewest and most workers
        print(f"speed-up {lo[0]} -> {hi[0]} workers: {lo[1] / hi[1]:.2f}x")
    return max(r[2] for r in rows)


if __name__ == "__main__":
    raise SystemExit(main())
