"""``workflow synth SCENE.yaml --out DIR``: render one synthetic capture with its ground truth."""

from __future__ import annotations

import time
from pathlib import Path

HELP = "render a synthetic stereo capture (scene YAML) with exact ground truth"


def add_arguments(parser) -> None:
    parser.add_argument("scene", type=Path,
                        help="scene YAML (see docs/synthetic.md), or a calibration session folder "
                             "(holding session.yaml with synthetic: rig.yaml) to render its views")
    parser.add_argument("--out", type=Path, help="output folder for a scene: left.png, "
                                                  "right.png, truth/")


def run(args) -> int:
    from ..synth.scene import render_capture
    from ..synth.session import ensure_session_images

    t0 = time.monotonic()
    if args.scene.is_dir():
        ensure_session_images(args.scene)
        print(f"session images in {args.scene / 'images'} ({time.monotonic() - t0:.1f} s)")
        return 0
    if args.out is None:
        from ..core.errors import ConfigError
        raise ConfigError("--out is missing", path=str(args.scene),
                          fix="give the output folder: workflow synth SCENE.yaml --out DIR")
    meta = render_capture(args.scene, args.out)
    print(f"rendered {args.scene} into {args.out} ({time.monotonic() - t0:.1f} s)")
    for o in meta["objects"]:
        print(f"  {o['name']:<14} {o['type']:<9} bbox {o['bbox_left_px']}")
    return 0
