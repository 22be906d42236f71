"""Stage ``calibrate``: stereo calibration of the project's checkerboard session.

Input: the session folder named by ``calibration:`` in project.yaml (its session.yaml and images).
Outputs in ``work/calibrate/``: ``calibration.yaml`` (see :mod:`workflow.io.calibration_io`),
``views.json`` (verdict per image pair), ``reprojection_errors.png``, ``coverage.png``.

The work is done once per session, not per project: results are cached in
``calib/<session>/work/<key>/``, ``key`` a hash of the images, session.yaml, the rig file, the
OpenCV version and the digest of the calibration code (this module and every module it imports,
:data:`CODE`), so results of older code are never reused; the stage copies them into its output.
Writes to the cache are atomic (temporary folder + rename) and serialised by a file lock
(``work/calibrate.lock``), so two processes calibrating the same session at once compute it once
and both read the same result.
Inactive for projects with already-rectified input (``calibration: {calib_txt: ...}``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from ..core.errors import CalibrationError, InputError
from ..io.digest import code_digest, sha256_file
from ..io.locks import locked
from .base import StageSpec

OUTPUTS = ("calibration.yaml", "views.json", "reprojection_errors.png", "coverage.png")
#: the calibration code: this module (detection, the quality gates, the outputs) and, through
#: its imports, workflow.core.calibrate / checkerboard / rectify and the session reader
CODE = (__name__,)


def session_key(session, pairs) -> str:
    """Content key of a session: images, session.yaml, rig file, calibration code, OpenCV."""
    import cv2

    files = [session.path] + ([session.synthetic] if session.synthetic else [])
    files += [p for pair in pairs for p in pair]
    ingredients = {"code": code_digest(CODE), "opencv": cv2.__version__,
                   "files": [[session.relative(p).as_posix(), sha256_file(p)] for p in files]}
    return hashlib.sha256(json.dumps(ingredients, sort_keys=True).encode()).hexdigest()[:16]


def calibrate_session(session_dir: str | Path, log=None) -> Path:
    """Calibrate a session (or reuse its cached result); return the result folder.

    Raises
    ------
    ConfigError, InputError, CalibrationError
        One line naming session.yaml or the offending image files.
    """
    from ..io.session import load_session

    session = load_session(session_dir)
    if session.synthetic is not None:  # a virtual rig: render the missing views first
        from ..synth import ensure_session_images

        ensure_session_images(session.root)
    pairs = session.pairs()
    key = session_key(session, pairs)
    dest = session.work_dir / key
    if (dest / "calibration.yaml").is_file():
        if log:
            log.info("calibrate: reusing %s", dest)
        return dest
    with locked(session.work_dir / "calibrate.lock", f"calibrating {session.root}"):
        if (dest / "calibration.yaml").is_file():  # another process finished it meanwhile
            return dest
        for left in session.work_dir.glob(".tmp-*"):  # of killed calibrations (made under
            shutil.rmtree(left, ignore_errors=True)     # this lock, so none is in use)
        tmp = session.work_dir / f".tmp-{key}-{os.getpid()}"
        tmp.mkdir(parents=True)
        try:
            _calibrate_into(session, pairs, tmp, log)
            os.rename(tmp, dest)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return dest


def _read_grey(paths):
    from ..io.images import read_image

    return [read_image(p, grey=True) for p in paths]


def _check_sizes(session, pairs, images) -> tuple[int, int]:
    sizes = [im.shape[1::-1] for im in images]
    common = max(set(sizes), key=sizes.count)
    odd = [(p, s) for p, s in zip([p for pair in pairs for p in pair], sizes) if s != common]
    if odd:
        listed = ", ".join(f"{p.name} is {s[0]}x{s[1]}" for p, s in odd[:4])
        more = f" and {len(odd) - 4} more" if len(odd) > 4 else ""
        raise InputError(f"images differ in size: {listed}{more}, the others "
                         f"{common[0]}x{common[1]}", path=str(session.path),
                         fix="use images of one camera resolution (no resizing or cropping)")
    return common


def _suggest_board(session, images) -> str:
    import cv2

    c, r = session.board.inner_corners
    candidates = [(c - 1, r - 1), (c + 1, r + 1), (c - 1, r), (c, r - 1), (c + 1, r), (c, r + 1)]
    for im in images[:2]:
        for size in candidates:
            if min(size) >= 2 and cv2.findChessboardCorners(
                    im, size, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
                    | cv2.CALIB_CB_FAST_CHECK)[0]:
                return (f"a {size[0]}x{size[1]} board was found in {Path(session.root).name}: "
                        f"set board.inner_corners: [{size[0]}, {size[1]}] (inner corners, not "
                        f"squares)")
    return ("check board.inner_corners (columns x rows of inner corners, not squares) and that "
            "the whole board is visible")


def _calibrate_into(session, pairs, out: Path, log) -> None:
    import numpy as np

    from ..core import calibrate as cal
    from ..core.checkerboard import board_points, detect_corners, sector_corners
    from ..core.rectify import rectified_points
    from ..io.atomic import atomic_write_json
    from ..io.calibration_io import write_calibration
    from ..io.images import write_image
    from ..io.session import wildcard_key
    from ..render.calibration import coverage_image, reprojection_chart

    flat = [p for pair in pairs for p in pair]
    images = _read_grey(flat)
    size = _check_sizes(session, pairs, images)
    pattern = tuple(session.board.inner_corners)
    opts = session.options
    dets = [detect_corners(im, pattern, max_edge_width_px=opts.max_edge_width_px) for im in images]
    views, names, left, right, idx = [], [], [], [], []
    for i, (lp, rp) in enumerate(pairs):
        dl, dr = dets[2 * i], dets[2 * i + 1]
        reason = "; ".join(f"{side}: {d.reason}" for side, d in (("left", dl), ("right", dr))
                           if not d.accepted) or None
        name = wildcard_key(session.left_glob, session.relative(lp)) or lp.stem
        views.append({"name": name, "left": lp.name, "right": rp.name,
                      "left_verdict": dl.reason or "accepted",
                      "right_verdict": dr.reason or "accepted",
                      "left_edge_width_px": dl.sharpness_px, "right_edge_width_px": dr.sharpness_px,
                      "used": reason is None, "reason": reason})
        if reason is None:
            names.append(name)
            left.append(dl.corners)
            right.append(dr.corners)
            idx.append(i)
    if not any(d.accepted for d in dets):
        files = ", ".join(p.name for p in flat[:3]) + (", ..." if len(flat) > 3 else "")
        raise CalibrationError(f"board not found in any of the {len(flat)} images ({files})",
                               path=str(session.path),
                               line=session.lines.get("board.inner_corners"),
                               key="board.inner_corners", fix=_suggest_board(session, images))
    if len(names) < cal.REFUSE_VIEWS:
        bad = "; ".join(f"{v['name']}: {v['reason']}" for v in views if not v["used"])[:300]
        raise CalibrationError(f"only {len(names)} of {len(pairs)} image pairs usable, a "
                               f"calibration needs {cal.REFUSE_VIEWS} ({bad})",
                               path=str(session.path),
                               fix="retake blurred or partial views, keeping the whole board in "
                                   "both images")
    board = board_points(pattern, session.board.square_mm)
    variants = {}
    if opts.detector in ("auto", "classic"):
        variants["classic"] = (left, right)
    if opts.detector in ("auto", "sb"):
        sb = [[sector_corners(images[2 * i + s], pattern, c[k]) for k, i in enumerate(idx)]
              for s, c in ((0, left), (1, right))]
        variants["sb"] = tuple([a if a is not None else b for a, b in zip(v, c)]
                               for v, c in zip(sb, (left, right)))
    results = {}
    for name, (lc, rc) in variants.items():
        try:
            results[name] = cal.calibrate_stereo(names, lc, rc, board, size, opts)
        except ValueError as exc:
            raise CalibrationError(str(exc), path=str(session.path), key="left",
                                   fix="swap the left and right globs") from None
    detector = min(results, key=lambda k: results[k][0].rms)
    calib, rejected = results[detector]
    left, right = variants[detector]
    for r in rejected:
        v = next(v for v in views if v["name"] == r.name)
        v.update(used=False, reason=r.reason)
    used = {n: e for n, e in zip(calib.view_names, calib.per_view_errors)}
    for v in views:
        if v["name"] in used:
            v["left_rms_px"], v["right_rms_px"] = (float(x) for x in used[v["name"]])
    kept = [names.index(n) for n in calib.view_names]
    cov = (cal.coverage([left[i] for i in kept], size),
           cal.coverage([right[i] for i in kept], size))
    refused = cal.unusable(calib)
    if refused:
        k, msg, fix = refused[0]
        raise CalibrationError(msg, path=str(session.path),
                               line=session.lines.get(f"options.{k}") if k else None,
                               key=f"options.{k}" if k else None, fix=fix)
    warnings = [{"key": f"options.{k}", "problem": msg, "fix": fix}
                for k, msg, fix in cal.quality_warnings(calib, cov, opts)]
    warnings += [{"key": f"view {v['name']}", "problem": f"view {v['name']} not used: "
                  f"{v['reason']}", "fix": cal.view_fix(v["reason"])}
                 for v in views if not v["used"]]
    write_calibration(out / "calibration.yaml", calib)
    dy = np.concatenate([np.abs(np.subtract(*(p[:, 1] for p in rectified_points(
        left[i], right[i], calib.K1, calib.D1, calib.K2, calib.D2, calib.rect)))) for i in kept])
    summary = {"session": str(session.root), "rms_px": calib.rms, "rms_left_px": calib.rms1,
               "rms_right_px": calib.rms2, "baseline_mm": calib.baseline_mm,
               "fx_px": [float(calib.K1[0, 0]), float(calib.K2[0, 0])],
               "fy_px": [float(calib.K1[1, 1]), float(calib.K2[1, 1])],
               "coverage": list(cov), "square_mm": session.board.square_mm, "detector": detector,
               "detector_rms_px": {k: r[0].rms for k, r in results.items()},
               "rectified_corner_dy_px": {"mean": float(dy.mean()), "max": float(dy.max())},
               "inner_corners": list(pattern), "image_size": list(size),
               "std_left": calib.std1, "std_right": calib.std2, "views": views,
               "warnings": warnings}
    atomic_write_json(out / "views.json", summary)
    rej = [(r.name, r.rms_px) for r in rejected]
    write_image(out / "reprojection_errors.png",
                reprojection_chart(list(calib.view_names), calib.per_view_errors, calib.rms, rej))
    first = next(i for i, v in enumerate(views) if v["name"] == calib.view_names[0])
    panel = [coverage_image(images[2 * first + s], [c[s] for c in
                            zip([left[i] for i in kept], [right[i] for i in kept])])
             for s in (0, 1)]
    write_image(out / "coverage.png", np.hstack([panel[0], np.full((size[1], 8, 3), 255, np.uint8),
                                                 panel[1]]))
    if log:
        log.info("calibrate: %s: RMS %.3f px, baseline %.2f mm, %d views used", session.root.name,
                 calib.rms, calib.baseline_mm, len(calib.view_names))


def summary(result_dir: Path) -> dict:
    """The ``views.json`` summary of a calibration result folder."""
    return json.loads((Path(result_dir) / "views.json").read_text())


def _files(project, params) -> list[Path]:
    from ..io.session import load_session

    session = load_session(project.calibration)
    rig = [session.synthetic] if session.synthetic else []
    return [session.path] + rig + session.image_files()


def run(ctx) -> None:
    dest = calibrate_session(ctx.project.calibration, ctx.log)
    for name in OUTPUTS:
        shutil.copy2(dest / name, ctx.out / name)
    s = summary(dest)
    ctx.metric("rms_px", s["rms_px"])
    ctx.metric("baseline_mm", s["baseline_mm"])
    ctx.metric("fx_px", s["fx_px"])
    ctx.metric("views_used", sum(v["used"] for v in s["views"]))
    ctx.metric("views_rejected", {v["name"]: v["reason"] for v in s["views"] if not v["used"]})
    for w in warnings(s):
        ctx.warn(w)


def warnings(s: dict) -> list[str]:
    """The calibration's warnings, one line each with its fix, from a ``views.json`` summary."""
    return [f"{w['problem']}; {w['fix']}" for w in s.get("warnings", [])]


SPEC = StageSpec(
    name="calibrate",
    run=run,
    files=_files,
    libraries=("numpy", "opencv-contrib-python-headless"),
    applies=lambda project: project.calibration is not None and project.rectified is None,
    description="stereo calibration of the checkerboard session (cached in the session)",
)
