"""sha256 of a project's result files, for checking that a refactor changed no output.

    python bench/output_digests.py projects/demo            # after `workflow run`

Prints one line per file: the disparity maps after plane fill, the meshes, the registration and
the measurements (``measurements.json`` with every key that holds a time removed, because times
differ from run to run). Two trees that print the same lines produced byte-identical results.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

#: result files compared, relative to the project's work folder
PATTERNS = ("planefill/*/disparity.pfm", "mesh/*/mesh.ply", "register/registration.json",
            "fuse/*.ply", "measure/measurements.json")


def _drop_times(value):
    if isinstance(value, dict):
        return {k: _drop_times(v) for k, v in value.items()
                if "seconds" not in k and not k.startswith("time")}
    if isinstance(value, list):
        return [_drop_times(v) for v in value]
    return value


def digest(path: Path) -> str:
    data = path.read_bytes()
    if path.name.endswith(".json"):
        data = json.dumps(_drop_times(json.loads(data)), sort_keys=True).encode()
    return hashlib.sha256(data).hexdigest()


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    work = Path(argv[0]) / "work"
    for pattern in PATTERNS:
        for p in sorted(work.glob(pattern)):
            print(f"{digest(p)}  {p.relative_to(work)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
