"""Command line entry: ``workflow COMMAND ...`` with the subcommands of :mod:`.commands`.

Each subcommand is a module of this package (``HELP``, ``add_arguments``, ``run``); this module
only builds the parser, sets up logging and turns errors into one line.
Exit codes: 0 success, 2 bad input or usage, 1 a stage failed. User errors print one line.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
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

    if argv and argv[0] in COMMANDS:  # a command defines its arguments only when used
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
