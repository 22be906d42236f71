"""Generate docs/project-yaml.md from the parameter definitions, so the reference cannot drift.

Run ``python -m workflow.cli.docgen`` after changing a stage's parameters; a test compares the
committed file with this output.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from ..core.options import describe_params

HEADER = """\
# `project.yaml` reference

Generated from the parameter definitions by `python -m workflow.cli.docgen`; do not edit by hand
(`tests/test_docs.py` fails when this page and the code disagree).

## Top level

| key | type | meaning |
|---|---|---|
| `schema_version` | int | must be `1` |
| `name` | string | project name (shown in the report) |
| `description` | string | optional free text |
| `calibration` | path or mapping | a calibration session folder (with `session.yaml`), relative to the project file; or `{calib_txt: path}` for already-rectified pairs with a Middlebury `calib.txt` (skips calibration and rectification) |
| `captures` | list | each `{name, left, right}` (image paths relative to the project file) or `{name, synthetic: scene.yaml}` (rendered by the `synth` stage) |
| `stages` | mapping | per-stage parameters, below; omitted keys keep their defaults |
| `objects` | list | measured objects to check the model against, below |
| `fail_on_check` | bool | exit with code 1 when an object check is out of tolerance (default `false`) |
| `output` | mapping | `{work: work, report: report}`: output folders, which must lie inside the project folder |

Errors name the file and line: `project.yaml:12: stages.match.window_px: must be odd (got 8); use 9 or 7`.
"""


def _fmt(v) -> str:
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _table(cls) -> list[str]:
    rows = describe_params(cls)
    if not rows:
        return ["(no parameters)", ""]
    out = ["| parameter | type | default | range | meaning |", "|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| `{r['name']}` | {r['type']} | `{_fmt(r['default'])}` | {r['range']} | "
                   f"{r['help']} |")
    return out + [""]


def render() -> str:
    from ..stages import REGISTRY

    parts = [HEADER, "## Stages (`stages.<name>`)", ""]
    for name in REGISTRY:
        spec = importlib.import_module(f"workflow.stages.{name}").SPEC
        parts += [f"### `{name}`", "", spec.description or "", "",
                  f"Inputs: {', '.join(spec.inputs) or 'project files only'}.",
                  ""]
        parts += _table(spec.params)
    try:
        from ..stages import objects
    except ImportError:
        return "\n".join(parts)
    parts += ["## Objects (`objects[]`)", "",
              "Every object has `name`, `type` and (for most types) a `region`; see docs/measure.md.",
              ""]
    for tname, cls in objects.OBJECT_TYPES.items():
        parts += [f"### type `{tname}`", "", (cls.__doc__ or "").strip(), ""]
        parts += _table(cls)
    return "\n".join(parts)


def main() -> int:
    path = Path(__file__).resolve().parents[2] / "docs" / "project-yaml.md"
    path.write_text(render())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
