"""Shared fixtures and the rules for the markers. Layout and conventions: tests/README.md.

Helpers live in tests/synthetic.py (rigs, scenes and pairs with exact truth) and
tests/tolerances.py (bounds used by more than one test); tests/toy_stages.py holds the runner's
toy pipeline. None of them is collected (no ``test_`` prefix); import them as ``tests.<name>``.

Markers (declared in pyproject.toml):

``data``
    the test reads ``../shared/data`` (third-party real data). Every test that uses the
    ``shared_data`` fixture must carry it (checked below), so ``-m "not data"`` runs the suite
    without the data; without the folder these tests skip, saying where the data was looked for.
``slow``
    the test takes more than about 5 s on the 2-core machine (``pytest --durations=30``). When a
    module fixture's set-up is what takes the time, every test using it is marked, so that
    ``-m "not slow"`` (the quick run) never builds it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("WORKFLOW_SHARED_DATA", REPO.parent / "shared" / "data"))
_NO_DATA = (f"needs the real test data at {SHARED_DATA} (../shared/data beside the repo, or set "
            f"WORKFLOW_SHARED_DATA)")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (third-party real data); skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(_NO_DATA)
    return SHARED_DATA


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


def pytest_collection_modifyitems(config, items):
    """Skip the ``data`` tests up front when the data folder is absent."""
    if SHARED_DATA.is_dir():
        return
    for item in items:
        if item.get_closest_marker("data") is not None:
            item.add_marker(pytest.mark.skip(reason=_NO_DATA))


def pytest_runtest_setup(item):
    """A test that reads the shared data must say so with ``@pytest.mark.data``."""
    if "shared_data" in item.fixturenames and item.get_closest_marker("data") is None:
        pytest.fail(f"{item.nodeid} uses the shared_data fixture (../shared/data) but is not "
                    f"marked @pytest.mark.data; add the marker", pytrace=False)
