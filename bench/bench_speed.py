"""Speed and memory of match + fill as a user runs them, with OpenCV SGBM (3-way) in the same run.

Prints (markdown):

1. whole-command time of ``workflow stereo L R --max-disparity N --method M --out X.pfm`` (a
   fresh process each: start-up, imports, numba's cached kernels, reading, matching, writing)
   for ``opencv-sgbm``, ``window`` and the default on the Middlebury 2014 quarter-size pairs
   (0.35 MP), fastest of ``--repeats`` with the methods interleaved, and the ratio to SGBM;
2. time, CPU time (all threads: less sensitive to a shared machine's load than the wall time)
   and peak RSS of the full default pipeline on the synthetic 6 MP pair with 256
   disparities of bench/bench_match.py (``LARGE_SNIPPET``), one subprocess per method, fastest
   of ``--large-repeats``, SGBM in the same run.

The machine may be shared: only the ratios measured side by side mean anything.
``--baseline OLD_CHECKOUT`` also runs the default method with the code of another checkout
(``PYTHONPATH=OLD_CHECKOUT``, its numba cache compiled once first), interleaved with the others,
as the column ``baseline``: a code change and its ratio to SGBM measured in the same minutes.

Usage::

    .venv/bin/python bench/bench_speed.py [--data ../shared/data] [--repeats 3]
        [--only SUBSTR] [--skip-large] [--large-repeats 1] [--baseline DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_match import LARGE_SNIPPET

from workflow.core.stereo_methods import DEFAULT_METHOD

COMMAND_METHODS = ("opencv-sgbm", "window", DEFAULT_METHOD)
LARGE_METHODS = ("opencv-sgbm", "window", DEFAULT_METHOD)


def quarter_pairs(data: Path, only: str):
    """``(name, left, right, ndisp)`` of the 2014 quarter-size scenes."""
    for calib in sorted((data / "middlebury_2014_quarter").glob("*/calib.txt")):
        if only not in calib.parent.name:
            continue
        ndisp = int(calib.read_text().split("ndisp=")[1].split()[0])
        yield calib.parent.name, calib.parent / "im0.png", calib.parent / "im1.png", ndisp


#: the column of ``--baseline``: the default method run with the other checkout's code
BASELINE = "baseline"


def _split(method: str, baseline: Path | None) -> tuple[str, Path]:
    """``(method, checkout)`` of a column: the baseline column runs the default method with
    the other checkout's code."""
    return (DEFAULT_METHOD, baseline) if method == BASELINE else (method, REPO)


def command_seconds(left, right, ndisp, method, out, repo: Path = REPO) -> float:
    """Wall seconds of one ``workflow stereo`` process with the code of ``repo``."""
    cmd = [sys.executable, "-m", "workflow", "stereo", str(left), str(right),
           "--max-disparity", str(ndisp), "--method", method, "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=repo,
                   env={**os.environ, "PYTHONPATH": str(repo)})
    return time.perf_counter() - t0


def command_table(data: Path, only: str, repeats: int, baseline: Path | None = None) -> dict:
    methods = COMMAND_METHODS + ((BASELINE,) if baseline else ())
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, left, right, ndisp in quarter_pairs(data, only):
            # once untimed: numba compiles or loads what it has cached, the OS caches the files
            for repo in (REPO, baseline) if baseline else (REPO,):
                command_seconds(left, right, ndisp, DEFAULT_METHOD, Path(tmp) / "warm.pfm",
                                repo)
            best = {m: float("inf") for m in methods}
            for _ in range(repeats):
                for m in methods:
                    method, repo = _split(m, baseline)
                    best[m] = min(best[m], command_seconds(left, right, ndisp, method,
                                                           Path(tmp) / f"{m}.pfm", repo))
            rows[name] = best
            print(f"  {name}: " + ", ".join(f"{m} {s:.2f} s" for m, s in best.items()),
                  file=sys.stderr, flush=True)
    print(f"Whole command `workflow stereo` (fresh process), fastest of {repeats}:\n")
    print("| scene | " + " | ".join(f"{m} s" for m in methods) + " | "
          + " | ".join(f"{m} / SGBM" for m in methods[1:]) + " |")
    print("|---|" + "---|" * (2 * len(methods) - 1))
    for name, best in rows.items():
        sg = best["opencv-sgbm"]
        print(f"| {name} | " + " | ".join(f"{best[m]:.2f}" for m in methods) + " | "
              + " | ".join(f"{best[m] / sg:.2f}" for m in methods[1:]) + " |")
    if rows:
        mean = {m: sum(b[m] for b in rows.values()) / len(rows) for m in methods}
        print("| **mean** | " + " | ".join(f"{mean[m]:.2f}" for m in methods) + " | "
              + " | ".join(f"{mean[m] / mean['opencv-sgbm']:.2f}" for m in methods[1:])
              + " |")
    return rows


def large_table(repeats: int, baseline: Path | None = None) -> dict:
    methods = LARGE_METHODS + ((BASELINE,) if baseline else ())
    runs = {m: [] for m in methods}
    for _ in range(repeats):                    # the methods interleaved
        for m in methods:
            method, repo = _split(m, baseline)
            code = LARGE_SNIPPET.format(repo=str(repo), method=method)
            p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               check=True)
            sec, rss, base, med, dens, cpu = map(float, p.stdout.split())
            runs[m].append({"seconds": sec, "peak_rss_mb": rss, "rss_before_mb": base,
                            "median_err_px": med, "density": dens, "cpu_seconds": cpu})
            print(f"  6 MP {m}: {sec:.1f} s (CPU {cpu:.1f} s), {rss:.0f} MB", file=sys.stderr,
                  flush=True)
    out = {}
    for m in methods:
        out[m] = min(runs[m], key=lambda r: r["seconds"])
        out[m]["peak_rss_mb"] = max(r["peak_rss_mb"] for r in runs[m])
    sg = out["opencv-sgbm"]["seconds"]
    print(f"\n6 MP synthetic pair (3000 x 2000, 256 disparities), one process per method, fastest "
          f"of {repeats} (peak RSS: the largest):\n")
    print("| method | seconds | time / SGBM | CPU s (all threads, of the fastest) | peak RSS MB "
          "| RSS before matching MB | median abs err px | density |")
    print("|---|---|---|---|---|---|---|---|")
    for m, r in out.items():
        print(f"| {m} | {r['seconds']:.1f} | {r['seconds'] / sg:.2f} | {r['cpu_seconds']:.1f} | "
              f"{r['peak_rss_mb']:.0f} | {r['rss_before_mb']:.0f} | {r['median_err_px']:.3f} | "
              f"{100 * r['density']:.1f} % |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="only 2014 scenes whose name contains this")
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--large-repeats", type=int, default=1)
    ap.add_argument("--baseline", type=Path, metavar="DIR",
                    help="also run the default method with the code of this checkout")
    ap.add_argument("--json", help="also write all numbers to this file")
    a = ap.parse_args()
    baseline = a.baseline.resolve() if a.baseline else None
    print(f"# bench_speed, {time.strftime('%Y-%m-%d %H:%M')}"
          + (f", baseline {baseline}" if baseline else "") + "\n")
    results = {"command": command_table(a.data, a.only, a.repeats, baseline)}
    if not a.skip_large:
        results["large"] = large_table(a.large_repeats, baseline)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
