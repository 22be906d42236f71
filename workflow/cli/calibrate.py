"""``workflow calibrate calib/SESSION [--out FILE]``: calibrate one session and print a summary.

The result is the session's cached calibration (``calib/<session>/work/<key>/``, shared with every
project that uses the session); ``--out`` also copies ``calibration.yaml`` to FILE.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

HELP = "calibrate a checkerboard session (calib/SESSION) and print RMS, baseline, views"


def add_arguments(parser) -> None:
    parser.add_argument("session", help="session folder holding session.yaml (e.g. calib/rig1)")
    parser.add_argument("--out", metavar="FILE", help="also write calibration.yaml to FILE")


def _pct(share: float) -> str:
    return f"{math.floor(1000 * share) / 10:.1f}"


def format_summary(s: dict, result_dir: Path) -> str:
    """Human-readable lines of a calibration summary (``views.json``)."""
    used = [v for v in s["views"] if v["used"]]
    rejected = [v for v in s["views"] if not v["used"]]
    lines = [
        f"session      {s['session']}",
        f"board        {s['inner_corners'][0]}x{s['inner_corners'][1]} inner corners, "
        f"{s['square_mm']:g} mm squares; images {s['image_size'][0]}x{s['image_size'][1]}",
        f"stereo RMS   {s['rms_px']:.3f} px (left {s['rms_left_px']:.3f}, right "
        f"{s['rms_right_px']:.3f})",
        f"baseline     {s['baseline_mm']:.2f} mm "
        f"({s['baseline_mm'] / s['square_mm']:.3f} squares)",
        f"focal        left fx {s['fx_px'][0]:.1f} fy {s['fy_px'][0]:.1f} "
        f"(+- {s['std_left']['fx']:.2f}, {s['std_left']['fy']:.2f}) px; "
        f"right fx {s['fx_px'][1]:.1f} fy {s['fy_px'][1]:.1f} "
        f"(+- {s['std_right']['fx']:.2f}, {s['std_right']['fy']:.2f}) px",
        f"rectified    board corners |dy| mean {s['rectified_corner_dy_px']['mean']:.3f} px, max "
        f"{s['rectified_corner_dy_px']['max']:.3f} px (corner detector: {s['detector']})",
        # rounded down, as in the warnings: 29.98 % is short of a 30 % recommendation
        f"coverage     left {_pct(s['coverage'][0])} %, right {_pct(s['coverage'][1])} %",
        f"views        {len(used)} used, {len(rejected)} rejected",
    ]
    lines += [f"  rejected   {v['left']} + {v['right']}: {v['reason']}" for v in rejected]
    lines += [f"warning      {w['problem']}; {w['fix']}" for w in s.get("warnings", [])
              if w["key"].startswith("options.")]
    lines.append(f"result       {result_dir}")
    return "\n".join(lines)


def run(args) -> int:
    import logging

    from ..stages.calibrate import calibrate_session, summary

    result = calibrate_session(args.session, logging.getLogger("workflow"))
    print(format_summary(summary(result), result))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(result / "calibration.yaml", out)
        print(f"wrote        {out}")
    return 0
