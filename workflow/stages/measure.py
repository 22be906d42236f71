"""Stage ``measure``: check the model against the measured objects of project.yaml.

Dimension checks in the style of VDI/VDE 2634 (ALGORITHMS.md section 6).

Inputs
------
``triangulate``      ``<cap>/points.ply`` (mm, its ``frame`` comment, row/col of each point)
``rectify``          ``<cap>/stereo.yaml``, ``<cap>/left.png``, ``<cap>/right.png``
``planefill|match``  ``<cap>/disparity.pfm`` (distance and checkerboard-by-disparity objects)
``mesh?``            ``<cap>/mesh.ply`` (compared with a reference where an object asks for it)
``fuse?``            ``mesh.ply``: the fused model of all captures (common frame). Where it is
                     active, box/sphere/ball_bar/plane/reference objects without ``capture:``
                     are measured on it (``"capture": "fused"``), from surface samples.
``synth?``           ``<cap>/truth/scene.ply`` (the reference ``truth``)

Outputs
-------
``measurements.json``  list of ``{name, type, capture, points_used, pass, problem,
                       quantities: [{quantity, measured, true, error, error_pct, unit,
                       tolerance, pass}]}``; ``pass`` is null where no tolerance applies.
``<cap>/<object>.vertex_error_mm.npy``  signed distance of every mesh vertex to the reference
                       (float32, NaN beyond ``max_distance_mm``), for ``reference`` objects.

All fits work in the rig frame (original left camera, mm; for the fused model, that of the
reference capture). The metric ``checks_failed`` counts
objects out of tolerance; with ``fail_on_check: true`` the CLI exits 1 after the run (so the
results and the report are still written).

This module declares the stage; the models measured on (one capture's data, the fused model)
are in :mod:`workflow.stages.measuring.measurable`, one measurer per object type in
:mod:`workflow.stages.measuring.measurers`, the fits in :mod:`workflow.core.fit`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.options import param
from .base import StageSpec


@dataclass(frozen=True)
class MeasureParams:
    points: str = param("all", "which model points the fits use: 'all', or only 'matched' "
                        "ones (not plane-filled or interpolated)", choices=("all", "matched"))
    seed: int = param(0, "random seed of the RANSAC samples (and of the fused model's surface "
                      "samples)", min=0)
    surface_samples: int = param(50_000, "points sampled uniformly by area over the fused "
                                 "model's surface inside each object's region", min=1000)


def _reference_files(project) -> list[Path]:
    return [(project.root / o.spec.reference).resolve() for o in project.objects
            if o.type == "reference" and o.spec.reference != "truth"]


def _files(project, params) -> list[Path]:
    return _reference_files(project)


def _record(obj, model, ctx) -> dict:
    from .measuring.measurers import measure_object

    rec = measure_object(obj, model, ctx)
    if rec["problem"]:
        ctx.warn(f"{obj.name}: {rec['problem']}")
    for q in rec["quantities"]:
        if q["measured"] is not None and q["true"] is not None:
            ctx.metric(f"{obj.name}: {q['quantity']}", round(q["measured"], 4))
    return rec


def run(ctx) -> None:
    """Measure every object on its model (:class:`~.measuring.measurable.Models`)."""
    from ..io.atomic import atomic_write_json
    from .measuring.measurable import Models

    models = Models(ctx)
    results = [_record(obj, models.for_object(obj), ctx)
               for obj in ctx.progress(ctx.project.objects, desc="measure")]
    failed = [r["name"] for r in results if r["pass"] is False]
    atomic_write_json(ctx.out / "measurements.json", results)
    ctx.metric("objects", len(results))
    ctx.metric("checks_failed", len(failed))
    if failed:
        ctx.warn("out of tolerance: " + ", ".join(failed))


SPEC = StageSpec(
    name="measure",
    run=run,
    params=MeasureParams,
    inputs=("triangulate", "rectify", "disparity=planefill|match", "mesh?", "fuse?", "synth?"),
    files=_files,
    libraries=("numpy", "opencv-contrib-python-headless", "open3d", "scipy"),
    applies=lambda project: bool(project.objects),
    description="dimension checks against the measured objects (VDI/VDE 2634-style)",
)
