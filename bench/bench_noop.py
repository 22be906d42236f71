"""Time of a no-op rerun (every stage up to date) of a finished project.

    .venv/bin/python bench/bench_noop.py [projects/demo/project.yaml] [--repeats 5]

Runs the project once if needed, then times `workflow run` (a fresh process each time, as a user
would call it) and `workflow status`, and prints a table. The issue's budget is 2 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("project", nargs="?", default="projects/demo/project.yaml")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    wf = [sys.executable, "-m", "workflow"]
    first = timed(wf + ["run", args.project, "-q"])  # makes sure everything is up to date
    rows = {"first run (builds what is missing)": [first]}
    for name, cmd in (("no-op run", ["run", args.project, "-q"]),
                      ("status", ["status", args.project]),
                      ("check", ["check", args.project])):
        rows[name] = [timed(wf + cmd) for _ in range(args.repeats)]
    print(f"project {Path(args.project)}; {args.repeats} repeats, fresh process each")
    print(f"{'command':<36} {'median s':>9} {'min s':>7} {'max s':>7}")
    for name, t in rows.items():
        print(f"{name:<36} {statistics.median(t):9.3f} {min(t):7.3f} {max(t):7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
