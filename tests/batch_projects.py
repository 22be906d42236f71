"""Copies of the demo project in a scratch folder, for the batch tests and bench/bench_batch.py.

Not collected (no ``test_`` prefix). The demo names its calibration session and its scene's rig
by paths relative to the repository (``../../calib/demo-rig``); a copy elsewhere gets the same
files with those paths made absolute, so every copy shares the repository's calibration
session (one calibration, under its lock) and renders its own capture.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "projects" / "demo"


def _absolute(text: str, key: str, base: Path) -> str:
    """``key: relative/path`` -> ``key: /absolute/path`` (resolved from ``base``)."""
    def repl(m):
        return f"{m.group(1)}{(base / m.group(2)).resolve()}"
    return re.sub(rf"^(\s*{key}:\s*)(\S+)\s*$", repl, text, flags=re.M)


def project_copy(src: Path, dest: Path, name: str | None = None,
                 session: Path | None = None) -> Path:
    """Copy the YAML files of the project folder ``src`` into ``dest``, with ``calibration:``
    and ``rig:`` paths made absolute; return the copy's project.yaml. ``session``: another
    calibration session folder than the project's."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in sorted(src.glob("*.yaml")):
        text = _absolute(_absolute(f.read_text(), "calibration", src), "rig", src)
        if f.name == "project.yaml":
            if session is not None:
                text = re.sub(r"^calibration:.*$", f"calibration: {session}", text, flags=re.M)
            if name:
                text = re.sub(r"^name:.*$", f"name: {name}", text, flags=re.M)
        (dest / f.name).write_text(text)
    return dest / "project.yaml"


def demo_copy(dest: Path, name: str | None = None, session: Path | None = None) -> Path:
    """A copy of the demo project in ``dest`` (see :func:`project_copy`)."""
    return project_copy(DEMO, dest, name, session)


def demo_copies(root: Path, n: int) -> list[Path]:
    """``n`` demo copies ``root/demo-1 ... root/demo-n``; their project.yaml files."""
    return [demo_copy(root / f"demo-{k}", f"demo-{k}") for k in range(1, n + 1)]
