"""The triangulate stage's point clouds on disk: ``points.ply`` and its header comments.

A cloud is a binary PLY (:mod:`workflow.io.mesh_io`) whose vertex properties are those of
:func:`workflow.core.triangulate.cloud_vertex_attributes` and whose ``key: value`` header
comments (:func:`ply_comments`) state the units, the frame and the capture; the mesh stage
writes the same comments into ``mesh.ply``.
"""

from __future__ import annotations

from ..core.errors import InputError
from ..core.triangulate import FRAME_TEXT, FRAMES, PointCloud, cloud_from_vertex_attributes
from . import mesh_io


def ply_comments(frame: str, capture: str) -> tuple[str, ...]:
    """Header comments of points.ply / mesh.ply (``key: value``; read back by the mesh stage)."""
    return ("units: mm", f"frame: {frame}", f"frame_axes: {FRAME_TEXT[frame]}",
            "source: 0 none, 1 matched, 2 plane-filled, 3 interpolated",
            f"capture: {capture}", "generator: workflow")


def read_points(path) -> PointCloud:
    """The triangulate stage's ``points.ply`` as a PointCloud (one-line InputError on a file
    without the ``frame: rectified|original`` header comment)."""
    verts, _, attrs, comments = mesh_io.read_ply(path)
    frame = mesh_io.ply_comment_value(comments, "frame")
    if frame not in FRAMES:
        raise InputError(f"no 'frame: rectified|original' header comment (got {frame!r})",
                         path=str(path), fix="rerun the triangulate stage")
    return cloud_from_vertex_attributes(verts, attrs, frame)
