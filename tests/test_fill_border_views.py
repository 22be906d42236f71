"""The border fill's ownership test (workflow.core.fill_border._stolen_runs): a false run in the
left-border strip that took the right view's columns from the true surface is dropped, a true
run beside a nearer surface's occluded band is kept; exact synthetic truth."""

from __future__ import annotations

import numpy as np

from workflow.core.fill_border import fill_unmatchable

H, W, TEX_W = 40, 200, 320


def _texture(rng) -> np.ndarray:
    """A random grey texture, 3 x 3 box-blurred (image-like, every census window distinctive),
    wider than the image so that a surface shows texture wherever the right view looks."""
    t = rng.integers(0, 256, (H, TEX_W)).astype(np.float64)
    t = (t + np.roll(t, 1, 1) + np.roll(t, -1, 1)) / 3
    t = (t + np.roll(t, 1, 0) + np.roll(t, -1, 0)) / 3
    return t


def render(layers, rng, noise=1.0):
    """Left and right views of fronto-parallel surfaces ``[(d, x0, x1), ...]`` (the surface at
    disparity ``d`` covers left columns ``x0 .. x1 - 1``; nearer ones win in the right view);
    surface texture in left-view coordinates, so the right pixel ``u`` shows ``tex[u + d]``."""
    left = np.zeros((H, W))
    right = np.full((H, W), -1.0)
    front = np.full(W, -np.inf)
    for d, x0, x1 in layers:
        tex = _texture(rng)
        left[:, x0:x1] = tex[:, x0:x1]
        for u in range(W):
            x = u + d
            if x0 <= x < x1 and d > front[u]:
                right[:, u], front[u] = tex[:, x], d
    right[right < 0] = rng.integers(0, 256, (right < 0).sum())   # what the left view misses
    noisy = [np.clip(v + rng.normal(0, noise, v.shape), 0, 255).astype(np.uint8)
             for v in (left, right)]
    return noisy[0], noisy[1]


def _bad2(out, truth, cols):
    return float((np.abs(out[:, cols] - truth[:, cols]) > 2).mean())


def _with_and_without_views(dense, runs, left, right):
    """The border step on ``dense`` with the kept runs ``[(x0, x1), ...]`` on every row (no
    planed pixels, one segment): ``(without the views, with them, changed with them)``."""
    kept = np.zeros((H, W), bool)
    for x0, x1 in runs:
        kept[:, x0:x1] = True
    args = (dense, kept, 10, 63)
    kw = {"planed": np.zeros((H, W), bool), "labels": np.zeros((H, W), np.int32)}
    old, _ = fill_unmatchable(*args, **kw)
    new, changed = fill_unmatchable(*args, **kw, left=left, right=right)
    return old, new, changed


def test_false_run_in_the_strip_is_dropped():
    """One surface at 40 px; left of x = 40 its partner lies left of the right image. The
    matcher (searching d <= x there) matched x = 15..30 to 12 px (right columns 3..18, which
    show the surface's x = 43..58), so those true pixels failed their left-right check: a gap
    until the kept surface resumes at x = 60. Under the next run's plane the gap matches the
    right columns exactly, the false run does not: it must go, and the whole strip read 40.
    Without the views (the old code) the false run stays and is extended into the zone."""
    rng = np.random.default_rng(3)
    left, right = render([(40, 0, W)], rng)
    truth = np.full((H, W), 40.0, np.float32)
    dense = truth.copy()
    dense[:, :60] = 12.0                       # false run, its extension and the gap
    old, new, changed = _with_and_without_views(dense, [(15, 31), (60, W)], left, right)
    strip = slice(0, 60)
    # measured 100 %: the false run stays and is continued over the zone and the gap; the
    # bound only asks for more than the run itself (16 of the 60 columns)
    assert _bad2(old, truth, strip) > 0.4
    # every strip pixel now reads the surface (plane through exact anchors: no error at all
    # beyond float rounding; 2 px is the benchmark's bad-2)
    assert _bad2(new, truth, strip) == 0.0
    assert changed[:, 15:31].all()
    assert np.isfinite(new).all() and new.min() >= 10 and new.max() <= 63


def test_true_run_beside_an_occluded_band_is_kept():
    """The geometry the test must not confuse: a far surface at 12 px left of x = 70, a near
    one at 40 px from there. The far surface is seen at x = 12..41 and hidden in the right view
    over x = 42..69 (the near surface's 28 px band). Its kept run has the same ordering as the
    false run above (a gap, then a nearer run); here the gap does not match the run's right
    columns under the near plane (they show the far surface), so the run stays."""
    rng = np.random.default_rng(4)
    left, right = render([(12, 0, 70), (40, 70, W)], rng)
    truth = np.full((H, W), 40.0, np.float32)
    truth[:, :70] = 12.0
    dense = truth.copy()
    dense[:, 42:70] = 26.0                     # the occluded band: a guess
    old, new, _ = _with_and_without_views(dense, [(15, 42), (70, W)], left, right)
    assert np.array_equal(new, old)
    assert _bad2(new, truth, slice(0, 42)) == 0.0


