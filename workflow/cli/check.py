"""``workflow check PROJECT``: validate project.yaml (and the files it names) without running."""

from __future__ import annotations

HELP = "validate project.yaml only (fast)"


def add_arguments(parser) -> None:
    parser.add_argument("project")


def run(args) -> int:
    from ..pipeline.config import load_project

    project = load_project(args.project)
    n_obj = len(project.objects)
    print(f"{args.project}: ok ({len(project.captures)} capture(s), {n_obj} object(s), "
          f"{len(project.stage_params)} stage(s) configured)")
    return 0
