"""``workflow batch`` on a local Dask cluster of real worker processes: a broken project among
good ones, two projects sharing one calibration session, per-capture tasks merged into the same
outputs as a serial run, and a rerun that does nothing."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.synthetic import small_rig_yaml
from workflow.pipeline.tasks import TaskResult, merge_metrics

REPO = Path(__file__).resolve().parents[1]

#: small enough to render and calibrate in seconds on one core
RIG = small_rig_yaml(320, 240, 330.0, views=8)


def session(root: Path) -> Path:
    (root / "rig.yaml").parent.mkdir(parents=True, exist_ok=True)
    (root / "rig.yaml").write_text(RIG)
    (root / "session.yaml").write_text(
        "board: {inner_corners: [9, 6], square_mm: 25.0}\nleft: 'images/left_*.png'\n"
        "right: 'images/right_*.png'\nsynthetic: rig.yaml\n")
    return root


def project(root: Path, name: str, calib: Path, captures=("a", "b")) -> Path:
    """A project of synthetic captures of the demo scene seen by the small rig."""
    root.mkdir(parents=True)
    scene = yaml.safe_load((REPO / "projects" / "demo" / "scene.yaml").read_text())
    scene["rig"] = str(calib / "rig.yaml")
    (root / "scene.yaml").write_text(yaml.safe_dump(scene))
    caps = "".join(f"  - {{name: {c}, synthetic: scene.yaml}}\n" for c in captures)
    (root / "project.yaml").write_text(f"schema_version: 1\nname: {name}\ncalibration: {calib}\n"
                                       f"captures:\n{caps}")
    return root / "project.yaml"


def workflow(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "workflow", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=600)


def tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.startswith(".")}


@pytest.mark.slow
def test_batch_broken_project_shared_session_and_serial_identity(tmp_path):
    calib = session(tmp_path / "calib")
    good = [project(tmp_path / n, n, calib) for n in ("p1", "p2")]
    broken = tmp_path / "broken" / "project.yaml"
    broken.parent.mkdir()
    broken.write_text("schema_version: 1\nname: broken\ncaptures: 7\n")
    r = workflow("batch", str(good[0]), str(broken), str(good[1]), "--workers", "2",
                 "--until", "match")
    err = r.stderr
    assert r.returncode == 2, err          # bad input: the exit code of a ConfigError
    assert "Traceback" not in err, err
    failed = [ln for ln in err.splitlines() if ln.startswith("FAILED")]
    assert len(failed) == 1 and str(broken) in failed[0], err
    assert f"resume with: workflow batch {broken}" in failed[0], err
    assert "batch: 2 of 3 project(s) done, 1 failed" in err, err
    for p in good:
        lock = json.loads((p.parent / "work" / "lock.json").read_text())
        assert {"calibrate", "synth", "rectify", "match"} <= set(lock), lock
        assert lock["match"].get("workers"), "the stage's tasks name the workers that ran them"
        for cap in ("a", "b"):
            assert (p.parent / "work" / "match" / cap / "disparity.pfm").is_file()
    # the shared session was calibrated once: one result folder, and exactly one of the two
    # projects' logs has the calibration's own line (the other reused it or waited for it)
    results = [d for d in (calib / "work").iterdir() if d.is_dir() and not d.name.startswith(".")]
    assert len(results) == 1, results
    logs = [(p.parent / "work" / "workflow.log").read_text() for p in good]
    assert sum(log.count("views used") for log in logs) == 1, logs
    assert tree(good[0].parent / "work" / "calibrate") == tree(good[1].parent / "work" /
                                                                "calibrate")

    # a serial `workflow run` of the same project makes byte-identical per-capture outputs
    ref = project(tmp_path / "serial", "p1", calib)
    r = workflow("run", "-q", str(ref), "--until", "match")
    assert r.returncode == 0, r.stderr
    for stage in ("synth", "rectify", "match"):
        assert tree(ref.parent / "work" / stage) == tree(good[0].parent / "work" / stage), stage

    # a batch rerun with nothing changed runs nothing
    r = workflow("batch", str(good[0]), str(good[1]), "--workers", "1", "--until", "match")
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("0 stage(s) ran") == 2, r.stderr


def test_merge_metrics_of_capture_tasks():
    a = TaskResult("", "a", {"a.density": 0.9, "units": "mm", "captures": {"a": 1},
                             "worst_mean_abs_dy_px": 0.2, "frame": "left"})
    b = TaskResult("", "b", {"b.density": 0.8, "units": "mm", "captures": {"b": 2},
                             "worst_mean_abs_dy_px": 0.3, "frame": "right"})
    m = merge_metrics([a, b])
    assert m == {"a.density": 0.9, "units": "mm", "captures": {"a": 1, "b": 2},
                 "worst_mean_abs_dy_px": 0.3, "b.density": 0.8,
                 "frame": {"a": "left", "b": "right"}}


def test_merge_captures_moves_capture_folders_and_refuses_other_files(tmp_path):
    from workflow.core.errors import StageError
    from workflow.pipeline.tasks import merge_captures

    results = []
    for cap in ("a", "b"):
        out = tmp_path / f"task-{cap}"
        (out / cap).mkdir(parents=True)
        (out / cap / "x.txt").write_text(cap)
        results.append(TaskResult(str(out), cap))
    merge_captures("match", results, tmp_path / "merged")
    assert sorted(p.name for p in (tmp_path / "merged").iterdir()) == ["a", "b"]
    assert (tmp_path / "merged" / "b" / "x.txt").read_text() == "b"
    bad = tmp_path / "task-c"
    (bad / "c").mkdir(parents=True)
    (bad / "summary.json").write_text("{}")   # a file of the whole stage: not per capture
    with pytest.raises(StageError, match="summary.json"):
        merge_captures("match", [TaskResult(str(bad), "c")], tmp_path / "merged2")


@pytest.mark.slow
def test_worker_killed_mid_task_outputs_identical(tmp_path):
    """A real cluster (`dask scheduler`, two `dask worker --nthreads 1 --no-nanny`): the worker
    running a per-capture task is killed with SIGKILL; the scheduler reruns the task on the
    other worker and the outputs equal a serial run's, byte for byte."""
    import json as _json
    import signal
    import time

    from distributed import Client

    calib = session(tmp_path / "calib")
    ref = project(tmp_path / "serial", "k", calib)
    r = workflow("run", "-q", str(ref), "--until", "rectify")   # also calibrates the session
    assert r.returncode == 0, r.stderr
    p = project(tmp_path / "batch", "k", calib)
    bin_ = Path(sys.executable).parent
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(bin_ / "dask"), "scheduler", "--port", "0",
                               "--dashboard-address", ":0", "--scheduler-file", str(sched_file)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        t0 = time.monotonic()
        while not sched_file.is_file():
            assert time.monotonic() - t0 < 60, "no scheduler"
            time.sleep(0.2)
        address = _json.loads(sched_file.read_text())["address"]
        workers = {}
        for name in ("w1", "w2"):
            w = subprocess.Popen([str(bin_ / "dask"), "worker", address, "--nthreads", "1",
                                  "--no-nanny", "--name", name], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(w)
            workers[name] = w
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
            pids = {n: w.pid for n, w in workers.items()}   # (no nanny: the worker itself)
            batch = subprocess.Popen([sys.executable, "-m", "workflow", "batch", str(p),
                                      "--scheduler", address, "--until", "rectify"], env=env,
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
            victim = None
            t0 = time.monotonic()
            while victim is None:   # the first worker seen computing a synth task
                assert batch.poll() is None, batch.communicate()
                assert time.monotonic() - t0 < 300, "no synth task seen"
                for addr, keys in client.processing().items():
                    if any(str(k).startswith("synth-") for k in keys):
                        victim = addr
                        break
                time.sleep(0.1)
            name = client.scheduler_info(n_workers=-1)["workers"][victim]["name"]
            time.sleep(1.0)   # inside the rendering (a capture takes seconds)
            os.kill(pids[name], signal.SIGKILL)
            _, err = batch.communicate(timeout=600)
        assert batch.returncode == 0, err
        assert "1 done" in err, err
        lock = _json.loads((p.parent / "work" / "lock.json").read_text())
        killed = f":{pids[name]}"
        assert not any(w.endswith(killed) for w in lock["synth"]["workers"]), lock["synth"]
        for stage in ("synth", "rectify"):
            assert tree(ref.parent / "work" / stage) == tree(p.parent / "work" / stage), stage
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
