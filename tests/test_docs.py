"""The project.yaml reference in docs/ is generated from the code and must match it."""

from pathlib import Path

from workflow.cli.docgen import render

DOC = Path(__file__).resolve().parents[1] / "docs" / "project-yaml.md"


def test_reference_matches_parameter_definitions():
    assert DOC.read_text() == render(), \
        "docs/project-yaml.md is stale: run `.venv/bin/python -m workflow.cli.docgen` and commit it"
