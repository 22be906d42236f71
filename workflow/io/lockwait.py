"""Lock files that say who holds them, are taken over from dead holders, and are waited on for a
bounded time.

A lock is an exclusive ``flock`` on a file whose name ends with ``.lock``; the holder writes
``"<pid> <start>"`` into it (``start``: the process start time in clock ticks since boot, from
``/proc/<pid>/stat``, so a reused pid is not mistaken for the holder). The kernel releases a
``flock`` when every descriptor of it is closed, so a killed holder frees the lock at once, unless
a child process inherited the descriptor: pool workers drop inherited ``*.lock`` descriptors
(:func:`workflow.synth.render.parallel_map`), and a lock still held after its recorded holder died
is taken over here, with a one-line notice, by replacing the file (the orphan keeps a lock on the
unlinked inode, which nobody else opens).

Waiting (:func:`wait_lock`) prints one line naming the holder, then gives up after
:data:`WAIT_S` seconds (environment variable ``WORKFLOW_LOCK_WAIT_S`` overrides it) with a
one-line :class:`~workflow.core.errors.LockedError`.
"""

from __future__ import annotations

import fcntl
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from ..core.errors import LockedError

#: how long :func:`wait_lock` waits for another process, seconds (a full synthetic calibration
#: session renders in about 2 minutes on two cores; 15 minutes leaves ample room)
WAIT_S = 900.0
_POLL_S = 0.2


def _start_time(pid: int) -> str | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]  # field 22, counted after the command name


def identity() -> str:
    """``"<pid> <start>"`` of this process, as written into a lock it holds."""
    return f"{os.getpid()} {_start_time(os.getpid()) or '?'}"


def holder_alive(text: str) -> bool | None:
    """Whether the process named by a lock file's text still runs (``None``: no pid in it)."""
    parts = text.split()
    if not parts or not parts[0].isdigit():
        return None
    pid = int(parts[0])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        pass
    start = _start_time(pid)
    return not (len(parts) > 1 and start is not None and parts[1] not in ("?", start))


def _read(fh) -> str:
    fh.seek(0)
    return fh.read().strip()


def _claim(fh) -> None:
    fh.seek(0)
    fh.truncate()
    fh.write(identity())
    fh.flush()


def try_lock(path: Path, *, notice=None):
    """Take the lock at ``path`` now: the open file (hold it, close it to release), or
    ``(None, holder_text)`` when a live process holds it. A lock whose recorded holder is dead is
    taken over; ``notice(text)`` is told so (one line)."""
    for _ in range(3):
        fh = open(path, "a+")  # noqa: SIM115 (returned to the caller, who holds it)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fh)
            same = os.fstat(fh.fileno()).st_ino == _inode(path)
            fh.close()
            if not same:
                continue  # replaced meanwhile: look again
            if holder_alive(holder) is False:
                if _take_over(path) and notice:
                    notice(f"{path}: lock held by a leftover of process {holder.split()[0]}, "
                           "which has ended; taken over")
                continue
            return None, holder or "?"
        if os.fstat(fh.fileno()).st_ino != _inode(path):  # unlinked by a takeover meanwhile
            fh.close()
            continue
        _claim(fh)
        return fh, ""
    return None, "?"


def _take_over(path: Path) -> bool:
    """Unlink a lock file held by a dead holder's orphan, checking again under a lock on the
    folder, so that two processes taking over at once cannot unlink each other's new lock."""
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        fcntl.flock(dfd, fcntl.LOCK_EX)
        with open(path, "a+") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return False  # free by now: the caller takes it normally
            except BlockingIOError:
                if (holder_alive(_read(fh)) is False
                        and os.fstat(fh.fileno()).st_ino == _inode(path)):
                    os.unlink(path)
                    return True
                return False
    finally:
        os.close(dfd)


def _inode(path: Path) -> int | None:
    try:
        return os.stat(path).st_ino
    except FileNotFoundError:
        return None


def wait_s() -> float:
    try:
        return float(os.environ.get("WORKFLOW_LOCK_WAIT_S", WAIT_S))
    except ValueError:
        return WAIT_S


@contextmanager
def wait_lock(path: str | os.PathLike, what: str, *, timeout_s: float | None = None):
    """Hold the lock at ``path`` for the ``with`` block, waiting for another holder at most
    ``timeout_s`` (default :func:`wait_s`); ``what`` says what the lock guards (for messages)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    limit = wait_s() if timeout_s is None else timeout_s
    def say(text: str) -> None:
        print(f"workflow: {text}", file=sys.stderr, flush=True)

    t0 = time.monotonic()
    told = False
    while True:
        fh, holder = try_lock(path, notice=say)
        if fh is not None:
            break
        if not told:
            say(f"waiting for process {holder.split()[0]} ({what}; lock {path}), at most "
                f"{limit:.0f} s")
            told = True
        if time.monotonic() - t0 >= limit:
            raise LockedError(f"gave up after {limit:.0f} s waiting for process "
                              f"{holder.split()[0]} ({what})", path=str(path),
                              fix="let that run finish or stop it, then run again (set "
                              "WORKFLOW_LOCK_WAIT_S to wait longer)")
        time.sleep(_POLL_S)
    try:
        yield fh
    finally:
        fh.close()
