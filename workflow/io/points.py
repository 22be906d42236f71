"""The triangulate stage's ``points.ply`` read back as a point cloud
(:class:`~workflow.core.triangulate.PointCloud`)."""

from __future__ import annotations

from ..core.errors import InputError
from ..core.triangulate import FRAMES, PointCloud, cloud_from_vertex_attributes
from . import mesh_io


def read_points(path) -> PointCloud:
    """The triangulate stage's ``points.ply`` as a PointCloud (one-line InputError on a file
    without the ``frame: rectified|original`` header comment)."""
    verts, _, attrs, comments = mesh_io.read_ply(path)
    frame = mesh_io.ply_comment_value(comments, "frame")
    if frame not in FRAMES:
        raise InputError(f"no 'frame: rectified|original' header comment (got {frame!r})",
                         path=str(path), fix="rerun the triangulate stage")
    return cloud_from_vertex_attributes(verts, attrs, frame)
