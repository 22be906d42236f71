"""``workflow batch PROJECT.yaml ...``: many projects on a Dask cluster (docs/batch.md)."""

from __future__ import annotations

import logging
import sys

HELP = "run many projects on a Dask cluster (local, or --scheduler ADDRESS)"

log = logging.getLogger("workflow")


def add_arguments(parser) -> None:
    parser.add_argument("projects", nargs="+", metavar="PROJECT", help="project.yaml files")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="an existing cluster's scheduler (tcp://host:8786, from `dask "
                        "scheduler`); without it a local cluster is started")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="worker processes of the local cluster (default: one per core; "
                        "one thread each)")
    parser.add_argument("--parallel", type=int, metavar="P",
                        help="projects in flight at a time (default: 2 x worker threads + 1)")
    parser.add_argument("--until", metavar="S", help="stop after stage S")
    parser.add_argument("--force", action="store_true", help="rerun every stage")
    parser.add_argument("--set", action="append", default=[], metavar="STAGE.PARAM=VALUE",
                        help="override a parameter in every project for this run")


def run(args) -> int:
    from ..core.errors import ConfigError
    from ..pipeline.batch import connect, run_batch

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: must be at least 1 (got {args.workers})")
    if args.workers is not None and args.scheduler:
        raise ConfigError("--workers: only for the local cluster; the cluster at --scheduler "
                          "has the workers started for it", fix="leave one of them out")
    if not args.verbose:  # stage lines of many projects at once would interleave
        for h in log.handlers:
            if not isinstance(h, logging.FileHandler):
                h.setLevel(logging.WARNING)
    client, cluster = connect(args.scheduler, args.workers)
    resume = "workflow batch" + (f" --scheduler {args.scheduler}" if args.scheduler else "")
    try:
        outcomes = run_batch(args.projects, client, overrides=args.set, force=args.force,
                             until=args.until,
                             parallel=args.parallel, resume=resume,
                             report=lambda line: print(line, file=sys.stderr, flush=True))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    failed = [o for o in outcomes if not o.ok]
    print(f"batch: {len(outcomes) - len(failed)} of {len(outcomes)} project(s) done, "
          f"{len(failed)} failed", file=sys.stderr)
    return max((o.exit_code for o in failed), default=0)
