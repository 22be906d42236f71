"""The stage registry: one ordered tuple of stage module names.

Each name is a module ``workflow.stages.<name>`` defining ``SPEC``. The runner imports them
lazily, orders them by their declared inputs (a topological sort; ties keep this order) and skips
stages whose ``applies(project)`` is false. A stage that is not built yet is not listed here.
"""

REGISTRY: tuple[str, ...] = (
    # add a stage by adding its module name here, in pipeline order
    "synth",
    "calibrate",
    "rectify",
    "denoise",
    "match",
    "planefill",
    "triangulate",
    "mesh",
    "register",
    "fuse",
    "texture",
    "measure",
    "report",
)
