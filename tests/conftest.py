"""Shared fixtures. Helpers live in tests/synthetic.py and tests/tolerances.py (not collected)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("WORKFLOW_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (third-party real data); skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"needs the real test data at {SHARED_DATA} (../shared/data beside the repo)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO
