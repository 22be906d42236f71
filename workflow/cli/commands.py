"""The subcommands of ``workflow``, each in its own module (imported only when used).

A module listed here provides ``HELP`` (one line, shown by ``workflow --help``; read from the
source without importing the module), ``add_arguments(parser)`` and ``run(args) -> int`` (exit
code). It raises WorkflowError for bad input; the CLI turns that into one line on stderr and the
error's exit code. Every subcommand also takes ``-q/--quiet`` and ``-v/--verbose``.
"""

COMMANDS: dict[str, str] = {
    # project commands (workflow.pipeline)
    "run": "workflow.cli.run",
    "status": "workflow.cli.status",
    "check": "workflow.cli.check",
    "clean": "workflow.cli.clean",
    "init": "workflow.cli.scaffold",
    "batch": "workflow.cli.batch",
    # single-session / single-pair commands (stages, core)
    "calibrate": "workflow.cli.calibrate",
    "stereo": "workflow.cli.stereo",
    "eval": "workflow.cli.eval",
    "synth": "workflow.cli.synth",
}
