"""Content digests of files and of the code that computes a result.

* :func:`sha256_file` -- SHA-256 of a file's bytes.
* :func:`code_digests` -- the modules a piece of code runs, found by reading its source (no
  import), each with the SHA-256 of its file. Starting from the named modules it follows every
  ``import`` and ``from ... import`` statement into the ``workflow`` package (and into the
  packages of the named modules themselves), wherever the statement is: at module level, inside
  functions, under ``if TYPE_CHECKING``. Relative imports are resolved against the importing
  module's package; ``from pkg import name`` counts ``pkg.name`` when that is a module. A parent
  package's ``__init__`` counts too (Python runs it on import). A module that imports by a
  computed name (``importlib.import_module(f".{x}", __name__)``, as ``workflow.synth`` does for
  its lazy names) depends on every module of its package.
* :func:`code_digest` -- one digest over :func:`code_digests`.

Caches that must never serve results of older code key on these: the runner's stage keys (one
stage's code, so editing the report does not rerun calibration) and the calibration session
cache (:mod:`workflow.stages.calibrate`). This module is in ``io`` so that stages can use it.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from collections.abc import Iterable, Sequence
from pathlib import Path

_CHUNK = 1 << 20
#: the package whose modules are followed from any starting module
PACKAGE = "workflow"
_MEMO: dict[str, list[str]] = {}


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(_CHUNK)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def _top_location(top: str, search_path: tuple[str, ...] | None) -> tuple[Path, bool] | None:
    """(folder of the package or file of the module, is a package) of a top-level name."""
    if search_path is not None:
        for d in map(Path, search_path):
            if (d / top / "__init__.py").is_file():
                return d / top, True
            if (d / f"{top}.py").is_file():
                return d / f"{top}.py", False
        return None
    spec = importlib.util.find_spec(top)
    if spec is None:
        return None
    if spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations))), True
    return (Path(spec.origin), False) if spec.origin and spec.origin.endswith(".py") else None


def _locate(name: str, search_path: tuple[str, ...] | None) -> tuple[Path, bool] | None:
    """(source file, is a package) of a module name, ``None`` when there is no such module."""
    top, *rest = name.split(".")
    loc = _top_location(top, search_path)
    if loc is None:
        return None
    base, is_pkg = loc
    if not is_pkg:
        return (base, False) if not rest else None
    p = base.joinpath(*rest)
    if (p / "__init__.py").is_file():
        return p / "__init__.py", True
    if rest and p.with_suffix(".py").is_file():
        return p.with_suffix(".py"), False
    return None


def _package_modules(package: str, folder: Path) -> list[str]:
    """Every module below a package folder (for imports by a computed name)."""
    out = []
    for f in sorted(folder.rglob("*.py")):
        parts = f.relative_to(folder).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join((package, *parts)))
    return out


def _statements(body: list[ast.stmt]):
    """Every statement, nested ones included (imports are statements: no expression walk)."""
    for node in body:
        yield node
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            inner = getattr(node, field, None)
            if inner:
                yield from _statements(inner)


def _imports(name: str, is_pkg: bool, source: bytes) -> list[str]:
    """Candidate module names imported by a module's source (``pkg.*``: its whole package)."""
    package = name if is_pkg else name.rpartition(".")[0]
    tree = ast.parse(source, filename=name)
    out: list[str] = []
    for node in _statements(tree.body):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                if node.level > len(parts):
                    continue  # beyond the top package: not importable
                base = ".".join(parts[:len(parts) - (node.level - 1)])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            out.append(base)
            out += [f"{base}.{a.name}" for a in node.names if a.name != "*"]
    if b"import_module" in source or b"__import__" in source:
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or not node.args:
                continue
            f = node.func
            fname = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
            if fname in ("import_module", "__import__"):
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str) \
                        and not arg.value.startswith("."):
                    out.append(arg.value)
                else:
                    out.append(f"{package}.*")
    return out


def code_digests(modules: Iterable[str], *, search_path: Sequence[str | Path] | None = None,
                 memo: dict[str, list[str]] | None = None) -> dict[str, str]:
    """``{module: sha256 of its source file}`` for ``modules`` and everything they import.

    Parameters
    ----------
    modules : starting module names (``"workflow.stages.calibrate"``; a module outside the
        package, such as a test's stage module, works too: its own package is followed).
    search_path : folders to find top-level packages in, instead of the import system's (a test
        digests a copied package tree this way).
    memo : ``{"<content digest>:<module>": [imports]}``, read and extended: parsing is the slow
        part (about 10 ms a module), so the runner keeps this in its digest store and a no-op
        run parses nothing. Without it, a dictionary for this process is used.
    """
    memo = _MEMO if memo is None else memo
    sp = tuple(str(p) for p in search_path) if search_path is not None else None
    todo = list(modules)
    followed = {PACKAGE} | {m.split(".")[0] for m in todo}
    found: dict[str, str] = {}
    while todo:
        name = todo.pop()
        if name in found or name.split(".")[0] not in followed:
            continue
        if name.endswith(".*"):
            pkg = name[:-2]
            loc = _locate(pkg, sp)
            if loc is not None and loc[1]:
                todo += _package_modules(pkg, loc[0].parent)
            continue
        loc = _locate(name, sp)
        if loc is None:
            continue  # ``from pkg import function``: pkg itself is listed separately
        path, is_pkg = loc
        source = path.read_bytes()
        digest = hashlib.sha256(source).hexdigest()
        found[name] = digest
        parts = name.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts))]  # parent packages run too
        key = f"{digest}:{name}"
        if key not in memo:
            memo[key] = _imports(name, is_pkg, source)
        todo += memo[key]
    return dict(sorted(found.items()))


def combine(digests: dict[str, str]) -> str:
    """One digest (16 hex digits) over ``{module: digest}``."""
    h = hashlib.sha256()
    for name, d in sorted(digests.items()):
        h.update(f"{name}\0{d}\n".encode())
    return h.hexdigest()[:16]


def code_digest(modules: Iterable[str], *,
                search_path: Sequence[str | Path] | None = None) -> str:
    """Digest of the source of ``modules`` and of everything they import (see the module doc)."""
    return combine(code_digests(modules, search_path=search_path))
