"""YAML files with line numbers: ``load_yaml`` returns the data and where each key is.

Every configuration file of the package (project.yaml, session.yaml, scene and rig files) is read
through here, so error messages can name the line, and every file gets the same limits:

* only a regular file (not a FIFO, a device or a folder) of at most :data:`MAX_BYTES` is read;
* a key given twice in one mapping is an error (YAML itself keeps the last silently);
* nesting is at most :data:`MAX_DEPTH` levels, and aliases may add at most
  :data:`MAX_ALIAS_NODES` nodes when expanded (a "billion laughs" document is refused in
  milliseconds, before anything is built from it).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml

from ..core.errors import ConfigError

#: largest configuration file read, bytes (16 MiB: the biggest real one is a few kB)
MAX_BYTES = 16 << 20
#: deepest nesting of mappings and lists
MAX_DEPTH = 100
#: most nodes that aliases (``*name``) may add to a document when expanded
MAX_ALIAS_NODES = 100_000


def _read_text(path: Path) -> str:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ConfigError("file not found", path=str(path),
                          fix="check the path (run 'workflow init DIR' to create a project)") from None
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc.strerror})", path=str(path),
                          fix="check the path and its permissions") from None
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else
                "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                "not a regular file")
        raise ConfigError(f"not a YAML text file ({kind})", path=str(path),
                          fix="give a regular UTF-8 YAML file")
    if st.st_size > MAX_BYTES:
        raise ConfigError(f"file too large ({st.st_size} bytes, at most {MAX_BYTES})",
                          path=str(path), fix="give a configuration file, not a data file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc.strerror})", path=str(path),
                          fix="check the path and its permissions") from None
    if len(raw) > MAX_BYTES:  # grew after the stat
        raise ConfigError(f"file too large (more than {MAX_BYTES} bytes)", path=str(path),
                          fix="give a configuration file, not a data file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError("not a readable YAML text file (not UTF-8)", path=str(path),
                          fix="give a UTF-8 YAML file") from None


def _scan(root, source: str) -> dict[str, int]:
    """Line of every key (visiting each node once: aliases are not expanded); refuses duplicate
    keys, deep nesting, recursive aliases and documents whose aliases expand too far."""
    lines: dict[str, int] = {}
    seen: set[int] = set()
    stack = [(root, "", 1)]
    while stack:
        n, key, depth = stack.pop()
        if id(n) in seen:
            continue
        seen.add(id(n))
        if depth > MAX_DEPTH:
            raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", path=source,
                              line=n.start_mark.line + 1, fix="flatten the document")
        kids = []
        if isinstance(n, yaml.MappingNode):
            first: dict[Any, int] = {}
            for k, v in n.value:
                if isinstance(k, yaml.ScalarNode) and k.tag != "tag:yaml.org,2002:merge":
                    here = k.start_mark.line + 1
                    dotted = f"{key}.{k.value}" if key else str(k.value)
                    if k.value in first:
                        raise ConfigError(f"duplicate key {k.value!r} (first given on line "
                                          f"{first[k.value]})", path=source, line=here,
                                          key=dotted, fix="remove one of them (YAML would keep "
                                          "only the last, silently)")
                    first[k.value] = here
                    lines.setdefault(dotted, here)
                else:
                    dotted = f"{key}.{getattr(k, 'value', '?')}" if key else "?"
                kids.append((v, dotted, depth + 1))
        elif isinstance(n, yaml.SequenceNode):
            for i, v in enumerate(n.value):
                dotted = f"{key}[{i}]"
                lines.setdefault(dotted, v.start_mark.line + 1)
                kids.append((v, dotted, depth + 1))
        stack.extend(reversed(kids))  # popped in document order: a key is named where first seen
    _check_expansion(root, len(seen), source)
    return lines


def _check_expansion(root, distinct: int, source: str) -> None:
    """Refuse a document whose aliases would expand to more than :data:`MAX_ALIAS_NODES` extra
    nodes (sizes memoised per node: linear in the distinct nodes), or that refers to itself."""
    size: dict[int, int] = {}
    active: set[int] = set()
    stack = [(root, False)]
    while stack:
        n, done = stack.pop()
        kids = ([x for kv in n.value for x in kv] if isinstance(n, yaml.MappingNode) else
                list(n.value) if isinstance(n, yaml.SequenceNode) else [])
        if done:
            active.discard(id(n))
            size[id(n)] = 1 + sum(size[id(c)] for c in kids)
            if size[id(n)] - distinct > MAX_ALIAS_NODES:
                raise ConfigError(f"aliases expand to more than {MAX_ALIAS_NODES} extra nodes "
                                  "(a 'billion laughs' document?)", path=source,
                                  line=n.start_mark.line + 1, fix="write the values out instead "
                                  "of nesting aliases (*name)")
            continue
        if id(n) in size:
            continue
        if id(n) in active:
            raise ConfigError("an alias refers to a node that contains it", path=source,
                              line=n.start_mark.line + 1, fix="remove the recursive alias")
        active.add(id(n))
        stack.append((n, True))
        stack.extend((c, False) for c in kids if id(c) not in size)


class _TooDeep(Exception):
    def __init__(self, mark):
        self.mark = mark


class _Loader(yaml.SafeLoader):
    """The safe loader, stopping as soon as nesting passes :data:`MAX_DEPTH` (the scanner's cost
    grows with the square of the depth: 20,000 levels would take minutes)."""

    _depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _TooDeep(self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _check_flow_depth(text: str, source: str) -> None:
    """Refuse more than :data:`MAX_DEPTH` nested ``[`` / ``{`` before the scanner sees them (it
    looks ahead over a whole flow collection, at a cost growing with the square of its depth).
    Brackets inside quoted strings count too: harmless, no real file nests a hundred."""
    import numpy as np

    raw = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    step = (np.isin(raw, (ord("["), ord("{"))).astype(np.int32)
            - np.isin(raw, (ord("]"), ord("}"))))
    depth = np.cumsum(step)
    if depth.size and depth.max() > MAX_DEPTH:
        line = text.count("\n", 0, int(np.argmax(depth > MAX_DEPTH))) + 1
        raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", path=source, line=line,
                          fix="flatten the document")


def parse_yaml(text: str, source: str = "<string>") -> tuple[Any, dict[str, int]]:
    """Parse YAML text with the safe loader and the limits of this module; ``(data, lines)``."""
    _check_flow_depth(text, source)
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        lines = _scan(node, source) if node is not None else {}
        data = loader.construct_document(node) if node is not None else None
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark or exc.context_mark
        raise ConfigError(f"tag not allowed ({exc.problem})", path=source,
                          line=mark.line + 1 if mark else None,
                          fix="remove the '!!' tag: only plain YAML values are accepted") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"invalid YAML: {problem}", path=source,
                          line=mark.line + 1 if mark else None,
                          fix="fix the YAML syntax (indentation, colons, quotes)") from None
    except _TooDeep as exc:
        raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", path=source,
                          line=exc.mark.line + 1, fix="flatten the document") from None
    except RecursionError:
        raise ConfigError(f"nested deeper than {MAX_DEPTH} levels", path=source,
                          fix="flatten the document") from None
    finally:
        loader.dispose()
    return data, lines


def load_yaml(path: str | Path) -> tuple[Any, dict[str, int]]:
    """Safely load a YAML file; return ``(data, lines)`` with ``lines[dotted.key] = line``.

    List items are addressed as ``captures[0].left``. Lines are 1-based.
    """
    path = Path(path)
    return parse_yaml(_read_text(path), str(path))
