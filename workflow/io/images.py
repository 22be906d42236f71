"""Image and disparity I/O. The only place that deals with file formats of images.

Colour images are returned as OpenCV does (BGR, uint8). Disparities follow the Middlebury
convention: float32, ``inf`` where unknown, left pixel x matches right pixel x - d; stored as PFM
(little-endian, rows bottom to top).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from .atomic import atomic_write_bytes

#: largest image decoded, pixels (250 Mpx: above any camera's frame; 20000 x 20000 would need
#: 1.2 GB as BGR, and more as the float arrays of the stages)
MAX_PIXELS = 250_000_000


def header_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG, JPEG or PNM header, without decoding; ``None`` if the
    format is another or the header is not understood."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"\xff\xd8":  # JPEG: walk the segments to a start-of-frame marker
        i = 2
        while i + 9 <= len(head) and head[i] == 0xFF:
            marker, length = head[i + 1], int.from_bytes(head[i + 2:i + 4], "big")
            if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD,
                          0xCE, 0xCF):
                return int.from_bytes(head[i + 7:i + 9], "big"), int.from_bytes(head[i + 5:i + 7],
                                                                                 "big")
            i += 2 + length
        return None
    m = re.match(rb"P[1-6]\s+(?:#[^\n]*\n\s*)*(\d+)\s+(?:#[^\n]*\n\s*)*(\d+)", head)
    return (int(m.group(1)), int(m.group(2))) if m else None


def read_image(path: str | os.PathLike, *, grey: bool = False) -> np.ndarray:
    """Read an image (uint8 BGR, or grey with ``grey=True``); one-line InputError if unreadable
    or larger than :data:`MAX_PIXELS` (judged from the header, before decoding)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=str(path), fix="check the path and the file name")
    size = header_size(path)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise InputError(f"image of {size[0]}x{size[1]} pixels is larger than the limit of "
                         f"{MAX_PIXELS // 1_000_000} Mpx (nothing decoded)", path=str(path),
                         fix="give the camera's image, or scale it down")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise InputError("not a readable image", path=str(path),
                         fix="give a PNG, JPEG, PPM/PGM or TIFF file")
    return img


def write_image(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write an image atomically; the format follows the suffix (PNG is lossless, deterministic)."""
    import cv2

    path = Path(path)
    ext = path.suffix.lower() or ".png"
    params = [cv2.IMWRITE_PNG_COMPRESSION, 3] if ext == ".png" else []
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise InputError("could not encode image", path=str(path), fix="use a .png path")
    return atomic_write_bytes(path, buf.tobytes())


def write_pfm(path: str | os.PathLike, data: np.ndarray) -> Path:
    """Write a float32 H x W (or H x W x 3) array as little-endian PFM, rows bottom to top."""
    data = np.asarray(data, dtype=np.float32)
    if data.ndim == 2:
        header = b"Pf\n"
    elif data.ndim == 3 and data.shape[2] == 3:
        header = b"PF\n"
    else:
        raise ValueError(f"PFM needs H x W or H x W x 3, got {data.shape}")
    h, w = data.shape[:2]
    body = np.flipud(data).astype("<f4").tobytes()
    return atomic_write_bytes(path, header + f"{w} {h}\n-1.0\n".encode() + body)


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """Read a PFM file into a float32 array (top row first). Scale is *not* applied."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=str(path), fix="check the path")
    raw = path.read_bytes()
    m = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw)
    if not m:
        raise InputError("not a PFM file (bad header)", path=str(path),
                         fix="give a float32 PFM written as Middlebury does")
    try:
        kind, w, h, scale = m.group(1), int(m.group(2)), int(m.group(3)), float(m.group(4))
    except ValueError:
        kind, w, h, scale = None, 0, 0, 0.0
    if not (w > 0 and h > 0 and np.isfinite(scale) and scale != 0):
        raise InputError(f"not a PFM file (bad header: {raw[:m.end()].strip()[:40]!r})",
                         path=str(path), fix="give a float32 PFM written as Middlebury does")
    ch = 3 if kind == b"PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    n = w * h * ch
    have = (len(raw) - m.end()) // 4
    if have < n:  # frombuffer would raise for a short buffer
        raise InputError(f"PFM truncated: {have} of {n} values ({w}x{h})", path=str(path),
                         fix="re-export the file")
    arr = np.frombuffer(raw, dtype=dtype, count=n, offset=m.end())
    arr = arr.reshape((h, w, ch) if ch == 3 else (h, w))
    return np.flipud(arr).astype(np.float32)



def load_disparity(path: str | os.PathLike, geometry) -> np.ndarray:
    """Read a disparity PFM and check its size against the rectification ``geometry``
    (:class:`~workflow.core.camera.RectifiedGeometry`; one-line InputError)."""
    disp = read_pfm(path)
    w, h = geometry.image_size
    if disp.shape != (h, w):
        raise InputError(f"disparity is {disp.shape[1]}x{disp.shape[0]} but the rectification "
                         f"is {w}x{h}", path=str(path),
                         fix="rerun the stages from match so both come from the same "
                             "rectified images (workflow run PROJECT.yaml --from match)")
    return disp


def check_pair(left: np.ndarray, right: np.ndarray, min_disp: int, max_disp: int,
               left_path=None, right_path=None) -> None:
    """One-line :class:`InputError` for a pair or a disparity range that cannot be matched."""
    if left.shape[:2] != right.shape[:2]:
        raise InputError(f"left and right images differ in size ({left.shape[1]}x{left.shape[0]} "
                         f"vs {right.shape[1]}x{right.shape[0]})", path=right_path,
                         fix="give both views of one rectified pair (rectify them first)")
    if max_disp <= min_disp:
        raise InputError(f"maximum disparity {max_disp} is not above the minimum {min_disp}",
                         key="--max-disparity", fix="give a maximum larger than the minimum")
    width = left.shape[1]
    if max_disp - min_disp > width:
        raise InputError(f"disparity range {min_disp}..{max_disp} ({max_disp - min_disp} px) is "
                         f"wider than the image ({width} px)", path=left_path,
                         key="--max-disparity", fix=f"use a range of at most {width} px")
