"""Toy stages for the runner tests (not collected: no test_ prefix).

a: reads the capture files, writes a.txt = param text + file sizes.
b: needs a; writes b.txt = a.txt + suffix param.
c: needs a; writes c.txt = a.txt reversed.
slow: needs a; writes a partial file, then sleeps ``seconds``, then finishes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from workflow.core.options import param
from workflow.stages.base import StageSpec


@dataclass(frozen=True)
class AParams:
    text: str = param("hello", "text written by a")
    unused: int = param(0, "a parameter that does not change the output", min=0)


@dataclass(frozen=True)
class BParams:
    suffix: str = param("!", "appended by b")


@dataclass(frozen=True)
class SlowParams:
    seconds: float = param(0.0, "sleep time in s", min=0)


def _files(project, params):
    return [p for c in project.captures for p in (c.left, c.right)]


def run_a(ctx):
    sizes = [p.stat().st_size for p in _files(ctx.project, ctx.params)]
    (ctx.out / "a.txt").write_text(f"{ctx.params.text} {sizes}")


def run_b(ctx):
    (ctx.out / "b.txt").write_text((ctx.input("a") / "a.txt").read_text() + ctx.params.suffix)


def run_c(ctx):
    (ctx.out / "c.txt").write_text((ctx.input("a") / "a.txt").read_text()[::-1])


def run_slow(ctx):
    (ctx.out / "partial.txt").write_text("started")
    time.sleep(ctx.params.seconds)
    (ctx.out / "done.txt").write_text("done")


SPECS = [
    StageSpec("a", run_a, AParams, files=_files),
    StageSpec("b", run_b, BParams, inputs=("a",)),
    StageSpec("c", run_c, inputs=("a",)),
    StageSpec("slow", run_slow, SlowParams, inputs=("a",)),
]


def main(project_path: str) -> None:
    """Entry for subprocess tests: run the toy pipeline on a project."""
    from workflow.pipeline.config import load_project
    from workflow.pipeline.runner import Runner

    project = load_project(project_path, specs=SPECS)
    Runner(project, specs=SPECS, quiet=True).run()


if __name__ == "__main__":
    import sys

    main(sys.argv[1])


def _gen_files(project, params):
    return sorted((project.root / "gen").glob("*.txt"))


def run_gen(ctx):
    """Like a synthetic calibration session: renders its own input files on first use."""
    folder = ctx.project.root / "gen"
    if not folder.exists():
        folder.mkdir()
        (folder / "img.txt").write_text("rendered")
    (ctx.out / "g.txt").write_text(str([p.read_text() for p in _gen_files(ctx.project, None)]))


GEN_SPECS = [StageSpec("g", run_gen, files=_gen_files)]
