"""Read and validate ``project.yaml`` completely before anything runs.

Every problem is one line ``path/to/project.yaml:LINE: key.path: problem (got VALUE); fix`` raised
as :class:`~workflow.core.errors.ConfigError` (exit code 2). YAML is loaded with the safe loader only:
tags such as ``!!python/object`` are refused.

This module imports neither cv2 nor open3d nor pyvista: ``workflow check`` must stay fast.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError, did_you_mean
from ..core.options import params_from_mapping
from ..io.yaml_io import load_yaml, parse_yaml
from ..stages.project import CaptureConfig, ProjectConfig, RectifiedInput

SCHEMA_VERSION = 1
TOP_KEYS = ("schema_version", "name", "description", "calibration", "captures", "stages",
            "objects", "fail_on_check", "output")
OUTPUT_KEYS = ("work", "report")


def _unknown_key(path, lines, key, name, known):
    dotted = f"{key}.{name}" if key else str(name)
    raise ConfigError(f"unknown key (got {name!r})", path=str(path), line=lines.get(dotted),
                      key=dotted, fix=did_you_mean(name, known))


def _stage_param_classes(specs=None) -> dict[str, type]:
    """Params class of every registered stage (imports stage modules: light by rule)."""
    if specs is not None:
        return {s.name: s.params for s in specs}
    from ..stages import REGISTRY

    return {name: importlib.import_module(f"workflow.stages.{name}").SPEC.params
            for name in REGISTRY}


def _rel_path(root: Path, value: Any, *, path: Path, lines, key: str, must_exist: bool = True,
              kind: str = "file") -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"must be a path string (got {value!r})", path=str(path),
                          line=lines.get(key), key=key, fix="write a path relative to project.yaml")
    p = (root / value).resolve()
    if must_exist:
        ok = p.is_dir() if kind == "folder" else p.is_file()
        if not ok:
            raise ConfigError(f"{kind} not found (got {value!r})", path=str(path),
                              line=lines.get(key), key=key,
                              fix=f"paths are relative to {path.name}; check {p}")
    return p


def load_project(path: str | Path, overrides: list[str] | None = None,
                 specs: list | None = None) -> ProjectConfig:
    """Load and fully validate a project file.

    Parameters
    ----------
    path : the ``project.yaml``.
    overrides : ``["stage.param=value", ...]`` from ``--set``; values are parsed as YAML scalars.
    specs : stage specs to validate ``stages:`` against (default: the registry).
    """
    path = Path(path).resolve()
    data, lines = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError("must be a mapping with schema_version, name, captures, ...",
                          path=str(path), line=1, fix="start from 'workflow init DIR'")
    for k in data:
        if k not in TOP_KEYS:
            _unknown_key(path, lines, "", k, TOP_KEYS)
    root = path.parent

    sv = data.get("schema_version")
    if type(sv) is not int or sv != SCHEMA_VERSION:  # true == 1 in Python: a bool is no version
        raise ConfigError(f"unsupported schema version (got {sv!r})", path=str(path),
                          line=lines.get("schema_version", 1), key="schema_version",
                          fix=f"set 'schema_version: {SCHEMA_VERSION}'")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"must be a non-empty string (got {name!r})", path=str(path),
                          line=lines.get("name", 1), key="name", fix="give the project a name")

    calibration = rectified = None
    cal = data.get("calibration")
    if isinstance(cal, dict):
        for k in cal:
            if k != "calib_txt":
                _unknown_key(path, lines, "calibration", k, ("calib_txt",))
        rectified = RectifiedInput(
            _rel_path(root, cal.get("calib_txt"), path=path, lines=lines,
                      key="calibration.calib_txt"), lines.get("calibration"))
    elif cal is not None:
        calibration = _rel_path(root, cal, path=path, lines=lines, key="calibration",
                                kind="folder")
        if not (calibration / "session.yaml").exists():
            raise ConfigError(f"calibration session has no session.yaml (got {cal!r})",
                              path=str(path), line=lines.get("calibration"), key="calibration",
                              fix=f"create {calibration / 'session.yaml'} (see docs/calibration.md)")
        from ..io.session import load_session

        session = load_session(calibration)  # session.yaml mistakes are reported before a run
        if session.synthetic is not None:
            from ..synth.rig import load_rig

            load_rig(session.synthetic)  # and so are the rig file's

    caps_raw = data.get("captures")
    if not isinstance(caps_raw, list) or not caps_raw:
        raise ConfigError(f"must be a non-empty list of captures (got {caps_raw!r})",
                          path=str(path), line=lines.get("captures", 1), key="captures",
                          fix="add '- {name: c1, left: left.png, right: right.png}'")
    captures = []
    seen = set()
    for i, c in enumerate(caps_raw):
        key = f"captures[{i}]"
        if not isinstance(c, dict):
            raise ConfigError(f"must be a mapping (got {c!r})", path=str(path),
                              line=lines.get(key), key=key, fix="give name and left/right or synthetic")
        for k in c:
            if k not in ("name", "left", "right", "synthetic"):
                _unknown_key(path, lines, key, k, ("name", "left", "right", "synthetic"))
        cname = c.get("name")
        if not isinstance(cname, str) or not cname.replace("-", "").replace("_", "").isalnum():
            raise ConfigError(f"capture name must be letters, digits, '-' or '_' (got {cname!r})",
                              path=str(path), line=lines.get(f"{key}.name", lines.get(key)),
                              key=f"{key}.name", fix="use a short name such as 'front'")
        if cname in seen:
            raise ConfigError(f"duplicate capture name (got {cname!r})", path=str(path),
                              line=lines.get(f"{key}.name"), key=f"{key}.name",
                              fix="give every capture its own name")
        seen.add(cname)
        if "synthetic" in c:
            if "left" in c or "right" in c:
                raise ConfigError("a capture is either synthetic or has left/right files",
                                  path=str(path), line=lines.get(key), key=key,
                                  fix="remove 'synthetic' or 'left'/'right'")
            captures.append(CaptureConfig(cname, synthetic=_rel_path(
                root, c["synthetic"], path=path, lines=lines, key=f"{key}.synthetic"),
                line=lines.get(key)))
        else:
            for side in ("left", "right"):
                if side not in c:
                    raise ConfigError(f"missing '{side}' image", path=str(path),
                                      line=lines.get(key), key=key,
                                      fix=f"add '{side}: path/to/{side}.png' or 'synthetic: scene.yaml'")
            captures.append(CaptureConfig(
                cname,
                left=_rel_path(root, c["left"], path=path, lines=lines, key=f"{key}.left"),
                right=_rel_path(root, c["right"], path=path, lines=lines, key=f"{key}.right"),
                line=lines.get(key)))

    scene_files = []
    for c in captures:  # scene files (and their bases and rig) are validated now, not at synth
        if c.synthetic is not None:
            from ..synth.scene import load_scene

            scene_files += [(f"captures[{captures.index(c)}].synthetic", f)
                            for f in load_scene(c.synthetic).files]

    stage_classes = _stage_param_classes(specs)
    stages_raw = data.get("stages") or {}
    if not isinstance(stages_raw, dict):
        raise ConfigError(f"must be a mapping of stage names (got {stages_raw!r})", path=str(path),
                          line=lines.get("stages"), key="stages", fix="write 'match: {window_px: 9}'")
    stages_raw = {k: dict(v) if isinstance(v, dict) else v for k, v in stages_raw.items()}
    for ov in overrides or []:
        lhs, sep, rhs = ov.partition("=")
        sname, dot, pname = lhs.partition(".")
        if not sep or not dot or not pname:
            raise ConfigError(f"--set needs stage.param=value (got {ov!r})",
                              fix="e.g. --set match.window_px=9")
        if sname not in stage_classes:
            _unknown_key("--set", {}, "", sname, tuple(stage_classes))
        try:
            value = parse_yaml(rhs, "--set")[0]
        except ConfigError:  # not YAML (or a bomb): the plain text, which validation judges
            value = rhs
        if isinstance(value, (dict, list)) and not rhs.lstrip().startswith(("{", "[")):
            value = rhs  # e.g. "?" or "a: b" meant as plain text
        entry = stages_raw.setdefault(sname, {})
        if not isinstance(entry, dict):
            entry = stages_raw[sname] = {}
        entry[pname] = value
    stage_params = {}
    for sname, raw in stages_raw.items():
        if sname not in stage_classes:
            _unknown_key(path, lines, "stages", sname, tuple(stage_classes))
    for sname, cls in stage_classes.items():
        stage_params[sname] = params_from_mapping(cls, stages_raw.get(sname), path=str(path),
                                                  key=f"stages.{sname}", lines=lines,
                                                  base_line=lines.get("stages"))

    objects: tuple = ()
    objs_raw = data.get("objects")
    if objs_raw is not None:
        if not isinstance(objs_raw, list):
            raise ConfigError(f"must be a list of objects (got {objs_raw!r})", path=str(path),
                              line=lines.get("objects"), key="objects",
                              fix="write '- {name: box, type: box, ...}'")
        try:
            from ..stages.objects import parse_objects
        except ImportError:
            if objs_raw:
                raise ConfigError("object checks are not available in this version",
                                  path=str(path), line=lines.get("objects"), key="objects",
                                  fix="remove the 'objects' list") from None
        else:
            objects = tuple(parse_objects(objs_raw, path=str(path), lines=lines))
            _check_object_sources(objects, captures, root, path=path, lines=lines)

    foc = data.get("fail_on_check", False)
    if not isinstance(foc, bool):
        raise ConfigError(f"must be true or false (got {foc!r})", path=str(path),
                          line=lines.get("fail_on_check"), key="fail_on_check",
                          fix="write true or false")
    outputs = _output_dirs(root, data.get("output"), path=path, lines=lines)
    _check_outputs_hold_no_input(outputs, _project_inputs(path, calibration, rectified, captures,
                                                          objects) + scene_files,
                                 path=path, lines=lines)
    return ProjectConfig(path=path, name=name, schema_version=sv, calibration=calibration,
                         rectified=rectified, captures=tuple(captures), stage_params=stage_params,
                         objects=objects, fail_on_check=foc, lines=lines, **outputs)


def inside(child: Path, parent: Path) -> bool:
    """True when ``child`` (resolved, symlinks followed) lies inside ``parent``."""
    try:
        child.resolve().relative_to(parent.resolve())
        return True
    except ValueError:
        return False


def _output_dirs(root: Path, raw: Any, *, path: Path, lines) -> dict[str, Path]:
    """``output: {work: work, report: report}``: folders inside the project, never outside."""
    out = {"work": root / "work", "report": root / "report"}
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise ConfigError(f"must be a mapping (got {raw!r})", path=str(path),
                          line=lines.get("output"), key="output", fix="write 'output: {work: work}'")
    for k, v in raw.items():
        if k not in OUTPUT_KEYS:
            _unknown_key(path, lines, "output", k, OUTPUT_KEYS)
        key = f"output.{k}"
        if not isinstance(v, str) or not v:
            raise ConfigError(f"must be a folder name (got {v!r})", path=str(path),
                              line=lines.get(key), key=key, fix="write a folder inside the project")
        p = (root / v).resolve()
        if not inside(p, root) or p == root.resolve():
            via = f", a symlink to {p}" if (root / v).is_symlink() else ""
            raise ConfigError(f"output folder escapes the project folder (got {v!r}{via})",
                              path=str(path), line=lines.get(key), key=key,
                              fix=f"use a sub-folder of {root}, such as '{k}'")
        out[k] = p
    for k in OUTPUT_KEYS:  # a default folder (work/, report/) may be a symlink out of the project
        if not inside(out[k], root) or out[k].resolve() == root.resolve():
            raise ConfigError(f"output folder {out[k].name}/ is a symlink to {out[k].resolve()}, "
                              "outside the project", path=str(path),
                              line=lines.get(f"output.{k}", lines.get("output")), key=f"output.{k}",
                              fix=f"remove the symlink {out[k]} (outputs stay inside the project)")
    if inside(out["work"], out["report"]) or inside(out["report"], out["work"]):
        raise ConfigError("work and report folders must not contain each other", path=str(path),
                          line=lines.get("output"), key="output", fix="use two separate folders")
    return out


def _project_inputs(path: Path, calibration, rectified, captures, objects) -> list[tuple[str, Path]]:
    """``(key, path)`` of everything the project reads: no output folder may hold one."""
    inputs = [("project.yaml", path)]
    if calibration is not None:
        inputs.append(("calibration", calibration))
    if rectified is not None:
        inputs.append(("calibration.calib_txt", rectified.calib_txt))
    for i, c in enumerate(captures):
        for side in ("left", "right", "synthetic"):
            if getattr(c, side) is not None:
                inputs.append((f"captures[{i}].{side}", getattr(c, side)))
    for i, o in enumerate(objects):
        ref = getattr(o.spec, "reference", None)
        if ref and ref != "truth":
            inputs.append((f"objects[{i}].reference", (path.parent / ref).resolve()))
    return inputs


def _check_outputs_hold_no_input(outputs: dict[str, Path], inputs, *, path: Path, lines) -> None:
    """An output folder is replaced on every run: it must not be or hold an input of the project,
    nor lie inside the calibration session folder (whose globs and cache it would disturb)."""
    for k, out in outputs.items():
        o = out.resolve()
        for key, p in inputs:
            p = p.resolve()
            if inside(p, o) or (key == "calibration" and inside(o, p)):
                what = "holds" if inside(p, o) else "lies inside"
                rel = os.path.relpath(o, path.parent)
                fix = (f"give '{k}' a new folder of its own, e.g. output: {{{k}: {k}-out}}"
                       if f"output.{k}" in lines else
                       f"move the inputs out of {rel}/ or set output: {{{k}: NEW_FOLDER}}")
                raise ConfigError(f"output folder {rel}/ {what} an input of the project ({key}: "
                                  f"{p}), and an output folder is replaced on every run",
                                  path=str(path), line=lines.get(f"output.{k}", lines.get(key)),
                                  key=f"output.{k}", fix=fix)


def _check_object_sources(objects, captures, root: Path, *, path: Path, lines) -> None:
    """What the measure stage would find missing 20 s into a run: an object's capture, its
    reference file, or a synthetic capture for ``reference: truth``."""
    names = [c.name for c in captures]
    for i, o in enumerate(objects):
        key = f"objects[{i}]"
        cap = getattr(o.spec, "capture", None)
        if cap is not None and cap not in names:
            raise ConfigError(f"unknown capture (got {cap!r})", path=str(path),
                              line=lines.get(f"{key}.capture", o.line), key=f"{key}.capture",
                              fix=did_you_mean(cap, names, "use one of "))
        ref = getattr(o.spec, "reference", None) if o.type == "reference" else None
        if ref == "truth":
            chosen = [c for c in captures if c.name == (cap or names[0])]
            if cap is not None and chosen[0].synthetic is None:
                raise ConfigError(f"reference 'truth' needs a synthetic capture ({cap!r} is not "
                                  "one)", path=str(path), line=lines.get(f"{key}.reference",
                                                                         o.line),
                                  key=f"{key}.reference", fix="give a reference mesh file")
            if not any(c.synthetic is not None for c in captures):
                raise ConfigError("reference 'truth' needs a synthetic capture", path=str(path),
                                  line=lines.get(f"{key}.reference", o.line),
                                  key=f"{key}.reference", fix="give a reference mesh file")
        elif ref:
            _rel_path(root, ref, path=path, lines=lines, key=f"{key}.reference")
