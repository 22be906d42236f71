"""Extra CLI subcommands, each in its own module (imported only when used).

A module listed here provides ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int`` (exit code). It raises WorkflowError for bad input; the CLI turns that into
one line on stderr and the error's exit code.
"""

COMMANDS: dict[str, str] = {
    "calibrate": "workflow.calibrate_cli",
    "stereo": "workflow.stereo_cli",
    "eval": "workflow.eval_cli",
    "synth": "workflow.synth.cli",
    # "name": "workflow.module",
}
