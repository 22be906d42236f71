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


#: what to do about an operating-system error, by errno name
_OS_FIXES = {
    "EACCES": "check the permissions (the folder must be writable by you), or copy the project "
              "to a folder you own",
    "EPERM": "check the permissions (the folder must be writable by you), or copy the project to "
             "a folder you own",
    "EROFS": "the file system is read-only: copy the project to a writable place",
    "ENOSPC": "free some disk space, then run again (finished stages are kept)",
    "EDQUOT": "free some space within your disk quota, then run again",
    "EISDIR": "give a file path, not a folder",
    "ENOTDIR": "a part of the path is a file, not a folder: check the path",
    "ENOENT": "check the path",
    "EEXIST": "choose a path that does not exist yet",
    "ENAMETOOLONG": "use a shorter path",
    "EMFILE": "too many open files: raise the limit (ulimit -n) or close other programs",
}


def os_error(exc: OSError, path=None, what: str | None = None,
             cls: type[WorkflowError] | None = None) -> WorkflowError:
    """A one-line :class:`InputError` (or ``cls``) for an ``OSError`` (permission denied,
    read-only file system, disk full, is a folder, ...), naming the path and what to do."""
    import errno

    name = errno.errorcode.get(exc.errno or 0, "")
    where = exc.filename if exc.filename is not None else path
    problem = (exc.strerror or exc.__class__.__name__).lower()
    if what:
        problem = f"{what}: {problem}"
    return (cls or InputError)(problem, path=str(where) if where is not None else None,
                               fix=_OS_FIXES.get(name, "check the path and its permissions"))
