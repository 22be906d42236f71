"""The compiled SGM sweep (workflow.core.sgm_kernels via sgm.sgm_sweep) against a plain numpy
reference of the same eight-path recursion, exactly: the kernels compute in wrapping int16
and may be scheduled in any order, but every output array must equal the reference's bit for
bit (the kernel rewrite promised unchanged output)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from workflow.core import sgm

BIG = 30000


def _census_ref(grey, hw, hh):
    """Census codes, bits in row-major window order (the centre skipped), replicated border."""
    h, w = grey.shape
    pad = np.pad(grey, ((hh, hh), (hw, hw)), mode="edge")
    out = np.zeros((h, w), np.uint64)
    for dy in range(2 * hh + 1):
        for dx in range(2 * hw + 1):
            if dy == hh and dx == hw:
                continue
            darker = (pad[dy:dy + h, dx:dx + w] < grey).astype(np.uint64)
            out = (out << np.uint64(1)) | darker
    return out


def _popcount(v):
    return np.unpackbits(v.view(np.uint8).reshape(v.shape + (8,)), axis=-1).sum(-1)


def _row_cost(cl, cr, y, d_min, nd, bits):
    w = cl.shape[1]
    cost = np.full((w, nd), bits, np.int64)
    for d in range(nd):
        xr = np.arange(w) - d_min - d
        ok = (xr >= 0) & (xr < w)
        cost[ok, d] = _popcount(cl[y, ok] ^ cr[y, xr[ok]])
    return cost


def _p2(p1, p2, t_gl, a, b):
    """P2 across an intensity step, integer arithmetic as in the paper's adaptive form."""
    if t_gl <= 0:
        return np.full(np.shape(a), p2, np.int64)
    grad = np.abs(np.asarray(a, np.int64) - np.asarray(b, np.int64))
    return np.maximum(p1 + 1, (p2 * t_gl) // (t_gl + grad))


def _step(prev, mprev, cost, p1, p2e):
    """One path step for many pixels at once: rows of ``prev`` (n x D), minima ``mprev``."""
    n, nd = prev.shape
    pad = np.full((n, nd + 2), BIG, np.int64)
    pad[:, 1:-1] = prev
    v = np.minimum(np.minimum(pad[:, 1:-1], pad[:, :-2] + p1),
                   np.minimum(pad[:, 2:] + p1, (mprev + p2e)[:, None]))
    out = cost + v - mprev[:, None]
    return out, out.min(1)


def _vertical(cost, grey, y, dy, state, p1, p2, t_gl):
    """Vertical and two diagonal paths of row y from row y - dy (state None: first row)."""
    w, nd = cost.shape
    new = []
    for k, shift in enumerate((0, 1, -1)):          # source column x, x - 1, x + 1
        prev = np.zeros((w, nd), np.int64)
        mprev = np.zeros(w, np.int64)
        p2e = np.full(w, p2, np.int64)
        if state is not None:
            lp, mp = state[k]
            xs = np.arange(w) - shift
            ok = (xs >= 0) & (xs < w)
            prev[ok], mprev[ok] = lp[xs[ok]], mp[xs[ok]]
            p2e[ok] = _p2(p1, p2, t_gl, grey[y, ok], grey[y - dy, xs[ok]])
        new.append(_step(prev, mprev, cost, p1, p2e))
    return new


def _horizontal(cost, grey, y, p1, p2, t_gl):
    w, nd = cost.shape
    total = np.zeros((w, nd), np.int64)
    for order in (range(w), range(w - 1, -1, -1)):
        prev, m, px = np.zeros((1, nd), np.int64), np.zeros(1, np.int64), None
        for x in order:
            p2e = np.array([p2 if px is None else int(_p2(p1, p2, t_gl, grey[y, x],
                                                          grey[y, px]))])
            prev, m = _step(prev, m, cost[x][None], p1, p2e)
            total[x] += prev[0]
            px = x
    return total


def reference_sweep(cl, cr, grey, d_min, nd, bits, p1, p2, t_gl, edges, warmup):
    h, w = cl.shape
    disp_int = np.full((h, w), -1, np.int16)
    disp_sub = np.full((h, w), np.inf, np.float32)
    peak = np.zeros((h, w), np.float32)
    curv = np.zeros((h, w), np.float32)
    lr = np.full((h, w), np.inf, np.float32)
    for b in range(len(edges) - 1):
        y0, y1 = int(edges[b]), int(edges[b + 1])
        y_start, y_end = max(0, y0 - warmup), min(h, y1 + warmup)
        down, state = {}, None
        for y in range(y_start, y1):
            state = _vertical(_row_cost(cl, cr, y, d_min, nd, bits), grey, y, 1, state,
                              p1, p2, t_gl)
            down[y] = sum(s[0] for s in state)
        state = None
        for y in range(y_end - 1, y0 - 1, -1):
            cost = _row_cost(cl, cr, y, d_min, nd, bits)
            state = _vertical(cost, grey, y, -1, state, p1, p2, t_gl)
            if y >= y1:
                continue
            s = down[y] + sum(p[0] for p in state) + _horizontal(cost, grey, y, p1, p2, t_gl)
            s = s.astype(np.int16).astype(np.int64)       # the sums are kept in int16
            idx_r = np.full(w, -1)
            for xr in range(w):                         # right view: smallest d wins ties
                ds = [d for d in range(nd) if 0 <= xr + d_min + d < w]
                if ds:
                    vals = [s[xr + d_min + d, d] for d in ds]
                    idx_r[xr] = ds[int(np.argmin(vals))]
            for x in range(w):
                lo, hi = max(0, x - d_min - w + 1), min(nd - 1, x - d_min)
                if hi < lo:
                    continue
                row = s[x]
                bi = lo + int(np.argmin(row[lo:hi + 1]))
                c1 = int(row[bi])
                others = [int(row[d]) for d in range(lo, hi + 1) if abs(d - bi) > 1]
                disp_int[y, x] = bi
                sub = 0.0
                if lo < bi < hi:
                    cm, cp = float(row[bi - 1]), float(row[bi + 1])
                    den = cm + cp - 2.0 * c1
                    if den > 0:
                        sub = min(max((cm - cp) / (2.0 * den), -0.5), 0.5)
                        curv[y, x] = den / max(cm + cp, 1.0)
                disp_sub[y, x] = np.float32(d_min + bi + sub)
                if others:
                    c2 = min(others)
                    peak[y, x] = (c2 - c1) / max(float(c2), 1.0)
                xr = x - d_min - bi
                if idx_r[xr] >= 0:
                    lr[y, x] = abs(idx_r[xr] - bi)
    return disp_int, disp_sub, peak, curv, lr


def _pair(h, w, shift, seed):
    """A random-dot-like textured pair with a step in disparity, some flat rows; seed < 0: a
    flat pair (grey 128) with one textured square, where the sums tie between disparities
    and only the tie rules decide (smallest d, in both views)."""
    import cv2

    if seed < 0:
        left, right = _pair(h, w, shift, -seed)
        flat_l = np.full_like(left, 128)
        flat_r = flat_l.copy()
        flat_l[h // 3:2 * h // 3, w // 3:2 * w // 3] = left[h // 3:2 * h // 3, w // 3:2 * w // 3]
        flat_r[h // 3:2 * h // 3, w // 3 - shift:2 * w // 3 - shift] = \
            left[h // 3:2 * h // 3, w // 3:2 * w // 3]
        return flat_l, flat_r

    rng = np.random.RandomState(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h, w + 32)).astype(np.float32), (0, 0), 1.0)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    left = tex[:, :w].copy()
    right = tex[:, shift:shift + w].copy()
    right[:, w // 2:] = tex[:, shift + 3 + w // 2:shift + 3 + w]   # a nearer right half
    left[h // 3:h // 3 + 4] = 128                                 # flat rows: ties
    right[h // 3:h // 3 + 4] = 128
    return left, right


NAMES = ("disp_int", "disp_sub", "peak", "curv", "lr_diff")


def _check(case, budget):
    h, w, d_min, nd, seed = case
    left, right = _pair(h, w, d_min + 4, seed)
    cl, cr = sgm.census_codes(left, 4, 3), sgm.census_codes(right, 4, 3)
    assert np.array_equal(cl, _census_ref(left, 4, 3))
    assert np.array_equal(cr, _census_ref(right, 4, 3))
    p1, p2, t_gl = 15, 124, 16          # the defaults of a 9 x 7 census (62 bits)
    edges = sgm.band_edges(h)
    ref = reference_sweep(cl, cr, left, d_min, nd, 62, p1, p2, t_gl, edges, sgm.WARMUP_ROWS)
    got = sgm.sgm_sweep(cl, cr, left, d_min, nd, 62, p1, p2, t_gl, edges, sgm.WARMUP_ROWS,
                        budget_bytes=budget)
    for name, a, b in zip(NAMES, ref, got):
        assert a.dtype == b.dtype, name
        assert np.array_equal(a, b), f"{name}: {int((a != b).sum())} pixels differ"


@pytest.mark.parametrize("seed", [0, -2])
@pytest.mark.parametrize("budget", [sgm.SWEEP_BUDGET_BYTES, 1])
def test_sweep_equals_reference_one_band(budget, seed):
    # 64 x 48, 16 disparities: one band; budget 1 forces the row-split schedule
    _check((48, 64, 0, 16, seed), budget)


@pytest.mark.slow
@pytest.mark.parametrize("budget", [sgm.SWEEP_BUDGET_BYTES, 1])
def test_sweep_equals_reference_two_bands(budget):
    # 130 rows: two bands with warm-up rows; d_min = 2 shifts the search range
    _check((130, 56, 2, 12, 1), budget)


@pytest.mark.slow
def test_sweep_reuses_band_buffers_exactly():
    # 260 rows: four bands, so with two threads each thread's buffer of downward sums holds a
    # band before the next one (stale sums there must never be read); one thread: all four
    _check((260, 40, 1, 8, 2), sgm.SWEEP_BUDGET_BYTES)


@pytest.mark.slow
def test_sweep_is_independent_of_thread_count(tmp_path):
    """NUMBA_NUM_THREADS = 1 and 16 (and both schedules) give the same bytes."""
    code = (
        "import sys, hashlib, numpy as np\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})\n"
        "from workflow.core import sgm\n"
        "rng = np.random.RandomState(3)\n"
        "import cv2\n"
        "t = cv2.GaussianBlur(rng.uniform(0, 255, (300, 260)).astype(np.float32), (0, 0), 1)\n"
        "t = cv2.normalize(t, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)\n"
        "l, r = np.ascontiguousarray(t[:, :220]), np.ascontiguousarray(t[:, 9:229])\n"
        "cl, cr = sgm.census_codes(l, 4, 3), sgm.census_codes(r, 4, 3)\n"
        "for b in (sgm.SWEEP_BUDGET_BYTES, 1):\n"
        "    out = sgm.sgm_sweep(cl, cr, l, 0, 32, 62, 15, 124, 16, sgm.band_edges(300),\n"
        "                        sgm.WARMUP_ROWS, budget_bytes=b)\n"
        "    print(hashlib.sha256(b''.join(a.tobytes() for a in out)).hexdigest())\n")
    digests = []
    for threads in ("1", "16"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True)
        digests += p.stdout.split()
    assert len(digests) == 4 and len(set(digests)) == 1, digests


def _match_cost_ref(cl, cr, d_int, d_min, half):
    """Mean census cost of the window at the centre's disparity, pixel by pixel in Python."""
    h, w = cl.shape
    out = np.full((h, w), np.inf, np.float32)
    for y in range(h):
        for x in range(w):
            if d_int[y, x] < 0:
                continue
            d = d_min + int(d_int[y, x])
            bits = [bin(int(cl[yy, xx]) ^ int(cr[yy, xx - d])).count("1")
                    for yy in range(max(0, y - half), min(h, y + half + 1))
                    for xx in range(max(0, x - half), min(w, x + half + 1)) if 0 <= xx - d < w]
            if bits:
                out[y, x] = sum(bits) / len(bits)
    return out


def test_match_cost_and_pair_against_python():
    """sgm.match_cost, and match_cost_pair (the sub-pixel parabola's costs at d - 1 and d + 1 in
    one pass), against a pixel-by-pixel reference: no winner (-1), winner 0 (no d - 1),
    partners off either side of the right image."""
    rng = np.random.default_rng(5)
    h, w, nd, d_min = 23, 41, 12, 3
    cl = rng.integers(0, 2**62, (h, w), dtype=np.uint64)
    cr = rng.integers(0, 2**62, (h, w), dtype=np.uint64)
    d_int = rng.integers(-1, nd, (h, w)).astype(np.int16)
    d_int[:, :2] = 0
    assert sgm.match_cost(cl, cr, d_int, d_min, 2).tobytes() == \
        _match_cost_ref(cl, cr, d_int, d_min, 2).tobytes()
    lo, hi = sgm.match_cost_pair(cl, cr, d_int, d_min, 2)
    for got, k in ((lo, -1), (hi, 1)):
        want = _match_cost_ref(cl, cr, np.where(d_int >= 0, d_int + k, -1), d_min, 2)
        assert got.tobytes() == want.tobytes()
    # no winner or no d - 1: inf; the left columns' partners all lie off the right image
    assert np.isinf(lo[d_int <= 0]).all() and np.isinf(hi[d_int < 0]).all()
    assert np.isfinite(lo).mean() > 0.5 and np.isinf(hi[:, :2]).all()
    # runs of one winner along the rows (match_cost slides its sums by a column), broken by
    # -1, reaching both borders and partners off the right image
    runs = np.repeat(rng.integers(-1, nd, (h, 6)), 7, axis=1)[:, :w].astype(np.int16)
    assert (runs[:, 1:] == runs[:, :-1]).mean() > 0.8
    assert sgm.match_cost(cl, cr, runs, d_min, 2).tobytes() == \
        _match_cost_ref(cl, cr, runs, d_min, 2).tobytes()
    assert sgm.match_cost(cl, cr, runs, -4, 3).tobytes() == \
        _match_cost_ref(cl, cr, runs, -4, 3).tobytes()


def test_numba_start_up_patches_follow_the_locked_numba():
    """The start-up patches reach into numba's internals and were checked on one release only
    (numba_startup.PATCHED_NUMBA): the lock must pin that release, so that an upgrade of the lock
    is a deliberate recheck, and the patches are on exactly when that release is installed."""
    import re
    from pathlib import Path

    import numba
    from numba.core import caching, codegen

    from workflow.core import numba_startup

    lock = (Path(__file__).resolve().parents[1] / "requirements.lock").read_text()
    pinned = re.search(r"^numba==(\S+)$", lock, re.M).group(1)
    assert pinned == numba_startup.PATCHED_NUMBA
    on = numba.__version__ == numba_startup.PATCHED_NUMBA
    assert getattr(caching.Cache.load_overload, "without_refresh", False) is on
    assert getattr(codegen.JitEngine, "symbols_on_demand", False) is on


def test_kernels_import_in_a_process_with_threads_running():
    """Where other threads run (a dask worker, a GUI), the scipy-free import of numba is skipped
    (its import block is process-wide); the release check must still find numba, and the
    kernels must import and run."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import threading, time\n"
            "t = threading.Thread(target=time.sleep, args=(2,)); t.start()\n"
            "import numpy as np\n"
            "from workflow.core import sgm_kernels\n"
            "from numba import njit\n"
            "print(sgm_kernels.BIG, njit(lambda a: a.sum())(np.arange(3)))\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(root)}, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["30000", "3"]


def test_noise_median_from_the_histogram_is_numpys():
    """sgm._median (the median of a uint8 image's |second differences| from their histogram,
    for noise_sigma) is np.median's value and type, for odd and even counts, noise and
    texture; non-integral values go to np.median itself."""
    rng = np.random.default_rng(0)
    for shape in [(7, 9), (8, 10), (60, 91)]:
        for g in (rng.integers(0, 256, shape).astype(np.uint8),
                  np.clip(rng.normal(128, 3, shape), 0, 255).astype(np.uint8)):
            second = np.abs(sgm.second_difference(g)[:, 1:-1])
            want, got = np.median(second), sgm._median(second, True)
            assert got == want and type(got) is type(want)
    x = rng.normal(0, 1, 101).astype(np.float32)
    assert sgm._median(x, False) == np.median(x)
