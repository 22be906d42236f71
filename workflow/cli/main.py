"""Command line: ``workflow run|status|check|clean|init`` plus the commands in workflow/commands.py.

Exit codes: 0 success, 2 bad input or usage, 1 a stage failed. User errors print one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import time
from pathlib import Path

from .. import __version__
from ..core.errors import WorkflowError, os_error

log = logging.getLogger("workflow")


def _setup_logging(verbosity: int) -> None:
    level = {-1: logging.WARNING, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter("%(message)s"))
    log.handlers[:] = [handler]
    log.setLevel(logging.DEBUG)
    log.propagate = False


def _resume_hint(args) -> str:
    return f"resume with: workflow run {args.project}"


def cmd_run(args) -> int:
    from ..pipeline.config import load_project
    from ..pipeline.runner import Runner

    project = load_project(args.project, overrides=args.set)
    force = True if args.force == [] else (set(args.force) if args.force else False)
    runner = Runner(project, from_=args.from_, until=args.until, only=args.only, force=force,
                    quiet=args.quiet)
    if args.dry_run:
        for item in runner.plan():
            word = {"run": "would run", "skip": "up to date", "excluded": "excluded"}[item.status]
            print(f"{item.spec.name}: {word}" + (f" ({item.reason})" if item.status == "run" else ""))
        return 0
    t0 = time.monotonic()
    try:
        items = runner.run()
    except WorkflowError as exc:
        stage = getattr(exc, "stage", None)
        msg = str(exc)
        if stage:
            msg = f"{msg} [{_resume_hint(args)}]"
        print(f"workflow: error: {msg}", file=sys.stderr)
        return exc.exit_code
    ran = [i for i in items if i.status == "run"]
    warnings = [f"{i.spec.name}: {w}" for i in items for w in i.warnings]
    log.info("done in %.2f s: %d stage(s) ran, %d up to date; manifest %s",
             time.monotonic() - t0, len(ran), sum(i.status == "skip" for i in items),
             project.work_dir / "manifest.json")
    for w in warnings:
        log.warning("warning: %s", w)
    failed = sum(int(i.metrics.get("checks_failed", 0) or 0) for i in items)
    if failed and project.fail_on_check:
        print(f"workflow: error: {failed} object check(s) out of tolerance (fail_on_check: true); "
              f"see {project.report_dir / 'index.html'}", file=sys.stderr)
        return 1
    return 0


def cmd_status(args) -> int:
    from ..pipeline.config import load_project
    from ..pipeline.runner import Runner

    project = load_project(args.project)
    for item in Runner(project).plan():
        print(f"{item.spec.name}: {'up to date' if item.status == 'skip' else item.reason}")
    return 0


def cmd_check(args) -> int:
    from ..pipeline.config import load_project

    project = load_project(args.project)
    n_obj = len(project.objects)
    print(f"{args.project}: ok ({len(project.captures)} capture(s), {n_obj} object(s), "
          f"{len(project.stage_params)} stage(s) configured)")
    return 0


def cmd_clean(args) -> int:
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


def cmd_init(args) -> int:
    from .scaffold import init_project

    path = init_project(Path(args.dir))
    print(f"created {path}; edit it, then: workflow check {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .commands import COMMANDS

    p = argparse.ArgumentParser(prog="workflow", description="Calibrated stereo capture-to-mesh "
                                "photogrammetry. See docs/getting-started.md.")
    p.add_argument("--version", action="version", version=f"workflow {__version__}")
    verbosity = argparse.ArgumentParser(add_help=False)
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", help="debug output")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser("run", parents=[verbosity], help="run the project's stages (cached)")
    r.add_argument("project", help="path to project.yaml")
    r.add_argument("--from", dest="from_", metavar="S", help="start at stage S")
    r.add_argument("--until", metavar="S", help="stop after stage S")
    r.add_argument("--only", metavar="S", help="run only stage S")
    r.add_argument("--force", nargs="*", metavar="S", default=None,
                   help="rerun stage(s) S even if up to date (all selected if no name)")
    r.add_argument("--set", action="append", default=[], metavar="STAGE.PARAM=VALUE",
                   help="override a parameter for this run")
    r.add_argument("--dry-run", action="store_true", help="say what would run and why")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("status", parents=[verbosity], help="each stage: up to date or why it would run")
    s.add_argument("project")
    s.set_defaults(func=cmd_status)

    c = sub.add_parser("check", parents=[verbosity], help="validate project.yaml only (fast)")
    c.add_argument("project")
    c.set_defaults(func=cmd_check)

    cl = sub.add_parser("clean", parents=[verbosity], help="remove stage outputs")
    cl.add_argument("project")
    cl.add_argument("stage", nargs="?", help="only this stage")
    cl.set_defaults(func=cmd_clean)

    i = sub.add_parser("init", parents=[verbosity], help="create a new project folder")
    i.add_argument("dir")
    i.set_defaults(func=cmd_init)

    for name, module in COMMANDS.items():
        mod = _LazyCommand(module)
        sp = sub.add_parser(name, parents=[verbosity], help=mod.help)
        sp.set_defaults(func=mod.run)
    return p


class _LazyCommand:
    """Imports a command module only when that command is used (keeps --help fast)."""

    def __init__(self, module: str):
        self.module = module
        self._mod = None

    def _load(self):
        if self._mod is None:
            self._mod = importlib.import_module(self.module)
        return self._mod

    @property
    def help(self) -> str:
        """The module's ``HELP = "..."`` line, read from its source without importing it."""
        import importlib.util
        import re

        spec = importlib.util.find_spec(self.module)
        if spec is None or not spec.origin:
            return ""
        m = re.search(r'^HELP\s*=\s*["\'](.+?)["\']\s*$', Path(spec.origin).read_text(),
                      re.MULTILINE)
        return m.group(1) if m else ""

    def run(self, args) -> int:
        return self._load().run(args)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    from .commands import COMMANDS

    if argv and argv[0] in COMMANDS:  # extra commands define their arguments only when used
        sub_action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        importlib.import_module(COMMANDS[argv[0]]).add_arguments(sub_action.choices[argv[0]])
    args = parser.parse_args(argv)
    _setup_logging(-1 if getattr(args, "quiet", False) else (1 if getattr(args, "verbose", False) else 0))
    try:
        return int(args.func(args) or 0)
    except WorkflowError as exc:
        print(f"workflow: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # permission denied, read-only or full disk, a folder for a file, ...
        err = os_error(exc)
        print(f"workflow: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("workflow: interrupted; outputs of unfinished stages were discarded", file=sys.stderr)
        return 130
    except (MemoryError, RecursionError) as exc:
        print(f"workflow: error: {exc.__class__.__name__} (the input is too large or too deeply "
              "nested); give smaller input", file=sys.stderr)
        return 2
