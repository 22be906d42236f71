"""File locks: the one helper for every lock the package takes, built on ``filelock``.

* :func:`locked` -- wait for an exclusive lock for a ``with`` block (the calibration session
  cache's ``work/calibrate.lock``, the synthetic session images' ``work/synth.lock``), saying
  once who holds it, and for at most :data:`WAIT_S` seconds.
* :func:`try_lock` -- take the lock now or raise :class:`Busy` naming the holder's pid, which a
  holder writes into the lock file (the project's ``work/.run.lock``: one run at a time).

The locks are ``flock(2)`` locks on an open file (filelock's Unix lock): the kernel drops one when
the holding process exits, however it exits (``kill -9`` included), so there is never a stale lock
to clean up. The lock file itself stays in place.

The holder record. The holder writes ``PID START`` into the lock file (``START``: the process's
start time in clock ticks since boot, ``/proc/PID/stat`` field 22, so a reused pid is not taken
for the holder) and empties the file when it releases the lock. A record found when the lock is
taken therefore means its holder ended without releasing it (killed); the new holder takes the
lock over and says so in one line naming the old pid.

Child processes. A program started by ``subprocess`` / ``exec`` never holds the lock: filelock
opens the descriptor close-on-exec (``os.open`` descriptors are not inheritable, PEP 446). A
*forked* child (multiprocessing's ``fork`` start, the synthetic renderer's worker pool) gets a
copy of every descriptor, and a flock lock belongs to the open file that all the copies share:
it would stay held while any copy is open, so a worker left running after ``kill -9`` of its
parent would keep the project locked. filelock closes its lock descriptors in the child right
after ``fork()`` (an ``os.register_at_fork`` hook), so a lock stays with the process that took
it and is free once that process is gone, even while its workers run on
(tests/test_locks.py checks both cases).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Self

import filelock

from ..core.errors import LockedError


class Busy(Exception):
    """The lock is held elsewhere; ``holder`` is the pid written in the lock file (or ``?``)."""

    def __init__(self, path: Path, holder: str):
        self.path, self.holder = path, holder
        super().__init__(f"{path} is locked by pid {holder}")


class Lock:
    """A held lock: release it with :meth:`close` or by leaving a ``with`` block."""

    def __init__(self, lock: filelock.BaseFileLock):
        self._lock = lock

    def close(self) -> None:
        if self._lock.is_locked:
            _clear_record(Path(self._lock.lock_file))
            self._lock.release(force=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


def _new(path: Path) -> filelock.BaseFileLock:
    path.parent.mkdir(parents=True, exist_ok=True)
    # thread_local=False: the lock belongs to the process (a run may release it from another
    # thread than the one that took it)
    return filelock.FileLock(path, thread_local=False)


#: how long :func:`locked` waits for another holder, seconds (a full synthetic calibration
#: session renders in about 2 minutes on two cores); ``WORKFLOW_LOCK_WAIT_S`` overrides it
WAIT_S = 900.0


def wait_s() -> float:
    try:
        return float(os.environ.get("WORKFLOW_LOCK_WAIT_S", WAIT_S))
    except ValueError:
        return WAIT_S


def _start_ticks(pid: int) -> str:
    """Start time of process ``pid`` (clock ticks since boot; "" where /proc cannot tell)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    return stat.rsplit(")", 1)[-1].split()[19]  # field 22; the name in () may hold spaces


def _record(path: Path) -> list[str]:
    try:
        return path.read_text().split()
    except OSError:
        return []


def _holder(path: Path) -> str:
    rec = _record(path)
    return rec[0] if rec else "?"


def _record_pid(path: Path) -> None:
    """Write this process's record, first telling in one line of a holder that died holding it."""
    rec = _record(path)
    if rec and rec[0].isdigit() and int(rec[0]) != os.getpid():
        alive = _start_ticks(int(rec[0]))
        if not alive or (len(rec) > 1 and alive != rec[1]):
            print(f"workflow: process {rec[0]} ended without releasing {path}; taking it over",
                  file=sys.stderr, flush=True)
    with open(path, "r+") as fh:
        fh.truncate(0)
        fh.write(f"{os.getpid()} {_start_ticks(os.getpid())}".strip())


def _clear_record(path: Path) -> None:
    """Empty the holder record before releasing (an empty file = released cleanly)."""
    try:
        with open(path, "r+") as fh:
            fh.truncate(0)
    except OSError:
        pass


@contextmanager
def locked(path: str | os.PathLike, what: str = "", *,
           timeout_s: float | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed) for the ``with`` block, waiting
    for other holders first: one line on stderr names the holder's pid and ``what`` the lock
    guards, and after ``timeout_s`` (default :func:`wait_s`) a one-line
    :class:`~workflow.core.errors.LockedError` gives up. The holder's pid is written into the
    lock file."""
    path = Path(path)
    lock = _new(path)
    limit = wait_s() if timeout_s is None else timeout_s
    try:
        lock.acquire(blocking=False)
    except filelock.Timeout:
        holder = _holder(path)
        about = f" ({what})" if what else ""
        print(f"workflow: waiting for process {holder}{about}, lock {path}, at most {limit:.0f} s",
              file=sys.stderr, flush=True)
        try:
            lock.acquire(timeout=limit, poll_interval=0.2)
        except filelock.Timeout:
            raise LockedError(f"gave up after {limit:.0f} s waiting for process "
                              f"{_holder(path)}{about}", path=str(path),
                              fix="let it finish or stop it, then run again (set "
                              "WORKFLOW_LOCK_WAIT_S to wait longer)") from None
    try:
        _record_pid(path)
        yield
    finally:
        _clear_record(path)
        lock.release(force=True)


def try_lock(path: str | os.PathLike, *, record_pid: bool = True) -> Lock:
    """Take the lock on ``path`` now, or raise :class:`Busy` with the holder's pid.

    With ``record_pid`` the holder writes its pid into the lock file (flock is advisory: the
    content does not matter to the lock, and writing through a second descriptor keeps it).
    """
    path = Path(path)
    lock = _new(path)
    try:
        lock.acquire(blocking=False)
    except filelock.Timeout:
        raise Busy(path, _holder(path)) from None
    if record_pid:
        _record_pid(path)
    return Lock(lock)
