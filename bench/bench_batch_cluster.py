"""A real Dask cluster losing a worker: `workflow batch --scheduler` on two demo copies.

    PYTHONPATH=. .venv/bin/python bench/bench_batch_cluster.py REFERENCE_PROJECT_DIR [--kill-after 25]

Starts ``dask scheduler`` and two ``dask worker --nthreads 1 --no-nanny`` processes from the
venv (no nanny: a killed worker stays dead instead of being restarted), writes two copies of
the demo project under /tmp/batch/cluster/, runs ``workflow batch`` on them against the
scheduler and kills one worker with SIGKILL ``--kill-after`` seconds after the batch started.
Then it compares each copy's result files (bench/output_digests.py) with those of
``REFERENCE_PROJECT_DIR``, a serial ``workflow run`` of the demo, and prints what the
scheduler logged about the lost worker. Exit code 0 when both projects finished and every
digest matches.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.batch_projects import demo_copies  # noqa: E402
from workflow.pipeline.tasks import WORKER_ENV  # noqa: E402

BIN = Path(sys.executable).parent


def digests(project_dir: Path) -> str:
    return subprocess.run([sys.executable, str(REPO / "bench" / "output_digests.py"),
                           str(project_dir)], capture_output=True, text=True, check=True).stdout


def wait_for(path: Path, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not path.is_file():
        if time.monotonic() - t0 > timeout:
            raise SystemExit(f"no {path} after {timeout} s")
        time.sleep(0.5)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("reference", type=Path, help="project folder of a serial `workflow run`")
    ap.add_argument("--kill-after", type=float, default=25.0)
    ap.add_argument("--root", type=Path, default=Path("/tmp/batch/cluster"))
    a = ap.parse_args()
    shutil.rmtree(a.root, ignore_errors=True)
    a.root.mkdir(parents=True)
    projects = demo_copies(a.root, 2)
    env = {**os.environ, **WORKER_ENV, "PYTHONPATH": str(REPO)}
    sched_file = a.root / "scheduler.json"
    logs = {n: open(a.root / f"{n}.log", "w") for n in ("scheduler", "worker-1", "worker-2")}
    procs = {"scheduler": subprocess.Popen(
        [str(BIN / "dask"), "scheduler", "--port", "0", "--dashboard-address", ":0",
         "--scheduler-file", str(sched_file)], env=env, stderr=logs["scheduler"],
        stdout=logs["scheduler"])}
    try:
        wait_for(sched_file)
        address = json.loads(sched_file.read_text())["address"]
        for n in ("worker-1", "worker-2"):
            procs[n] = subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                 "--name", n], env=env, stderr=logs[n], stdout=logs[n], cwd=a.root)
        time.sleep(8)  # the workers register
        t0 = time.monotonic()
        batch = subprocess.Popen([sys.executable, "-m", "workflow", "batch", *map(str, projects),
                                  "--scheduler", address], env=env, cwd=REPO,
                                 stderr=subprocess.PIPE, text=True)
        lines = []
        for line in batch.stderr:   # the clock starts when the batch has connected
            lines.append(line)
            if line.startswith("batch:"):
                break
        started = time.monotonic()
        reader = threading.Thread(target=lambda: lines.extend(batch.stderr), daemon=True)
        reader.start()
        time.sleep(a.kill_after)
        victim = procs["worker-1"]
        killed = victim.poll() is None
        os.kill(victim.pid, signal.SIGKILL)
        print(f"SIGKILL worker-1 (pid {victim.pid}) {time.monotonic() - started:.1f} s after "
              f"the batch connected, {time.monotonic() - t0:.1f} s after it started "
              f"(was running: {killed})")
        batch.wait()
        reader.join()
        seconds = time.monotonic() - t0
        print("".join(lines).rstrip())
        print(f"workflow batch exit code {batch.returncode} after {seconds:.1f} s")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs.values():
            f.close()
    lost = [ln.strip() for ln in (a.root / "scheduler.log").read_text().splitlines()
            if "worker-1" in ln or "Remove worker" in ln or "lost" in ln.lower()]
    print("scheduler log about the lost worker:\n  " + "\n  ".join(lost[-6:]))
    ref = digests(a.reference)
    same = True
    for p in projects:
        mine = digests(p.parent)
        ok = mine == ref
        same &= ok
        print(f"{p.parent.name}: outputs {'byte-identical to' if ok else 'DIFFER from'} "
              f"{a.reference}")
        if not ok:
            print(mine)
    print(ref)
    for p in projects:  # which worker produced each stage's result
        lock = json.loads((p.parent / "work" / "lock.json").read_text())
        print(p.parent.name, {k: v.get("workers") for k, v in lock.items()})
    return 0 if batch.returncode == 0 and same else 1


if __name__ == "__main__":
    raise SystemExit(main())
