"""The package's shape: import contracts, module size, no import cycles.

The contracts are those of ``[tool.importlinter]`` in pyproject.toml (layers cli > pipeline >
stages > render | synth > io > core; core imports nothing else of workflow; stage modules do not
import each other), checked by the same ``lint-imports`` that ``make test`` runs first.
The package is read from this checkout (``workflow`` beside ``tests``), not from wherever
another copy may be installed.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "workflow"
# the project standard: a module in workflow/ stays under 700 lines (split it by topic instead)
MAX_MODULE_LINES = 700


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _import_graph():
    """grimp's graph of ``workflow`` as it is in this checkout (lazy imports included)."""
    try:
        import grimp
    except ImportError:
        pytest.fail("grimp (it comes with import-linter) is missing: pip install -e '.[test]'")
    sys.path.insert(0, str(REPO))
    try:
        return grimp.build_graph("workflow", cache_dir=None)
    finally:
        sys.path.remove(str(REPO))


def test_import_contracts_hold():
    lint = Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        pytest.fail(f"{lint} not found: install the test extra (pip install -e '.[test]')")
    r = subprocess.run([str(lint), "--no-cache"], cwd=REPO, env=_env(), capture_output=True,
                       text=True)
    report = r.stdout[r.stdout.find("Contracts"):] if "Contracts" in r.stdout else r.stdout
    assert r.returncode == 0, report + r.stderr


def test_independence_contract_lists_every_registered_stage():
    """The stage list of the contract is written out in pyproject.toml; it must follow REGISTRY."""
    import tomllib

    from workflow.stages import REGISTRY

    contracts = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"][
        "contracts"]
    listed = next(c for c in contracts if c["id"] == "stages-independent")["modules"]
    assert sorted(listed) == sorted(f"workflow.stages.{name}" for name in REGISTRY)


def test_no_module_over_700_lines():
    long = {str(p.relative_to(REPO)): n for p in sorted(PACKAGE.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}, f"modules over {MAX_MODULE_LINES} lines (split them): {long}"


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_known_cycle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    assert _cycles(edges) == [["a", "b", "c"]]


def test_no_import_cycle_between_modules():
    g = _import_graph()
    edges = {m: set(g.find_modules_directly_imported_by(m)) for m in g.modules}
    assert _cycles(edges) == []


def test_no_import_cycle_between_subpackages():
    """``workflow.io`` -> ``workflow.synth`` -> ``workflow.io`` is a cycle even when no single
    module closes it."""
    g = _import_graph()

    def top(m: str) -> str:
        return ".".join(m.split(".")[:2])

    edges: dict[str, set[str]] = {}
    for m in g.modules:
        for w in g.find_modules_directly_imported_by(m):
            if top(w) != top(m) and top(w) != "workflow":   # the root holds only __version__
                edges.setdefault(top(m), set()).add(top(w))
    found = _cycles(edges)
    # the message: each cycle, then for every step between two of its subpackages that only a
    # few modules make (the likely upward imports), those modules
    few = {}
    for c in found:
        for a in c:
            for b in sorted(edges.get(a, set()) & set(c)):
                why = [f"{m} -> {w}" for m in sorted(g.modules) if top(m) == a
                       for w in sorted(g.find_modules_directly_imported_by(m)) if top(w) == b]
                if len(why) <= 3:
                    few[f"{a} -> {b}"] = why
    assert found == [], f"cycles {found}; rare steps {few}"
