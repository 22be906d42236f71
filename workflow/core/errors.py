"""Errors a user can act on.

Every error raised for bad input is a :class:`WorkflowError` (or a subclass). The CLI prints
``str(error)`` as one line and exits with ``error.exit_code``; no traceback. The message should
name the file, the problem and the fix, e.g.::

    calib/rig1/session.yaml: board.inner_corners: board not found in 14 of 14 images; check the
    inner-corner count (columns x rows of *inner* corners, not squares)
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(name: object, known: Iterable, listing: str = "known keys: ") -> str:
    """The fix for an unknown name: ``did you mean 'x'?`` for the closest known name, else
    ``listing`` followed by all of them (in the order given).

    One cutoff (0.5 of difflib's similarity ratio) for every message of the package, so a typo
    gets the same help wherever it is made.
    """
    known = [str(k) for k in known]
    close = difflib.get_close_matches(str(name), known, n=1, cutoff=0.5)
    return f"did you mean '{close[0]}'?" if close else listing + ", ".join(known)


class WorkflowError(Exception):
    """Base class. ``exit_code`` 2 means bad input or usage."""

    exit_code = 2

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None,
                 key: str | None = None, fix: str | None = None):
        self.raw_message = message
        self.path = path
        self.line = line
        self.key = key
        self.fix = fix
        super().__init__(self.format())

    def format(self) -> str:
        where = ""
        if self.path:
            where = str(self.path)
            if self.line:
                where += f":{self.line}"
            where += ": "
        key = f"{self.key}: " if self.key else ""
        fix = f"; {self.fix}" if self.fix else ""
        return f"{where}{key}{self.raw_message}{fix}"


class ConfigError(WorkflowError):
    """project.yaml / session.yaml / scene.yaml is invalid."""


class InputError(WorkflowError):
    """An input file is missing, unreadable or inconsistent (images, calibration, disparity)."""


class CalibrationError(WorkflowError):
    """Calibration failed a quality gate or could not be computed."""


class StageError(WorkflowError):
    """A stage failed while running; exit code 1."""

    exit_code = 1


class LockedError(WorkflowError):
    """Another run holds the project's lock."""

    exit_code = 2
