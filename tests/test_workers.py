"""io/workers.parallel_map: results in job order whatever the number of workers, errors raised
in the caller (the per-capture stages rely on both)."""

from __future__ import annotations

import os

import pytest

from workflow.core.errors import InputError
from workflow.io.workers import parallel_map


def _square_after(k: int, spin: int) -> tuple[int, int]:
    # later jobs finish first (less spinning), so an order by completion would show
    total = 0
    for i in range(spin):
        total += i
    return k * k, os.getpid()


def _fail_on(k: int) -> int:
    if k == 2:
        raise InputError(f"job {k} failed", path="cap_02", fix="none")
    return k


def test_results_come_in_job_order_from_two_workers():
    jobs = [(k, 200_000 * (6 - k)) for k in range(6)]
    two = parallel_map(_square_after, jobs, workers=2)
    one = parallel_map(_square_after, jobs, workers=1)
    assert [r for r, _ in two] == [r for r, _ in one] == [k * k for k in range(6)]
    assert {pid for _, pid in one} == {os.getpid()}           # 1 worker: in this process
    assert os.getpid() not in {pid for _, pid in two}          # 2: forked processes


def test_a_workers_error_reaches_the_caller():
    with pytest.raises(InputError, match="job 2 failed"):
        parallel_map(_fail_on, [(k,) for k in range(4)], workers=2)
