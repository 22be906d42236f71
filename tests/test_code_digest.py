"""Code digests: a cached result is reused exactly while the code that made it is unchanged.

The digests are checked on copies of real code (a temporary copy of the package, a temporary
package of toy stages) edited in place, so each test sees what an edit by a developer does.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from workflow.io.digest import code_digest, code_digests
from workflow.pipeline.config import load_project
from workflow.pipeline.runner import Runner, load_specs

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def package_copy(tmp_path) -> Path:
    """A copy of the workflow package; returns the folder that holds it (a search path)."""
    shutil.copytree(REPO / "workflow", tmp_path / "pkg" / "workflow",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path / "pkg"


def _append(path: Path, text: str = "\n# edited\n") -> None:
    path.write_text(path.read_text() + text)


def test_imports_are_followed_by_static_analysis(tmp_path):
    pkg = tmp_path / "depsdemo"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": ("import os\nfrom .b import f\n\ndef run():\n    from .sub import c\n"
                 "    import depsdemo.d\n    from depsdemo.e import thing\n    return c, thing\n"),
        "b.py": "def f():\n    pass\n",
        "sub/__init__.py": "",
        "sub/c.py": "from ..b import f\n",
        "d.py": "",
        "e.py": "thing = 1\n",
        "unused.py": "import depsdemo.a\n",
        "lazy.py": ("from importlib import import_module\n\ndef get(n):\n"
                    "    return import_module('.' + n, __name__.rpartition('.')[0])\n"),
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    found = code_digests(["depsdemo.a"], search_path=[tmp_path])
    # function-level, relative, absolute and `from pkg import submodule` imports; the parent
    # packages (their __init__ runs on import); not os (outside), not the unimported module
    assert set(found) == {"depsdemo", "depsdemo.a", "depsdemo.b", "depsdemo.sub",
                          "depsdemo.sub.c", "depsdemo.d", "depsdemo.e"}
    # an import by a computed name depends on the whole package
    assert set(code_digests(["depsdemo.lazy"], search_path=[tmp_path])) == \
        {"depsdemo", "depsdemo.lazy", *(f"depsdemo.{m}" for m in "abde"), "depsdemo.unused",
         "depsdemo.sub", "depsdemo.sub.c"}
    before = code_digest(["depsdemo.a"], search_path=[tmp_path])
    _append(pkg / "unused.py")
    assert code_digest(["depsdemo.a"], search_path=[tmp_path]) == before
    _append(pkg / "sub" / "c.py")  # imported inside a function, two levels away
    assert code_digest(["depsdemo.a"], search_path=[tmp_path]) != before


def test_calibrate_stage_digest_ignores_the_report(package_copy):
    cal, rep = ["workflow.stages.calibrate"], ["workflow.stages.report"]
    # the copy digests like the package the tests import (so the edits below mean something)
    assert code_digest(cal, search_path=[package_copy]) == code_digest(cal)
    cal0 = code_digest(cal, search_path=[package_copy])
    rep0 = code_digest(rep, search_path=[package_copy])
    _append(package_copy / "workflow" / "stages" / "report.py")
    assert code_digest(cal, search_path=[package_copy]) == cal0
    assert code_digest(rep, search_path=[package_copy]) != rep0
    _append(package_copy / "workflow" / "core" / "calibrate.py")
    assert code_digest(cal, search_path=[package_copy]) != cal0


def test_stage_code_covers_its_imports_and_nothing_above_stages():
    runner = Runner(load_project(REPO / "projects" / "demo" / "project.yaml"), quiet=True)
    specs = {s.name: s for s in load_specs()}
    calibrate = runner.code_digest(specs["calibrate"])
    assert {"workflow.stages.calibrate", "workflow.stages.base", "workflow.core.calibrate",
            "workflow.core.checkerboard", "workflow.io.session"} <= set(calibrate)
    assert "workflow.stages.report" not in calibrate
    assert "workflow.stages.report" in runner.code_digest(specs["report"])
    for spec in specs.values():  # layering: a stage's code never reaches the pipeline or CLI
        assert not [m for m in runner.code_digest(spec)
                    if m.startswith(("workflow.pipeline", "workflow.cli"))], spec.name


# --- the runner reruns exactly the stage whose code changed, and what its output feeds --------

TOY = {
    "a.py": '''
from workflow.stages.base import StageSpec


def files(project, params):
    return [c.left for c in project.captures]


def run(ctx):
    (ctx.out / "a.txt").write_text("A" + files(ctx.project, None)[0].read_text())


SPEC = StageSpec("a", run, files=files)
''',
    "b.py": '''
from workflow.stages.base import StageSpec

SUFFIX = "!"


def run(ctx):
    (ctx.out / "b.txt").write_text((ctx.input("a") / "a.txt").read_text() + SUFFIX)


SPEC = StageSpec("b", run, inputs=("a",))
''',
    "c.py": '''
from workflow.stages.base import StageSpec


def run(ctx):
    (ctx.out / "c.txt").write_text((ctx.input("b") / "b.txt").read_text()[::-1])


SPEC = StageSpec("c", run, inputs=("b",))
''',
    "d.py": '''
from workflow.stages.base import StageSpec


def run(ctx):
    (ctx.out / "d.txt").write_text((ctx.input("a") / "a.txt").read_text().lower())


SPEC = StageSpec("d", run, inputs=("a",))
''',
}


def test_editing_a_stage_module_reruns_it_and_its_dependents_only(tmp_path, monkeypatch):
    pkg = tmp_path / "code" / "toyedit"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for name, text in TOY.items():
        (pkg / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    for m in [m for m in sys.modules if m.split(".")[0] == "toyedit"]:
        monkeypatch.delitem(sys.modules, m)
    (tmp_path / "l.png").write_text("left")
    (tmp_path / "r.png").write_text("right")
    (tmp_path / "project.yaml").write_text(
        "schema_version: 1\nname: t\ncaptures:\n  - {name: c1, left: l.png, right: r.png}\n")

    def run():
        importlib.invalidate_caches()
        mods = [importlib.reload(importlib.import_module(f"toyedit.{n}")) for n in "abcd"]
        specs = [m.SPEC for m in mods]
        project = load_project(tmp_path / "project.yaml", specs=specs)
        items = Runner(project, specs=specs, quiet=True).run()
        return {i.spec.name: (i.status, i.reason) for i in items}

    assert {s for s, _ in run().values()} == {"run"}
    assert {s for s, _ in run().values()} == {"skip"}
    # b's code changes b's output: b reruns for its code, c for its input; a and d do not
    (pkg / "b.py").write_text(TOY["b.py"].replace('SUFFIX = "!"', 'SUFFIX = "?!"'))
    st = run()
    assert st["b"] == ("run", "code changed: toyedit.b")
    assert st["c"] == ("run", "input changed: b")
    assert st["a"][0] == st["d"][0] == "skip"
    assert (tmp_path / "work" / "c" / "c.txt").read_text() == "!?tfelA"
    # an edit of a that leaves its output alone reruns a only
    _append(pkg / "a.py")
    st = run()
    assert st["a"] == ("run", "code changed: toyedit.a")
    assert st["b"][0] == st["c"][0] == st["d"][0] == "skip"


# --- the calibration session cache ------------------------------------------------------------

_CALIBRATE = """
import sys
from workflow.stages.calibrate import calibrate_session
try:
    print("reused", calibrate_session(sys.argv[1]).name)
