"""Faults that really happen: a run killed (SIGKILL, SIGTERM) while its pool workers render, and
locks left behind or held by another process. Every test starts real processes."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.synthetic import small_rig_yaml

REPO = Path(__file__).resolve().parents[1]

#: a rig small enough to render in seconds, large enough that the pool workers live > 0.5 s
RIG = small_rig_yaml(400, 300, 412.0, views=4)


def make_project(root: Path) -> Path:
    """A project with a synthetic calibration session and one synthetic capture (demo objects)."""
    (root / "calib").mkdir(parents=True)
    (root / "calib" / "rig.yaml").write_text(RIG)
    (root / "calib" / "session.yaml").write_text(
        "board: {inner_corners: [9, 6], square_mm: 25.0}\nleft: 'images/left_*.png'\n"
        "right: 'images/right_*.png'\nsynthetic: rig.yaml\n")
    scene = yaml.safe_load((REPO / "projects" / "demo" / "scene.yaml").read_text())
    scene["rig"] = "calib/rig.yaml"
    (root / "scene.yaml").write_text(yaml.safe_dump(scene))
    (root / "project.yaml").write_text("schema_version: 1\nname: kill\ncalibration: calib\n"
                                       "captures:\n  - {name: objects, synthetic: scene.yaml}\n")
    return root / "project.yaml"


def workflow(*args, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "workflow", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d))
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def kill_while_rendering(args, sig: int) -> list[int]:
    """Start ``workflow run ARGS``, wait for its pool workers, send ``sig``; the worker pids."""
    proc = workflow("run", "-q", *args)
    t0 = time.monotonic()
    while len(children(proc.pid)) < 2:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120, "no pool workers appeared"
        time.sleep(0.05)
    workers = children(proc.pid)
    time.sleep(0.3)  # well inside the rendering (a view takes > 1 s)
    os.kill(proc.pid, sig)
    proc.communicate(timeout=30)
    return workers


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.startswith(".")}


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory) -> dict[str, dict[str, str]]:
    """Digests of an undisturbed project's synth output and session images (rendered here)."""
    from workflow.synth import ensure_session_images
    from workflow.synth.scene import render_capture

    root = tmp_path_factory.mktemp("undisturbed")
    make_project(root)
    render_capture(root / "scene.yaml", root / "synth" / "objects")
    ensure_session_images(root / "calib")
    return {"synth": digests(root / "synth"), "session": digests(root / "calib" / "images")}


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_during_synth_leaves_no_worker_and_no_lock(tmp_path, sig, undisturbed):
    project = make_project(tmp_path / "p")
    workers = kill_while_rendering([str(project), "--only", "synth"], sig)
    t0 = time.monotonic()
    while any(alive(w) for w in workers) and time.monotonic() - t0 < 2.0:
        time.sleep(0.05)
    # 2 s: the death signal acts at once; the watchdog polls every 0.5 s
    assert not [w for w in workers if alive(w)], "pool workers outlived the killed run"
    rerun = workflow("run", "-q", str(project), "--only", "synth")
    _, err = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, err
    assert "another workflow run" not in err
    # the rerun's result equals an undisturbed run's, byte for byte
    want = undisturbed["synth"]
    assert len(want) == 8 and digests(tmp_path / "p" / "work" / "synth") == want


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_killed_while_rendering_a_session_frees_its_lock(tmp_path, undisturbed):
    from workflow.io.locks import try_lock

    project = make_project(tmp_path / "p")
    workers = kill_while_rendering([str(project), "--only", "calibrate"], signal.SIGKILL)
    t0 = time.monotonic()
    while any(alive(w) for w in workers) and time.monotonic() - t0 < 2.0:
        time.sleep(0.05)
    assert not [w for w in workers if alive(w)]
    try_lock(tmp_path / "p" / "calib" / "work" / "synth.lock").close()  # Busy if still held
    # another user of the session renders it, without waiting, identically to an undisturbed one
    code = "import sys; from workflow.synth import ensure_session_images as e; e(sys.argv[1])"
    env = dict(os.environ, PYTHONPATH=str(REPO), WORKFLOW_LOCK_WAIT_S="5")
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "p" / "calib")], env=env,
                   check=True, timeout=300)
    want = undisturbed["session"]
    assert len(want) == 9  # 4 pairs and board_poses.json
    assert digests(tmp_path / "p" / "calib" / "images") == want
    # the killed render's temporary folder is gone, and the images are readable by others
    from workflow.io.atomic import DIR_MODE

    assert not list((tmp_path / "p" / "calib" / "work").glob("synth-*"))
    assert (tmp_path / "p" / "calib" / "images").stat().st_mode & 0o777 == DIR_MODE


HOLD = """
import fcntl, sys, time
fh = open(sys.argv[1], "a+")
fcntl.flock(fh, fcntl.LOCK_EX)
fh.seek(0); fh.truncate(); fh.write(sys.argv[2]); fh.flush()
print("held", flush=True)
time.sleep(60)
"""


def hold_lock(path: Path, text: str) -> subprocess.Popen:
    """A process holding the lock at ``path`` with ``text`` written in it as the holder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path), text], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_waiting_on_a_held_lock_says_who_and_gives_up(tmp_path, capfd):
    from workflow.core.errors import LockedError
    from workflow.io.locks import locked

    lock = tmp_path / "work" / "synth.lock"
    holder = hold_lock(lock, "4242")  # the pid the holder recorded
    try:
        t0 = time.monotonic()
        with pytest.raises(LockedError) as exc, locked(lock, "rendering a session",
                                                       timeout_s=1.0):
            pass
        waited = time.monotonic() - t0
    finally:
        holder.kill()
        holder.wait()
    assert 1.0 <= waited < 3.0  # the bound, plus one poll interval and process noise
    msg = str(exc.value)
    assert "process 4242 (rendering a session)" in msg and "WORKFLOW_LOCK_WAIT_S" in msg
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "waiting for process 4242 (rendering a session)" in err[0]
    with locked(lock, "rendering a session", timeout_s=1.0):  # free once the holder is gone
        assert lock.read_text().split()[0] == str(os.getpid())  # and names the new holder
