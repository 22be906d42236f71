"""Screenshot a report's interactive 3-D view in headless Chromium (software WebGL).

Usage (after ``workflow run projects/turntable/project.yaml``)::

    .venv/bin/python bench/report_view_chromium.py projects/turntable/report /tmp/view.png

Opens ``index.html`` from a ``file://`` URL in a window 1400 px tall (the view is below the
dimension table) and writes the screenshot. Prints the share of strongly coloured pixels (the
page's text and tables are grey on white; a blank WebGL canvas is white) and whether the page
holds any ``http(s)://`` reference (it must fetch nothing).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np


def main(report: str, png: str) -> None:
    from workflow.io.images import read_image

    page = Path(report).resolve() / "index.html"
    text = page.read_text(encoding="utf-8")
    refs = sorted(set(re.findall(r"https?://[^\s'\"<>]+", text)))
    exe = shutil.which("chromium") or sys.exit("chromium is not installed")
    subprocess.run([exe, "--headless", "--no-sandbox", "--use-gl=angle",
                    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                    "--window-size=1200,1400", "--virtual-time-budget=15000",
                    f"--screenshot={png}", page.as_uri()],
                   check=True, capture_output=True, timeout=300)
    img = read_image(png).astype(int)
    coloured = ((img.max(axis=-1) - img.min(axis=-1)) > 40).mean()
    print(f"{png}: {img.shape[1]}x{img.shape[0]}, coloured share {coloured:.3f}; "
          f"http(s) references in the page: {refs or 'none'}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
