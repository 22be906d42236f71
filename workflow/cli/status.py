"""``workflow status PROJECT``: for each stage, up to date or the reason it would run."""

from __future__ import annotations

HELP = "each stage: up to date or why it would run"


def add_arguments(parser) -> None:
    parser.add_argument("project")


def run(args) -> int:
    from ..pipeline.config import load_project
    from ..pipeline.runner import Runner

    project = load_project(args.project)
    for item in Runner(project).plan():
        print(f"{item.spec.name}: {'up to date' if item.status == 'skip' else item.reason}")
    return 0
