"""``calibration.yaml``: a stereo calibration as cv2.FileStorage YAML.

Keys: ``K1 D1 K2 D2 R T E F`` (OpenCV conventions, ``T`` in mm, ``R, T`` = right-from-left),
``image_size`` ([width, height]), ``rms`` (stereo RMS, px), ``rms1 rms2`` (single-camera RMS),
the rectification ``R1 R2 P1 P2 Q`` and its ``alpha``, ``view_names`` and ``per_view_errors``
(N x 2: RMS in the left and right image per used view, px), ``std1 std2`` (standard deviations of
fx fy cx cy k1 k2 p1 p2 k3 from cv2.calibrateCameraExtended) and ``baseline_mm``. Read it in C++
or Python with ``cv2.FileStorage(path, cv2.FILE_STORAGE_READ)``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


MATRICES = ("K1", "D1", "K2", "D2", "R", "T", "E", "F")
RECT = ("R1", "R2", "P1", "P2", "Q")


def write_calibration(path: str | os.PathLike, calib) -> Path:
    """Write a :class:`~workflow.core.calibrate.StereoCalibration` atomically."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.yaml")
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    for k in MATRICES:
        fs.write(k, np.asarray(getattr(calib, k), dtype=np.float64))
    fs.write("image_size", np.array(calib.image_size, dtype=np.int32).reshape(1, 2))
    fs.write("rms", float(calib.rms))
    fs.write("rms1", float(calib.rms1))
    fs.write("rms2", float(calib.rms2))
    fs.write("baseline_mm", calib.baseline_mm)
    for k in RECT:
        fs.write(k, np.asarray(getattr(calib.rect, k), dtype=np.float64))
    fs.write("alpha", float(calib.rect.alpha))
    fs.startWriteStruct("view_names", cv2.FILE_NODE_SEQ)
    for n in calib.view_names:
        fs.write("", str(n))
    fs.endWriteStruct()
    fs.write("per_view_errors", np.asarray(calib.per_view_errors, dtype=np.float64).reshape(-1, 2))
    for name, std in (("std1", calib.std1), ("std2", calib.std2)):
        fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
        for k, v in std.items():
            fs.write(k, float(v))
        fs.endWriteStruct()
    fs.release()
    os.replace(tmp, path)
    return path


def read_calibration(path: str | os.PathLike):
    """Read ``calibration.yaml`` into a :class:`~workflow.core.calibrate.StereoCalibration`.

    Raises
    ------
    InputError
        When the file is missing or lacks a key.
    """
    from ..core.calibrate import StereoCalibration
    from ..core.rectify import Rectification
    from .filestorage import read_storage

    with read_storage(path, what="calibration",
                      fix_missing="run 'workflow calibrate SESSION' or the calibrate stage",
                      fix_key="recalibrate: 'workflow calibrate SESSION'") as (fs, node):
        mats = {k: node(k).mat() for k in MATRICES + RECT}
        size = node("image_size").mat().reshape(-1)
        image_size = (int(size[0]), int(size[1]))
        names = node("view_names")
        std = {}
        for s in ("std1", "std2"):
            n = fs.getNode(s)
            std[s] = {k: n.getNode(k).real() for k in n.keys()} if not n.empty() else {}
        rect = Rectification(mats["R1"], mats["R2"], mats["P1"], mats["P2"], mats["Q"],
                             node("alpha").real(), image_size)
        per_view = fs.getNode("per_view_errors").mat()
        return StereoCalibration(
            mats["K1"], mats["D1"], mats["K2"], mats["D2"], mats["R"], mats["T"], mats["E"],
            mats["F"], image_size, node("rms").real(), rect,
            tuple(names.at(i).string() for i in range(names.size())),
            np.zeros((0, 2)) if per_view is None else per_view, std["std1"], std["std2"],
            fs.getNode("rms1").real(), fs.getNode("rms2").real())