def test_bands_give_the_same_bytes_with_views():
    """With the views, band by band (with the larger halo) gives the whole-image bytes; the
    false runs sit on rows that cross the band edges."""
    rng = np.random.default_rng(6)
    left, right = render([(40, 0, W)], rng)
    truth = np.full((H, W), 40.0, np.float32)
    dense = truth + rng.normal(0, 0.2, truth.shape).astype(np.float32)
    kept = rng.random((H, W)) > 0.1
    kept[:, :15] = False
    dense[5:33, :60] = 12.0
    kept[5:33, 31:60] = False
    kept[5:33, 15:31] = True
    planed = ~kept & (rng.random((H, W)) > 0.5)
    labels = (np.arange(W)[None] // 31 + np.arange(H)[:, None] // 9 * 7).astype(np.int32)
    whole = fill_unmatchable(dense, kept, 10, 63, planed=planed, labels=labels, left=left,
                             right=right)
    assert whole[1][5:33, 15:31].all()         # the false runs went in every band
    for band in (1, 7, 16, 39):
        out, changed = fill_unmatchable(dense, kept, 10, 63, planed=planed, labels=labels,
                                        band_rows=band, left=left, right=right)
        assert out.tobytes() == whole[0].tobytes() and np.array_equal(changed, whole[1])


def _strip_codes(left, right, max_disp):
    from workflow.core.fill_border import census_strip

    return census_strip(left, right, max_disp)


def test_ownership_census_runs_in_forked_workers_after_the_parent_used_threads():
    """The plane fill runs in forked workers (io/workers.py) after the match stage ran numba's
    parallel kernels in the parent; with numba's OpenMP layer a parallel kernel in such a child
    aborts it (this broke every multi-capture project), so the border step's census must be
    the serial one, and give the matcher's bits."""
    from workflow.core.sgm import census_codes
    from workflow.io.workers import parallel_map

    rng = np.random.default_rng(5)
    left, right = render([(12, 0, W)], rng)
    parent = census_codes(left, 4, 3)                   # the parent starts numba's threads
    got = parallel_map(_strip_codes, [(left, right, 12.0)] * 2, workers=2)
    for codes_l, _ in got:
        assert np.array_equal(codes_l, parent[:, :codes_l.shape[1]])


def _false_patch(rng, unreadable_rows=None, holes_rows=None):
    """The geometry of test_false_run_in_the_strip_is_dropped on every row: one surface at
    40 px, a false run x = 15..30 at 12 px, the gap to x = 60. ``unreadable_rows``: there the
    gap's left-view pixels are noise (its contest is lost by the true surface on those rows
    alone); ``holes_rows``: there the false run is broken into pieces shorter than ``run_px``
    (no contest of their own)."""
    left, right = render([(40, 0, W)], rng)
    if unreadable_rows is not None:
        left[unreadable_rows, 31:60] = rng.integers(0, 256, left[unreadable_rows, 31:60].shape)
    truth = np.full((H, W), 40.0, np.float32)
    dense = truth.copy()
    dense[:, :60] = 12.0
    kept = np.zeros((H, W), bool)
    kept[:, 15:31] = kept[:, 60:] = True
    if holes_rows is not None:
        kept[holes_rows, 19:31:4] = False      # pieces of 4, 3, 3 and 2 px (run_px = 5)
    kw = {"planed": np.zeros((H, W), bool), "labels": np.zeros((H, W), np.int32),
          "left": left, "right": right}
    return dense, kept, truth, kw


def _streak_rows(out, truth):
    """Rows where some pixel of the false run's columns is off by more than 2 px (bad-2)."""
    return np.nonzero((np.abs(out[:, :31] - truth[:, :31]) > 2).any(1))[0].tolist()


def test_false_patch_goes_whole_not_row_by_row(monkeypatch):
    """A false patch is one decision across its rows. On rows 12..19 the gap cannot be read
    (noise in the left view), so there the run wins its own row's contest: deciding row by row
    (each run its own patch) keeps it on some of those rows, a horizontal streak of the false
    12 px across the true 40 px surface. Summed over the patch the true surface owns the
    columns, and every row reads 40."""
    from workflow.core import fill_border

    dense, kept, truth, kw = _false_patch(np.random.default_rng(3), unreadable_rows=slice(12, 20))
    out, _ = fill_unmatchable(dense, kept, 10, 63, **kw)
    assert _streak_rows(out, truth) == []      # exact planes: no pixel off by 2 px
    monkeypatch.setattr(fill_border, "_patches",
                        lambda cand, d, rid, tol_px: np.arange(int(rid.max()) + 1))
    row_by_row, _ = fill_unmatchable(dense, kept, 10, 63, **kw)
    # measured rows 14..18: the noise rows whose census windows see no clean gap row
    assert len(_streak_rows(row_by_row, truth)) >= 3


def test_short_pieces_of_a_false_patch_go_with_it():
    """On rows 10..13 the false run is broken into pieces shorter than ``run_px``: they hold
    no contest, but they are the same surface (within ``tol_px`` of the rows above and below),
    so they go with the patch that lost; otherwise they stay as 12 px dots on those rows."""
    dense, kept, truth, kw = _false_patch(np.random.default_rng(3), holes_rows=slice(10, 14))
    out, _ = fill_unmatchable(dense, kept, 10, 63, **kw)
    assert _streak_rows(out, truth) == []
