"""Content digests and stage keys.

* File digests are SHA-256 of the bytes, memoised by ``(size, mtime_ns, inode)`` in a JSON file
  (``work/.digests.json``), so a no-op rerun over large image folders stats files instead of
  reading them.
* A folder digest hashes the sorted relative paths with their file digests (hidden temporary
  files, names starting with ``.``, are ignored).
* A stage key is the SHA-256 of the canonical JSON of its *ingredients*: name, the digest of every
  module of its code (the stage module and what it imports, :mod:`workflow.io.digest`),
  effective parameters, the digests of its upstream outputs, of the project files it reads and of
  the runner records it reads (the report), and the versions of the libraries it uses. The
  ingredients are stored in the lock file so that the reason for a rerun can be stated
  (``params changed: window_px 7 -> 9``, ``code changed: workflow.core.matching``).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from functools import lru_cache
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write_json, canonical_json
from ..io.digest import code_digests, sha256_file

#: key of the parsed imports of source files in the store (file keys are absolute paths)
_IMPORTS = "#imports"

#: one thread at a time parses source files: CPython 3.11's ``ast`` is not safe to use from
#: several threads at once ("AST constructor recursion depth mismatch"; workflow batch runs one
#: project per thread)
_PARSE = threading.Lock()


class DigestCache:
    """File digests memoised by stat signature, persisted to a JSON file.

    The store also keeps the imports found in each version of the package's source files
    (:func:`code`), so a no-op run does not parse the package again.
    """

    def __init__(self, store: Path | None = None):
        self.store = store
        self.memo: dict[str, list] = {}
        self.dirty = False
        memo: object = {}
        if store is not None and store.is_file():
            try:
                memo = json.loads(store.read_text())
            except (ValueError, OSError):
                memo = {}
        # keep only well-formed entries (file: [size, mtime_ns, inode, digest]; the import
        # table: a mapping): a damaged file costs a rehash, never a crash
        self.memo = {k: v for k, v in memo.items()
                     if (k == _IMPORTS and isinstance(v, dict))
                     or (isinstance(v, list) and len(v) == 4 and isinstance(v[3], str))
                     } if isinstance(memo, dict) else {}
        imports = self.memo.get(_IMPORTS)
        self.memo[_IMPORTS] = {k: v for k, v in imports.items() if isinstance(v, list) and all(
            isinstance(m, str) for m in v)} if isinstance(imports, dict) else {}
        self._used_imports: set[str] = set()

    def code(self, modules: tuple[str, ...]) -> dict[str, str]:
        """``{module: digest}`` of ``modules`` and everything they import (first 16 digits)."""
        imports = self.memo[_IMPORTS]
        n = len(imports)
        with _PARSE:
            found = code_digests(modules, memo=imports)
        self.dirty |= len(imports) != n
        self._used_imports.update(f"{d}:{m}" for m, d in found.items())
        return {m: d[:16] for m, d in found.items()}

    def file(self, path: Path) -> str:
        path = Path(path)
        st = path.stat()
        sig = [st.st_size, st.st_mtime_ns, st.st_ino]
        key = str(path.resolve())
        hit = self.memo.get(key)
        if hit is not None and hit[:3] == sig:
            return hit[3]
        digest = sha256_file(path)
        self.memo[key] = sig + [digest]
        self.dirty = True
        return digest

    def folder(self, path: Path) -> str | None:
        """Digest of a folder's files, ``None`` when the folder does not exist."""
        path = Path(path)
        if not path.is_dir():
            return None
        h = hashlib.sha256()
        for root, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for name in sorted(files):
                if name.startswith("."):
                    continue
                p = Path(root) / name
                h.update(p.relative_to(path).as_posix().encode() + b"\0")
                h.update(self.file(p).encode() + b"\n")
        return h.hexdigest()

    def path(self, path: Path) -> str | None:
        path = Path(path)
        if path.is_dir():
            return self.folder(path)
        if path.is_file():
            return self.file(path)
        return None

    def save(self) -> None:
        """Persist the memo; a read-only or full disk only loses the speed-up (no error)."""
        imports = self.memo[_IMPORTS]
        if self._used_imports and not self._used_imports.issuperset(imports):
            # entries of edited-away file versions (modules no stage used this time are
            # dropped too, and parsed again when needed)
            self.memo[_IMPORTS] = {k: v for k, v in imports.items() if k in self._used_imports}
            self.dirty = True
        if self.store is not None and self.dirty:
            try:
                atomic_write_json(self.store, self.memo)
            except OSError:
                return
            self.dirty = False


@lru_cache(maxsize=None)
def library_version(dist: str) -> str:
    """Installed version of a pip distribution (``"absent"`` if not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "absent"


def stage_key(ingredients: dict[str, Any]) -> str:
    return hashlib.sha256(canonical_json(ingredients).encode()).hexdigest()


def _short(v: Any) -> str:
    s = json.dumps(v, default=str) if not isinstance(v, str) else v
    return s if len(s) <= 40 else s[:37] + "..."


def _changed_keys(old: dict, new: dict) -> list[str]:
    """Sorted keys whose values differ between two ingredient mappings."""
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def _listed(changed: list[str], most: int | None = None) -> str:
    """``a, b, c (+N more)`` (all of them when ``most`` is None)."""
    if most is None or len(changed) <= most:
        return ", ".join(changed)
    return ", ".join(changed[:most]) + f" (+{len(changed) - most} more)"


def explain_change(old: dict[str, Any] | None, new: dict[str, Any]) -> str | None:
    """Why a stage must rerun, comparing stored and current ingredients (``None``: unchanged)."""
    if old is None:
        return "never run"
    oc, nc = old.get("code"), new.get("code")
    if oc != nc:
        if not isinstance(oc, dict) or not isinstance(nc, dict):
            return "code changed"  # a lock file of a version that kept one digest per package
        return "code changed: " + _listed(_changed_keys(oc, nc), 3)
    op, np_ = old.get("params", {}), new.get("params", {})
    if op != np_:
        diffs = [f"{k} {_short(op.get(k, '(unset)'))} -> {_short(np_.get(k, '(unset)'))}"
                 for k in _changed_keys(op, np_)]
        return "params changed: " + ", ".join(diffs)
    for key, what, most in (("inputs", "input changed", None), ("files", "files changed", 3),
                            ("records", "runner records changed", None)):
        o, n = old.get(key, {}), new.get(key, {})
        if o != n:
            return f"{what}: " + _listed(_changed_keys(o, n), most)
    ol, nl = old.get("libraries", {}), new.get("libraries", {})
    if ol != nl:
        changed = [f"{k} {ol.get(k)} -> {nl.get(k)}" for k in _changed_keys(ol, nl)]
        return "library changed: " + ", ".join(changed)
    return None
