"""Matches that SGM propagated from a neighbouring surface: can a rule find them, and does the fill
gain when they go (issue 14, fold A; docs/matching.md "Propagated matches")?

Two measures of whether a match is the pixel's own or its paths':

* path agreement: the winner of each of the eight SGM paths on its own (``L_r``, the paper's
  recursion with the shipped P1, P2 and edge-aware P2, each path over the whole image), and how
  many of the eight lie within 1 px of the eight-path winner. In an untextured region the paths
  from either side bring their neighbours' disparities and disagree;
* the pixel's own curve: ``C(d*) - min_{|d - d*| > 2} C(d)`` with ``C`` the mean census cost of
  the census window (9 x 7, no aggregation) at one disparity; positive where the pixel's own data
  prefer a disparity more than 2 px from the winner.

``save`` runs the default matcher (``window``) per visible Middlebury scene and stores its output,
the per-path winners and the own-curve margin. ``rules`` then prints, per rule and fold, the share
of the wrong matches (bad-2) it rejects, the share of the right ones it drops, and the default fill
(``mondrian.fill``) on the matches without them: bad-2 over all pixels with ground truth (missing =
bad), the rule "off" in the same run. Fold A = 2014 quarter + 2003, fold B = 2001 + 2005/06::

    nice .venv/bin/python bench/bench_propagated.py save /tmp/prop [--data ../shared/data]
    nice .venv/bin/python bench/bench_propagated.py rules /tmp/prop [--only Shelves]

Experimental code: the per-path sweep here is plain (one path at a time, costs recomputed), not the
shipped kernels, and stores 8 x H x W winners.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from fill_diagnosis import FOLDS, _scenes, classes

from workflow.core.sgm_kernels import _popcount, njit, p2_table, prange

#: (dy, dx) of the eight paths: left to right, right to left, down, up, the four diagonals.
DIRS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


@njit(cache=True)
def path_winners(code_l, code_r, grey, d_min, nd, bits, p1, p2, t_gl, dy, dx):
    """Winner (disparity index) of the single path ``(dy, dx)`` at every pixel (int16)."""
    h, w = code_l.shape
    p2t = p2_table(p1, p2, t_gl)
    prev = np.zeros((w, nd), np.int32)
    cur = np.zeros((w, nd), np.int32)
    mprev = np.zeros(w, np.int32)
    mcur = np.zeros(w, np.int32)
    win = np.full((h, w), -1, np.int16)
    cost = np.zeros(nd, np.int32)
    for i in range(h):
        y = i if dy >= 0 else h - 1 - i
        for j in range(w):
            x = j if dx >= 0 else w - 1 - j
            for d in range(nd):
                xr = x - d_min - d
                cost[d] = _popcount(code_l[y, x] ^ code_r[y, xr]) if 0 <= xr < w else bits
            px, py = x - dx, y - dy
            if dy == 0:                             # along the row: the previous column
                src, src_m, fresh = cur, mcur, j == 0
            else:
                src, src_m, fresh = prev, mprev, i == 0 or px < 0 or px >= w
            if fresh:
                for d in range(nd):
                    cur[x, d] = cost[d]
            else:
                m = src_m[px]
                jump = m + p2t[abs(np.int64(grey[y, x]) - np.int64(grey[py, px]))]
                for d in range(nd):
                    v = min(src[px, d], jump)
                    if d > 0:
                        v = min(v, src[px, d - 1] + p1)
                    if d < nd - 1:
                        v = min(v, src[px, d + 1] + p1)
                    cur[x, d] = cost[d] + v - m
            m = cur[x, 0]
            b = 0
            for d in range(nd):
                if cur[x, d] < m:
                    m = cur[x, d]
                    b = d
            mcur[x] = m
            win[y, x] = b
        prev, cur = cur, prev
        mprev, mcur = mcur, mprev
    return win


@njit(cache=True, parallel=True)
def own_margin(code_l, code_r, disp_int, d_min, n_disp, half_y, half_x, far):
    """``C(d*) - min_{|d - d*| > far} C(d)`` (bits; module doc), ``-inf`` where undefined.
    Only disparities whose partner window lies inside the right image count."""
    h, w = code_l.shape
    out = np.full((h, w), -np.inf, np.float32)
    for yu in prange(h):
        y = np.int64(yu)
        lo, hi = max(0, y - half_y), min(h, y + half_y + 1)
        col = np.zeros(w + 1, np.int64)
        at = np.full(w, -1, np.int64)
        best = np.full(w, 2 ** 40, np.int64)
        for di in range(n_disp):
            d = d_min + di
            for x in range(w):
                s = 0
                xr = x - d
                if 0 <= xr < w:
                    for yy in range(lo, hi):
                        s += _popcount(code_l[yy, x] ^ code_r[yy, xr])
                col[x + 1] = col[x] + s
            for x in range(w):
                kd = disp_int[y, x]
                x0, x1 = max(0, x - half_x), min(w, x + half_x + 1)
                if kd < 0 or x0 - d < 0 or x1 - 1 - d >= w:
                    continue
                s = col[x1] - col[x0]
                if di == kd:
                    at[x] = s
                elif abs(di - kd) > far and s < best[x]:
                    best[x] = s
        for x in range(w):
            if at[x] >= 0 and best[x] < 2 ** 40:
                n = (hi - lo) * (min(w, x + half_x + 1) - max(0, x - half_x))
                out[y, x] = np.float32((at[x] - best[x]) / n)
    return out


def save(out: Path, data: str, only: str) -> None:
    from workflow.core import sgm
    from workflow.core.sgm_options import SgmOptions
    from workflow.io.middlebury import load_scene

    out.mkdir(parents=True, exist_ok=True)
    o = SgmOptions()
    for fold, files in _scenes(data, only):
        t = time.time()
        s = load_scene(files)
        raw = sgm.aggregate(s.left, s.right, s.min_disp, s.max_disp, o)
        disp, conf = sgm.finish(raw, o)
        args = (raw["code_l"], raw["code_r"], raw["grey"], raw["min_disp"], raw["n_disp"],
                o.census_bits, o.p1_penalty, o.p2_penalty, o.p2_gradient_gl)
        wins = np.stack([path_winners(*args, dy, dx) for dy, dx in DIRS])
        margin = own_margin(raw["code_l"], raw["code_r"], raw["d_int"], raw["min_disp"],
                            raw["n_disp"], o.census_height_px // 2, o.census_width_px // 2, 2)
        np.savez_compressed(out / (s.name.replace("/", "__") + ".npz"), fold=fold, name=s.name,
                            disp=disp, conf=conf, d_int=raw["d_int"], wins=wins, margin=margin)
        print(f"{s.name}: {time.time() - t:.1f} s", file=sys.stderr, flush=True)


def _opened(mask, side):
    import cv2

    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN,
                            np.ones((side, side), np.uint8)).astype(bool)


def _agree(z):
    return (np.abs(z["wins"].astype(np.int32) - z["d_int"].astype(np.int32)[None]) <= 1).sum(0)


#: name -> (rejected mask, confidence factor or None) from the stored arrays.
RULES = {
    "off": lambda z: (np.zeros(z["disp"].shape, bool), None),
    "agree < 3": lambda z: (_agree(z) < 3, None),
    "agree < 4, opened 5x5": lambda z: (_opened(_agree(z) < 4, 5), None),
    "own margin > 0": lambda z: (z["margin"] > 0, None),
    "own margin > 0 and agree < 4": lambda z: ((z["margin"] > 0) & (_agree(z) < 4), None),
    "confidence x agree / 8": lambda z: (np.zeros(z["disp"].shape, bool), _agree(z) / 8.0),
    # the bound of any rejection rule: every wrong match rejected, every right one kept
    "oracle (every wrong match)": None,
}


def rules(cache: Path, data: str, only: str) -> None:
    from workflow.core.mondrian import fill, range_top
    from workflow.io.middlebury import load_scene

    stats = {name: {f: [] for f in FOLDS} for name in RULES}
    for fold, files in _scenes(data, only):
        path = cache / (files.name.replace("/", "__") + ".npz")
        if not path.exists():
            continue
        z, s = np.load(path), load_scene(files)
        has, gt = s.has_gt, np.where(s.has_gt, s.gt, 0)
        matched = np.isfinite(z["disp"]) & has
        wrong = matched & ~(np.abs(z["disp"] - gt) <= 2)
        right = matched & ~wrong
        for name, rule in RULES.items():
            rej, factor = rule(z) if rule is not None else (wrong, None)
            disp = np.where(rej, np.float32(np.inf), z["disp"]).astype(np.float32)
            conf = np.where(rej, np.float32(0), z["conf"]).astype(np.float32)
            if factor is not None:      # keep matched pixels matched (confidence 0 = filled)
                conf = np.where(conf > 0, np.maximum(conf * factor, 1e-3), 0).astype(np.float32)
            dense, src = fill(s.left, s.right, disp, conf, s.min_disp, range_top(s.max_disp))
            c = classes(dense, src, s)
            still = rej & wrong & ~(np.abs(dense - gt) <= 2)
            stats[name][fold].append((100 * (rej & wrong).sum() / max(wrong.sum(), 1),
                                      100 * (rej & right).sum() / max(right.sum(), 1),
                                      100 * still.sum() / max((rej & wrong).sum(), 1),
                                      c["all"], c["matched"]))
        print(f"{s.name}: " + ", ".join(f"{n} {v[fold][-1][3]:.2f}" for n, v in stats.items()),
              file=sys.stderr, flush=True)
    print("\n| rule | fold | wrong matches rejected % | right matches dropped % | rejected "
          "wrong still wrong after the fill % | fill bad-2 all % | of it matched % |")
    print("|---|---|---|---|---|---|---|")
    for name, per in stats.items():
        for f, rows in per.items():
            if rows:
                m = np.mean(np.array(rows), axis=0)
                print(f"| {name} | {f} | " + " | ".join(f"{v:.2f}" for v in m) + " |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("save", "rules"))
    ap.add_argument("cache")
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--only", default="")
    args = ap.parse_args(argv)
    (save if args.mode == "save" else rules)(Path(args.cache), args.data, args.only)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