except Exception as exc:  # fake images: the calibration itself fails
    print("computed", type(exc).__name__)
"""


_SESSION_KEY = """
import sys
from workflow.io.session import load_session
from workflow.stages.calibrate import session_key
s = load_session(sys.argv[1])
print(session_key(s, s.pairs()))
"""


def test_calibration_code_change_invalidates_the_session_cache(package_copy, tmp_path):
    session = tmp_path / "session"
    session.mkdir()
    (session / "session.yaml").write_text("board: {inner_corners: [9, 6], square_mm: 25}\n"
                                          "left: 'left_*.png'\nright: 'right_*.png'\n")
    for k in (1, 2):
        for side in ("left", "right"):
            (session / f"{side}_{k}.png").write_bytes(f"{side}{k}".encode())

    def python(script: str) -> str:
        """Output of ``script`` run on the session with the package copy (the code as edited)."""
        r = subprocess.run([sys.executable, "-c", script, str(session)], cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(package_copy)},
                           capture_output=True, text=True, timeout=120, check=False)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip()

    def calibrate() -> str:
        return python(_CALIBRATE)

    assert calibrate().startswith("computed")
    key = python(_SESSION_KEY)
    (session / "work" / key).mkdir(parents=True)  # a result of this code, as if calibrated
    (session / "work" / key / "calibration.yaml").write_text("cached")
    assert calibrate() == f"reused {key}"
    _append(package_copy / "workflow" / "stages" / "report.py")  # not calibration code
    assert calibrate() == f"reused {key}"
    _append(package_copy / "workflow" / "core" / "calibrate.py")
    assert calibrate().startswith("computed")  # the old result is not served
