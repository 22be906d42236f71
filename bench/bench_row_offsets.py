"""Rows that do not line up: the visible Middlebury scenes with their right view offset by a known
number of rows, matched with and without the row correction, SGBM in the same run.

For each scene of the two cross-validation folds (fold A = middlebury_2014_quarter +
middlebury_2003, fold B = middlebury_2001 + middlebury_2005_2006_third, as in bench_crossval.py)
and each offset ``s`` of ``--shifts`` the right view is resampled (Lanczos) so that its row ``y``
shows what was at ``y + s`` (``s = 0``: the pair as it is, whose own offsets are those of its
calibration: MiddEval3's 2014 pairs are imperfectly rectified, up to 0.48 px). Then, per scene:

* ``opencv-sgbm``, non-occluded bad-2 (missing = bad);
* ``window`` with ``row_correction_px: 0`` (never) and with the default, non-occluded bad-2;
* ``window-planefill`` the same two ways, bad-2 over all pixels with ground truth;

and the seconds of each call (in process, one call each, so only a rough guide; the whole
command's time is bench_speed.py's). The tables print fold means per offset, and the scenes the
default corrected at offset 0. Usage::

    nice .venv/bin/python bench/bench_row_offsets.py [--shifts 0,0.25,0.5,1] [--only Teddy]
        [--data ../shared/data] [--json out.jsonl]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from fill_diagnosis import _scenes  # noqa: E402

from workflow.core.stereo_methods import METHODS  # noqa: E402
from workflow.io.middlebury import load_scene  # noqa: E402


def _bad2(disp, scene, nonocc: bool) -> float:
    m = scene.has_gt & (scene.nonocc if nonocc else True)
    with np.errstate(invalid="ignore"):
        bad = m & ~(np.abs(disp - np.where(m, scene.gt, 0)) <= 2)
    return 100.0 * float(bad.sum()) / max(int(m.sum()), 1)


def _offset(right, s: float):
    import cv2

    if s == 0:
        return right
    h, w = right.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return cv2.remap(right, xx, yy + np.float32(s), cv2.INTER_LANCZOS4,
                     borderMode=cv2.BORDER_REPLICATE)


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def run(data: str, only: str, shifts, out=None) -> list[dict]:
    rows = []
    for fold, files in _scenes(data, only):
        s = load_scene(files)
        for sh in shifts:
            right = _offset(s.right, sh)
            args = (s.left, right, s.min_disp, s.max_disp)
            sg, t_sg = _timed(METHODS["opencv-sgbm"], *args)
            w0, t_w0 = _timed(METHODS["window"], *args, row_correction_px=0)
            w1, t_w1 = _timed(METHODS["window"], *args)
            f0, t_f0 = _timed(METHODS["window-planefill"], *args, row_correction_px=0)
            f1, t_f1 = _timed(METHODS["window-planefill"], *args)
            rec = dict(scene=s.name, fold=fold, shift=sh,
                       sgbm=_bad2(sg.disparity, s, True), window_off=_bad2(w0.disparity, s, True),
                       window_on=_bad2(w1.disparity, s, True),
                       fill_off=_bad2(f0.disparity, s, False), fill_on=_bad2(f1.disparity, s, False),
                       seconds=dict(sgbm=t_sg, window_off=t_w0, window_on=t_w1, fill_off=t_f0,
                                    fill_on=t_f1),
                       rows=f1.rows)
            rows.append(rec)
            if out is not None:
                out.write(json.dumps(rec) + "\n")
                out.flush()
            applied = bool(f1.rows and f1.rows["applied"])
            print(f"  {s.name} offset {sh:g}: sgbm {rec['sgbm']:.2f}, window {rec['window_off']:.2f}"
                  f" -> {rec['window_on']:.2f}, fill {rec['fill_off']:.2f} -> {rec['fill_on']:.2f}"
                  f"{' (lined up)' if applied else ''}", file=sys.stderr, flush=True)
    return rows


def report(rows: list[dict]) -> None:
    print("Fold means (non-occluded bad-2 for SGBM and window, bad-2 over all GT pixels for "
          "window-planefill; %, missing = bad; 'on' = the default row correction):\n")
    print("| offset (px) | fold | SGBM | window, off | window, on | window-planefill, off | "
          "window-planefill, on | pairs lined up | seconds on / off (window-planefill) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for sh in sorted({r["shift"] for r in rows}):
        for fold in ("A", "B"):
            sel = [r for r in rows if r["shift"] == sh and r["fold"] == fold]
            if not sel:
                continue
            m = {k: np.mean([r[k] for r in sel]) for k in
                 ("sgbm", "window_off", "window_on", "fill_off", "fill_on")}
            lined = sum(bool(r["rows"] and r["rows"]["applied"]) for r in sel)
            t = sum(r["seconds"]["fill_on"] for r in sel) / sum(r["seconds"]["fill_off"]
                                                                for r in sel)
            print(f"| {sh:g} | {fold} ({len(sel)}) | {m['sgbm']:.2f} | {m['window_off']:.2f} | "
                  f"{m['window_on']:.2f} | {m['fill_off']:.2f} | {m['fill_on']:.2f} | {lined} | "
                  f"{t:.2f} |")
    print("\nScenes lined up as they are (offset 0): measured RMS of the rows' field, rounds\n")
    for r in rows:
        if r["shift"] == 0 and r["rows"] and r["rows"]["applied"]:
            print(f"- {r['scene']}: {r['rows']['first_rms_px']:.3f} px, {r['rows']['rounds']} "
                  f"round(s); window {r['window_off']:.2f} -> {r['window_on']:.2f}, "
                  f"window-planefill {r['fill_off']:.2f} -> {r['fill_on']:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--only", default="")
    ap.add_argument("--shifts", default="0,0.25,0.5,1")
    ap.add_argument("--json", default=None, help="also write one JSON line per scene and offset")
    a = ap.parse_args(argv)
    shifts = [float(v) for v in a.shifts.split(",")]
    with (open(a.json, "w") if a.json else open("/dev/null", "w")) as out:
        rows = run(a.data, a.only, shifts, out)
    report(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
