"""OpenCV ``cv2.FileStorage`` YAML files read with one-line errors (calibration.yaml, stereo.yaml)."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from ..core.errors import InputError


@contextmanager
def read_storage(path, *, what: str, fix_missing: str, fix_key: str
                 ) -> Iterator[tuple[object, Callable[[str], object]]]:
    """Open ``path`` for reading; yield ``(fs, node)``.

    ``node(key)`` returns the file node or raises a one-line :class:`InputError` naming the
    missing key (fix ``fix_key``); a missing file is ``"<what> not found"`` (fix
    ``fix_missing``). The storage is released on exit.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found", path=str(path), fix=fix_missing)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)

    def node(key: str):
        n = fs.getNode(key)
        if n.empty():
            raise InputError(f"missing key {key}", path=str(path), fix=fix_key)
        return n

    try:
        yield fs, node
    finally:
        fs.release()
