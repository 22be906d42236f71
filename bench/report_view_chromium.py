"""Screenshot a report's interactive 3-D view in headless Chromium (software WebGL).

Usage (after ``workflow run projects/turntable/project.yaml``)::

    .venv/bin/python bench/report_view_chromium.py projects/turntable/report /tmp/view.png

Opens ``index.html`` from a ``file://`` URL with the network off (``--proxy-server`` pointing
nowhere, so a page that fetched anything would show it broken), scrolls the view to the top of
the window and writes the screenshot. Prints the share of strongly coloured pixels in the
canvas's part of the window (a blank WebGL canvas is white) and whether the page holds any
``http(s)://`` reference.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(report: str, png: str) -> None:
    from workflow.io.images import read_image

    page = Path(report) / "index.html"
    text = page.read_text(encoding="utf-8")
    refs = sorted(set(re.findall(r"https?://[^\s'\"<>]+", text)))
    exe = shutil.which("chromium") or sys.exit("chromium is not installed")
    with tempfile.TemporaryDirectory() as tmp:
        # a copy of the page that opens scrolled to the view
        view = Path(report) / "_view_only.html"
        view.write_text(text.replace("</body>", "<script>document.querySelector('.viewer')"
                                     ".scrollIntoView()</script></body>"), encoding="utf-8")
        try:
            subprocess.run([exe, "--headless", "--no-sandbox", "--use-gl=angle",
                            "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                            "--proxy-server=127.0.0.1:9", f"--user-data-dir={tmp}",
                            "--window-size=1200,800", "--virtual-time-budget=15000",
                            f"--screenshot={png}", view.as_uri()],
                           check=True, capture_output=True, timeout=300)
        finally:
            view.unlink()
    img = read_image(png).astype(int)
    part = img[40:600]
    coloured = ((part.max(axis=-1) - part.min(axis=-1)) > 40).mean()
    print(f"{png}: {img.shape[1]}x{img.shape[0]}, coloured share of the view {coloured:.3f}; "
          f"http(s) references in the page: {refs or 'none'}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
