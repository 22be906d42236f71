"""Resolve a project's captures to image files, for stages that read raw captures.

Layout contract of per-capture stage outputs: ``<stage folder>/<capture name>/...``.
A synthetic capture is rendered by the ``synth`` stage into
``work/synth/<capture>/left.png``, ``right.png`` and ``truth/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..core.errors import InputError


@dataclass(frozen=True)
class CapturePair:
    name: str
    left: Path
    right: Path


def capture_pairs(ctx) -> list[CapturePair]:
    """The raw left/right image files of every capture of ``ctx.project``."""
    pairs = []
    for cap in ctx.project.captures:
        if cap.synthetic is not None:
            synth = ctx.optional("synth")
            if synth is None:
                raise InputError("synthetic capture but the synth stage is not available",
                                 path=str(ctx.project.path), line=cap.line,
                                 fix="give left/right image files instead")
            base = synth / cap.name
            pairs.append(CapturePair(cap.name, base / "left.png", base / "right.png"))
        else:
            pairs.append(CapturePair(cap.name, cap.left, cap.right))
    return pairs


def multiview(project) -> bool:
    """Two or more captures of one object: register and fuse run (``stages.register.multiview``,
    default true; false for a project of unrelated scenes)."""
    params = project.stage_params.get("register")
    return len(project.captures) >= 2 and getattr(params, "multiview", True)
