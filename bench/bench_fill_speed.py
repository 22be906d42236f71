"""Time of the plane fill (core.mondrian.fill) on the Middlebury scenes, and whether a code change
left its output byte-identical, with OpenCV SGBM (3-way) timed in the same process.

Two steps, so that an old and a new checkout fill exactly the same matcher outputs::

    # 1. with the reference code: run the matchers once, store their outputs and the fill's
    PYTHONPATH=OLD python bench/bench_fill_speed.py save /tmp/fill_ref
    # 2. with any code: fill the stored matcher outputs, compare bytes, time (min of --reps)
    PYTHONPATH=NEW python bench/bench_fill_speed.py check /tmp/fill_ref [--reps 2]
    PYTHONPATH=OLD python bench/bench_fill_speed.py check /tmp/fill_ref      # the old times

``check`` prints one line per scene and method (fill wall seconds, fill CPU seconds of all
threads, identical or not) and the means, and exits 1 when any output differs. The first fill
of the process is run once untimed (numba loads its cached kernels on first use).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

#: the dense methods checked and the matcher each one fills
METHODS = {"sgm-planefill": "sgm-census", "window-planefill": "window"}


def _scenes(data: str, only: str | None):
    from workflow.io.middlebury import find_scenes, load_scene

    for f in find_scenes(data):
        if only is None or only in f.name:
            yield load_scene(f)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("save", "check"))
    ap.add_argument("folder", type=Path)
    ap.add_argument("--data", default=os.environ.get("WORKFLOW_SHARED_DATA", "../shared/data"))
    ap.add_argument("--only", help="scenes whose name contains this")
    ap.add_argument("--reps", type=int, default=1)
    a = ap.parse_args(argv)
    from workflow.core.mondrian import fill, range_top
    from workflow.core.stereo_methods import METHODS as ALL

    a.folder.mkdir(parents=True, exist_ok=True)
    warm, differ, tot = False, 0, {}
    for sc in _scenes(a.data, a.only):
        tag = sc.name.replace("/", "_")
        for meth, base in METHODS.items():
            f = a.folder / f"{tag}__{meth}.npz"
            if a.mode == "save":
                r = ALL[base](sc.left, sc.right, sc.min_disp, sc.max_disp)
                conf = r.confidence
                dense, source = fill(sc.left, sc.right, r.disparity, conf, sc.min_disp,
                                     range_top(sc.max_disp))
                np.savez(f, disparity=r.disparity, dense=dense, source=source,
                         confidence=conf if conf is not None else np.zeros(0, np.float32))
                print(f"saved {f.name}")
                continue
            z = np.load(f)
            conf = z["confidence"] if z["confidence"].size else None
            args = (sc.left, sc.right, z["disparity"], conf, sc.min_disp, range_top(sc.max_disp))
            if not warm:
                fill(*args)
                warm = True
            wall, cpu = np.inf, np.inf
            for _ in range(a.reps):
                t, c = time.perf_counter(), time.process_time()
                dense, source = fill(*args)
                wall = min(wall, time.perf_counter() - t)
                cpu = min(cpu, time.process_time() - c)
            same = dense.tobytes() == z["dense"].tobytes() and \
                source.tobytes() == z["source"].tobytes()
            differ += not same
            t = tot.setdefault(meth, [0.0, 0.0, 0])
            t[0], t[1], t[2] = t[0] + wall, t[1] + cpu, t[2] + 1
            print(f"{sc.name:42s} {meth:17s} {wall:6.3f} s  cpu {cpu:6.3f} s  "
                  f"{'identical' if same else 'DIFFERS'}")
        if a.mode == "check":
            t0 = time.perf_counter()
            ALL["opencv-sgbm"](sc.left, sc.right, sc.min_disp, sc.max_disp)
            t = tot.setdefault("opencv-sgbm", [0.0, 0.0, 0])
            t[0], t[2] = t[0] + time.perf_counter() - t0, t[2] + 1
    for meth, (wall, cpu, n) in tot.items():
        print(f"mean {meth}: {wall / n:.3f} s" + (f", cpu {cpu / n:.3f} s" if cpu else "") +
              f" over {n} scenes")
    if a.mode == "check":
        print("all identical" if not differ else f"{differ} outputs differ")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
