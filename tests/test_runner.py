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
from workflow.pipeline.runner import Runner, load_specs, resolve_order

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
    base = {"stage": "m", "code": {"workflow.m": "a"}, "params": {"w": 7},
            "inputs": {"a": "x"}, "files": {"f": "y"}, "libraries": {"numpy": "2.0"},
            "records": {"lock.json": {"a": ["k", "o", []]}}}
    assert stage_key(base) == stage_key(dict(reversed(list(base.items()))))
    variants = [("stage", "n"), ("code", {"workflow.m": "b"}), ("params", {"w": 9}),
                ("inputs", {"a": "z"}), ("files", {"f": "q"}), ("libraries", {"numpy": "2.1"}),
                ("records", {"lock.json": {"a": ["k2", "o", []]}})]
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
    real = Runner.code_digest
    monkeypatch.setattr(Runner, "code_digest", lambda self, spec: {
        **real(self, spec), "workflow.core.options": "edited"})
    st = run(p)
    assert st["a"] == ("run", "code changed: workflow.core.options")
    assert st["b"][0] == "run"  # every toy stage imports workflow.core.options


def test_clean_one_stage_then_rerun_redoes_only_it(tmp_path):
    p = make_project(tmp_path)
    run(p)
    project = load_project(p, specs=TOY)
    removed = Runner(project, specs=TOY, quiet=True).clean("b")
    assert removed == [tmp_path / "work" / "b"] and not removed[0].exists()
    st = run(p)
    assert st["b"] == ("run", "never run") and st["a"][0] == st["c"][0] == "skip"


def _order(specs, project_path):
    specs = specs if specs is not None else load_specs()
    project = load_project(project_path, specs=specs)
    return [i.spec.name for i in resolve_order(specs, project)]


def test_stage_order(tmp_path, repo):
    # the order the hand-written sort gave before graphlib (registry order, already topological)
    assert _order(None, repo / "projects" / "demo" / "project.yaml") == [
        "synth", "calibrate", "rectify", "denoise", "match", "planefill", "triangulate", "mesh",
        "measure", "report"]
    assert _order(None, repo / "projects" / "turntable" / "project.yaml") == [
        "synth", "calibrate", "rectify", "denoise", "match", "planefill", "triangulate", "mesh",
        "register", "fuse", "texture", "measure", "report"]
    # registered out of order: inputs first, ties in registry order (x waits for z; y, z are
    # ready from the start and keep their order)
    from workflow.stages.base import StageSpec

    p = make_project(tmp_path)
    specs = [StageSpec("x", toy_stages.run_c, inputs=("z",)), StageSpec("y", toy_stages.run_c),
             StageSpec("z", toy_stages.run_c), StageSpec("w", toy_stages.run_c, inputs=("x",))]
    assert _order(specs, p) == ["y", "z", "x", "w"]
    cyclic = [StageSpec("x", toy_stages.run_c, inputs=("y",)),
              StageSpec("y", toy_stages.run_c, inputs=("x",))]
    with pytest.raises(ConfigError, match="stage inputs form a cycle"):
        _order(cyclic, p)


def test_input_roles_are_resolved_by_the_runner(tmp_path):
    from workflow.stages.base import Input, StageSpec

    assert Input.parse("disparity=planefill|match?") == Input("disparity", ("planefill", "match"),
                                                              True)
    assert Input.parse("rectify") == Input("rectify", ("rectify",), False)
    with pytest.raises(ValueError, match="name its role"):
        Input.parse("planefill|match")
    seen = {}

    def run_u(ctx):
        seen.update(folder=ctx.input("src"), stage=ctx.resolved["src"], opt=ctx.optional("b"))
        (ctx.out / "u.txt").write_text((ctx.input("src") / "a.txt").read_text())

    off = StageSpec("off", toy_stages.run_c, applies=lambda project: False)
    specs = [*TOY[:2], off, StageSpec("u", run_u, inputs=("src=off|a", "off?", "b?"))]
    project = load_project(make_project(tmp_path), specs=specs)
    Runner(project, specs=specs, quiet=True).run()
    assert seen == {"folder": tmp_path / "work" / "a", "stage": "a",
                    "opt": tmp_path / "work" / "b"}


def test_runner_records_are_in_the_key_but_times_are_not(tmp_path):
    from workflow.stages.base import StageSpec

    def run_r(ctx):
        lock = ctx.record("lock.json")
        (ctx.out / "r.txt").write_text(" ".join(sorted(lock)))
        with pytest.raises(KeyError, match="without declaring"):
            ctx.record("other.json")

    specs = [*TOY[:2], StageSpec("r", run_r, records=("lock.json", "manifest.json"))]
    p = make_project(tmp_path)

    def go(**kw):
        project = load_project(p, overrides=kw.pop("overrides", None), specs=specs)
        return {i.spec.name: (i.status, i.reason) for i in Runner(project, specs=specs,
                                                                   quiet=True, **kw).run()}

    assert go()["r"][0] == "run"
    assert (tmp_path / "work" / "r" / "r.txt").read_text() == "a b"
    assert go()["r"] == ("skip", "up to date")
    st = go(force={"a"})  # a new time, the same result
    assert st["a"] == ("run", "forced") and st["r"] == ("skip", "up to date")
    st = go(overrides=["b.suffix=?"])  # b's output changes; r does not take b as input
    assert st["r"] == ("run", "runner records changed: lock.json")


def test_unknown_stage_names_get_one_suggestion_style(tmp_path):
    project = load_project(make_project(tmp_path), specs=TOY)
    with pytest.raises(ConfigError, match=r"--from: no active stage named 'slo'; did you mean "
                                          r"'slow'\?"):
        Runner(project, specs=TOY, quiet=True, from_="slo")
    with pytest.raises(ConfigError, match="; active stages: a, b, c, slow$"):
        Runner(project, specs=TOY, quiet=True, force={"zzz"})
