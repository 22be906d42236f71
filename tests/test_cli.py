"""CLI: one-line errors with file:line and did-you-mean, exit codes, init/check round trip."""

from __future__ import annotations

import subprocess
import sys


def wf(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "workflow", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_mistyped_key_one_line_with_line_number_and_suggestion(tmp_path):
    p = tmp_path / "project.yaml"
    (tmp_path / "l.png").write_bytes(b"x")
    p.write_text("schema_version: 1\nname: t\ncaptures:\n  - {name: a, left: l.png, right: l.png}\n"
                 "fail_on_chek: true\n")
    r = wf("check", str(p))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr  # one line, no traceback
    assert f"{p}:5: fail_on_chek: unknown key" in lines[0]
    assert "did you mean 'fail_on_check'?" in lines[0]


def test_missing_file_and_wrong_type(tmp_path):
    p = tmp_path / "project.yaml"
    p.write_text("schema_version: 1\nname: t\ncaptures:\n  - {name: a, left: nope.png, right: x.png}\n")
    r = wf("check", str(p))
    assert r.returncode == 2 and "captures[0].left: file not found (got 'nope.png')" in r.stderr
    p.write_text("schema_version: 1\nname: t\ncaptures: 3\n")
    r = wf("check", str(p))
    assert r.returncode == 2 and f"{p}:3: captures: must be a non-empty list" in r.stderr


def test_init_then_check_and_no_overwrite(tmp_path):
    r = wf("init", str(tmp_path / "new"))
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "new" / "project.yaml").read_text()
    assert text.startswith("# project.yaml")
    r = wf("init", str(tmp_path / "new"))
    assert r.returncode == 2 and "already exists" in r.stderr
    assert (tmp_path / "new" / "project.yaml").read_text() == text  # nothing lost


def test_version_and_usage_errors():
    r = wf("--version")
    assert r.returncode == 0 and r.stdout.startswith("workflow ")
    r = wf("frobnicate")
    assert r.returncode == 2


def test_every_subcommand_is_a_module_with_help_arguments_and_run():
    import argparse
    import importlib

    from workflow.cli.commands import COMMANDS

    assert list(COMMANDS)[:5] == ["run", "status", "check", "clean", "init"]
    for name, module in COMMANDS.items():
        mod = importlib.import_module(module)
        assert isinstance(mod.HELP, str) and mod.HELP and "\n" not in mod.HELP, name
        assert callable(mod.run), name
        mod.add_arguments(argparse.ArgumentParser())  # defines its arguments without clashes
    r = wf("--help")
    assert r.returncode == 0
    for name, module in COMMANDS.items():  # each listed with the module's own HELP line
        first_words = " ".join(importlib.import_module(module).HELP.split()[:3])
        assert name in r.stdout and first_words in " ".join(r.stdout.split()), name
