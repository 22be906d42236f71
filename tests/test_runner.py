"""Runner: ordering, cache keys, rerun reasons, atomicity under SIGKILL, locking, safety."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from workflow.pipeline.cache import DigestCache, explain_change, stage_key
from workflow.pipeline.config import load_project
from workflow.core.errors import ConfigError, LockedError
from workflow.pipeline.runner import Runner

from tests import toy_stages

TOY = toy_stages.SPECS


def make_project(tmp_path: Path, stages: str = "{}", extra: str = "") -> Path:
    (tmp_path / "l.png").write_bytes(b"left-bytes")
    (tmp_path / "r.png").write_bytes(b"right-bytes!")
    p = tmp_path / "project.yaml"
    p.write_text(f"""schema_version: 1
name: toy
captures:
  - {{name: c1, left: l.png, right: r.png}}
stages: {stages}
{extra}""")
    return p


def run(path: Path, overrides=None, **kw):
    project = load_project(path, overrides=overrides, specs=TOY)
    return {i.spec.name: (i.status, i.reason) for i in Runner(project, specs=TOY, quiet=True,
                                                                **kw).run()}


def test_key_stable_and_sensitive_to_each_ingredient():
    base = {"stage": "m", "version": "1", "code": "0.1.0:a", "params": {"w": 7},
            "inputs": {"a": "x"}, "files": {"f": "y"}, "libraries": {"numpy": "2.0"}}
    assert stage_key(base) == stage_key(dict(reversed(list(base.items()))))
    variants = [("stage", "n"), ("version", "2"), ("code", "0.1.0:b"), ("params", {"w": 9}),
                ("inputs", {"a": "z"}), ("files", {"f": "q"}), ("libraries", {"numpy": "2.1"})]
    keys = {stage_key(base)}
    for k, v in variants:
        keys.add(stage_key({**base, k: v}))
    assert len(keys) == len(variants) + 1  # every ingredient changes the key
    assert explain_change({**base, "params": {"w": 7}}, {**base, "params": {"w": 9}}) \
        == "params changed: w 7 -> 9"


def test_file_content_changes_key(tmp_path):
    p = make_project(tmp_path)
    assert run(p)["a"][0] == "run"
    assert run(p)["a"] == ("skip", "up to date")
    (tmp_path / "l.png").write_bytes(b"other-bytes")  # same size, new content
    st = run(p)
    assert st["a"] == ("run", "files changed: l.png")


def test_param_change_reruns_exactly_downstream(tmp_path):
    p = make_project(tmp_path)
    first = run(p)
    assert all(s == "run" for s, _ in first.values())
    again = run(p)
    assert all(v == ("skip", "up to date") for v in again.values())
    # b's parameter: only b reruns
    st = run(p, overrides=["b.suffix=?"])
    assert st["b"] == ("run", "params changed: suffix ! -> ?")
    assert st["a"][0] == st["c"][0] == st["slow"][0] == "skip"
    # a's parameter that does not change a's output: a reruns, nothing downstream does
    st = run(p, overrides=["b.suffix=?", "a.unused=3"])
    assert st["a"] == ("run", "params changed: unused 0 -> 3")
    assert st["b"][0] == st["c"][0] == st["slow"][0] == "skip"
    # a's parameter that changes its output: everything downstream reruns, saying why
    st = run(p, overrides=["b.suffix=?", "a.unused=3", "a.text=bye"])
    assert st["a"][0] == "run"
    assert st["b"] == ("run", "input changed: a") and st["c"] == ("run", "input changed: a")


def test_modified_output_is_rebuilt(tmp_path):
    p = make_project(tmp_path)
    run(p)
    (tmp_path / "work" / "c" / "c.txt").write_text("tampered")
    assert run(p)["c"] == ("run", "output modified since last run")
    assert (tmp_path / "work" / "c" / "c.txt").read_text() != "tampered"


def test_sigkill_mid_stage_leaves_nothing_complete_and_next_run_finishes(tmp_path):
    p = make_project(tmp_path, stages="{slow: {seconds: 30}}")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1]) + os.pathsep
           + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "tests.toy_stages", str(p)], env=env)
    tmp_root = tmp_path / "work" / ".tmp"
    deadline = time.monotonic() + 60  # generous: imports on a loaded 2-core machine
    while time.monotonic() < deadline:
        if list(tmp_root.glob("slow.*/partial.txt")):
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("slow stage never started")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "work" / "slow").exists()  # nothing complete-looking
    st = run(p, overrides=["slow.seconds=0"])
    assert st["slow"][0] == "run" and st["a"][0] == "skip"
    assert (tmp_path / "work" / "slow" / "done.txt").read_text() == "done"
    assert not list(tmp_root.glob("slow.*"))  # leftovers cleaned


def test_concurrent_run_is_refused(tmp_path):
    p = make_project(tmp_path)
    project = load_project(p, specs=TOY)
    holder = Runner(project, specs=TOY, quiet=True)
    fh = holder.acquire()
    try:
        with pytest.raises(LockedError, match=f"pid {os.getpid()}"):
            Runner(project, specs=TOY, quiet=True).run()
    finally:
        fh.close()
    assert run(p)["a"][0] == "run"  # free again once released


def test_output_path_escaping_project_is_refused(tmp_path):
    p = make_project(tmp_path / "proj", extra="output: {work: ../elsewhere}\n") \
        if (tmp_path / "proj").mkdir() is None else None
    with pytest.raises(ConfigError, match="escapes the project folder") as e:
        load_project(p, specs=TOY)
    assert str(e.value).startswith(f"{p}:")  # names the file and line
    assert not (tmp_path / "elsewhere").exists()


def test_python_object_tag_refused(tmp_path):
    p = make_project(tmp_path, extra="description: !!python/object/apply:os.system ['echo x']\n")
    with pytest.raises(ConfigError, match="tag not allowed") as e:
        load_project(p, specs=TOY)
    assert e.value.line == 6  # the description line


def test_selection_only_from_until(tmp_path):
    p = make_project(tmp_path)
    with pytest.raises(ConfigError, match="has never run"):
        run(p, only="b")
    run(p)
    st = run(p, only="b", force=True)
    assert st["b"] == ("run", "forced") and st["a"][0] == "excluded"
    st = run(p, until="a", force={"a"})
    assert st["a"] == ("run", "forced") and st["b"][0] == "excluded"


def test_digest_cache_memoises_by_stat(tmp_path):
    f = tmp_path / "x.bin"
    f.write_bytes(b"1234")
    dc = DigestCache(tmp_path / "memo.json")
    d1 = dc.file(f)
    dc.save()
    dc2 = DigestCache(tmp_path / "memo.json")
    assert dc2.file(f) == d1 and not dc2.dirty  # served from the memo
    f.write_bytes(b"5678")
    assert dc2.file(f) != d1


def test_files_created_by_a_stage_do_not_count_as_changed(tmp_path):
    p = make_project(tmp_path)
    specs = toy_stages.GEN_SPECS

    def go():
        project = load_project(p, specs=specs)
        return Runner(project, specs=specs, quiet=True).run()[0]

    assert go().reason == "never run"
    assert go().status == "skip"
    (tmp_path / "gen" / "img.txt").write_text("edited by hand")
    assert go().reason == "files changed: gen/img.txt"


def test_atomic_writes_are_readable_by_others(tmp_path):
    from workflow.io.atomic import atomic_write_text

    p = atomic_write_text(tmp_path / "index.html", "<html></html>")
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() would create it, not 0600


def test_manifest_records_stages_and_libraries(tmp_path):
    import json

    p = make_project(tmp_path)
    run(p, overrides=["a.text=manifest"])
    m = json.loads((tmp_path / "work" / "manifest.json").read_text())
    assert [s["name"] for s in m["stages"]] == ["a", "b", "c", "slow"]
    a = m["stages"][0]
    assert a["params"]["text"] == "manifest" and a["status"] == "run" and a["output"]
    assert set(a["files"]) == {"l.png", "r.png"} and m["libraries"]["numpy"] != "absent"


def test_code_change_reruns_with_reason(tmp_path, monkeypatch):
    p = make_project(tmp_path)
    run(p)
    monkeypatch.setattr(Runner, "code_digest", lambda self: "0.1.0:edited")
    st = run(p)
    assert st["a"][0] == "run" and st["a"][1].startswith("code changed: workflow 0.1.0:")
    assert st["b"][0] == "run"  # every stage's own code may have changed


def test_clean_one_stage_then_rerun_redoes_only_it(tmp_path):
    p = make_project(tmp_path)
    run(p)
    project = load_project(p, specs=TOY)
    removed = Runner(project, specs=TOY, quiet=True).clean("b")
    assert removed == [tmp_path / "work" / "b"] and not removed[0].exists()
    st = run(p)
    assert st["b"] == ("run", "never run") and st["a"][0] == st["c"][0] == "skip"
