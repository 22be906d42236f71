"""YAML files with line numbers: ``load_yaml`` returns the data and where each key is.

Every configuration file of the package (project.yaml, session.yaml, scene and rig files) is read
through here, so error messages can name the line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ..core.errors import ConfigError


def load_yaml(path: str | Path) -> tuple[Any, dict[str, int]]:
    """Safely load a YAML file; return ``(data, lines)`` with ``lines[dotted.key] = line``.

    List items are addressed as ``captures[0].left``. Lines are 1-based.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("file not found", path=str(path),
                          fix="check the path (run 'workflow init DIR' to create a project)") from None
    except (UnicodeDecodeError, IsADirectoryError) as exc:
        raise ConfigError(f"not a readable YAML text file ({exc.__class__.__name__})",
                          path=str(path), fix="give a UTF-8 YAML file") from None
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark or exc.context_mark
        raise ConfigError(f"tag not allowed ({exc.problem})", path=str(path),
                          line=mark.line + 1 if mark else None,
                          fix="remove the '!!' tag: only plain YAML values are accepted") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"invalid YAML: {problem}", path=str(path),
                          line=mark.line + 1 if mark else None,
                          fix="fix the YAML syntax (indentation, colons, quotes)") from None
    lines: dict[str, int] = {}

    def walk(n, key: str) -> None:
        if isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                dotted = f"{key}.{k.value}" if key else str(k.value)
                lines[dotted] = k.start_mark.line + 1
                walk(v, dotted)
        elif isinstance(n, yaml.SequenceNode):
            for i, v in enumerate(n.value):
                dotted = f"{key}[{i}]"
                lines[dotted] = v.start_mark.line + 1
                walk(v, dotted)

    if node is not None:
        walk(node, "")
    return data, lines
