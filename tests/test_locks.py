"""workflow.io.locks: refusal names the holder; children of the holder never keep the lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from workflow.io.locks import Busy, locked, try_lock

# Takes the lock, starts a forked child (as multiprocessing's "fork" pool does) and an exec'd
# child that both outlive it, prints their pids, then waits to be killed.
_HOLDER = """
import os, subprocess, sys, time
from workflow.io.locks import try_lock
lock = try_lock(sys.argv[1])
pid = os.fork()
if pid == 0:
    time.sleep(60)
    os._exit(0)
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], close_fds=False)
print(pid, child.pid, flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_busy_names_the_holder_and_release_frees(tmp_path):
    path = tmp_path / "work" / ".run.lock"
    held = try_lock(path)
    with pytest.raises(Busy) as e:
        try_lock(path)
    assert e.value.holder == str(os.getpid())
    held.close()
    held.close()  # twice is harmless
    try_lock(path).close()
    with locked(tmp_path / "session" / "calibrate.lock"), pytest.raises(Busy):  # waits, holds
        try_lock(tmp_path / "session" / "calibrate.lock", record_pid=False)
    try_lock(tmp_path / "session" / "calibrate.lock").close()


def test_children_of_a_killed_holder_do_not_keep_the_lock(tmp_path):
    path = tmp_path / ".run.lock"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], stdout=subprocess.PIPE,
                              text=True)
    children: list[int] = []
    try:
        line = holder.stdout.readline()  # the children are running: the lock is taken
        children = [int(x) for x in line.split()]
        with pytest.raises(Busy) as e:
            try_lock(path)
        assert e.value.holder == str(holder.pid)
        holder.send_signal(signal.SIGKILL)  # no unlock, no cleanup
        holder.wait()
        assert all(_alive(pid) for pid in children)  # the orphans still run ...
        deadline = time.monotonic() + 10  # the kernel releases the dead holder's descriptor
        while True:
            try:
                try_lock(path).close()  # ... and hold no lock
                break
            except Busy:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
    finally:
        holder.kill()
        for pid in children:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


_HOLD = """
import sys, time
from workflow.io.locks import try_lock
lock = try_lock(sys.argv[1])
print("held", flush=True)
time.sleep(60)
"""


def test_a_killed_holder_is_taken_over_with_one_notice_and_a_clean_release_leaves_none(
        tmp_path, capfd):
    path = tmp_path / "x.lock"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(path)], stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert holder.stdout.readline().strip() == "held"
    pid, start = path.read_text().split()
    assert int(pid) == holder.pid and start.isdigit()
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    with locked(path):
        assert path.read_text().split()[0] == str(os.getpid())
    err = capfd.readouterr().err.strip().splitlines()
    assert err == [f"workflow: process {pid} ended without releasing {path}; taking it over"]
    assert path.read_text() == ""          # released cleanly: the record is gone
    with try_lock(path):
        pass
    assert capfd.readouterr().err == ""    # nothing to take over after a clean release
