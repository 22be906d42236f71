"""``workflow clean PROJECT [STAGE]``: remove the outputs of every stage, or of one."""

from __future__ import annotations

HELP = "remove stage outputs"


def add_arguments(parser) -> None:
    parser.add_argument("project")
    parser.add_argument("stage", nargs="?", help="only this stage")


def run(args) -> int:
    from ..pipeline.config import load_project
    from ..pipeline.runner import Runner

    project = load_project(args.project)
    runner = Runner(project)
    if args.stage and args.stage not in [i.spec.name for i in runner.items]:
        from ..core.errors import ConfigError

        raise ConfigError(f"no active stage named {args.stage!r}",
                          fix="active stages: " + ", ".join(i.spec.name for i in runner.items))
    for p in runner.clean(args.stage):
        print(f"removed {p}")
    return 0
