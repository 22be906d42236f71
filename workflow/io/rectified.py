"""The rectified-pair geometry every stage after ``rectify`` reads: ``stereo.yaml``.

One file per capture, ``work/rectify/<capture>/stereo.yaml`` (cv2.FileStorage YAML), holding
the ideal rectified camera of the left view and the baseline::

    f_px, cx_px, cy_px     left rectified camera (square pixels)
    cx_right_px            right rectified principal point x (doffs = cx_right_px - cx_px)
    baseline_mm            distance between the rectified optical centres
    image_size             [width, height]
    Q                      4x4 reprojection matrix: [x, y, d, 1] -> homogeneous X, Y, Z (mm)
    R1                     3x3 rotation original-left-camera -> rectified-left-camera
                           (identity for already-rectified inputs)

Depth for a left-view disparity d (left x matches right x - d):
``Z = f * B / (d + doffs)``, ``X = (x - cx) * Z / f``, ``Y = (y - cy) * Z / f`` in mm, in the
left *rectified* camera frame (x right, y down, z forward). The original left camera frame is
``X_orig = R1.T @ X_rect``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..core.camera import RectifiedGeometry


def write_geometry(path: str | os.PathLike, g: RectifiedGeometry) -> Path:
    """Write ``stereo.yaml`` (atomically: FileStorage to a temp name, then rename)."""
    import cv2

    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.yaml")
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    fs.write("f_px", float(g.f_px))
    fs.write("cx_px", float(g.cx_px))
    fs.write("cy_px", float(g.cy_px))
    fs.write("cx_right_px", float(g.cx_right_px))
    fs.write("baseline_mm", float(g.baseline_mm))
    fs.write("image_size", np.array(g.image_size, dtype=np.int32).reshape(1, 2))
    fs.write("Q", g.Q)
    fs.write("R1", np.asarray(g.R1, dtype=np.float64))
    fs.release()
    os.replace(tmp, path)
    return path


def read_geometry(path: str | os.PathLike) -> RectifiedGeometry:
    from .filestorage import read_storage

    with read_storage(path, what="rectified geometry",
                      fix_missing="run the rectify stage first (workflow run PROJECT.yaml)",
                      fix_key="rerun the rectify stage") as (fs, node):
        def num(k):
            return float(node(k).real())
        size = fs.getNode("image_size").mat().reshape(-1)
        R1 = fs.getNode("R1").mat()
        return RectifiedGeometry(num("f_px"), num("cx_px"), num("cy_px"), num("cx_right_px"),
                                 num("baseline_mm"), (int(size[0]), int(size[1])),
                                 np.eye(3) if R1 is None else R1)
