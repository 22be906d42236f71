"""Extra CLI subcommands, each in its own module (imported only when used).

A module listed here provides ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int`` (exit code). It raises WorkflowError for bad input; the CLI turns that into
one line on stderr and the error's exit code.
"""

COMMANDS: dict[str, str] = {
    "calibrate": "workflow.cli.calibrate",
    "stereo": "workflow.cli.stereo",
    "eval": "workflow.cli.eval",
    "synth": "workflow.cli.synth",
    # "name": "workflow.module",
}
