"""``workflow run PROJECT``: run the project's stages; up-to-date stages come from the cache."""

from __future__ import annotations

import logging
import sys
import time

from ..core.errors import WorkflowError

HELP = "run the project's stages (cached)"

log = logging.getLogger("workflow")


def add_arguments(parser) -> None:
    parser.add_argument("project", help="path to project.yaml")
    parser.add_argument("--from", dest="from_", metavar="S", help="start at stage S")
    parser.add_argument("--until", metavar="S", help="stop after stage S")
    parser.add_argument("--only", metavar="S", help="run only stage S")
    parser.add_argument("--force", nargs="*", metavar="S", default=None,
                        help="rerun stage(s) S even if up to date (all selected if no name)")
    parser.add_argument("--set", action="append", default=[], metavar="STAGE.PARAM=VALUE",
                        help="override a parameter for this run")
    parser.add_argument("--dry-run", action="store_true", help="say what would run and why")


def _resume_hint(args) -> str:
    return f"resume with: workflow run {args.project}"


def run(args) -> int:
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
