"""The command line: ``workflow run|status|check|clean|init`` and the extra subcommands.

Top layer of the package; everything it does is delegated to :mod:`workflow.pipeline`
(project runs) or to the stages and core (single-pair commands).
"""

from .main import main

__all__ = ["main"]
