"""One declaration per parameter, and a core without files.

Truth: the stage modules' SPEC.params, the defaults that project.yaml without a key gives
(``params_from_mapping(cls, None)``), the keyword defaults of the core functions (inspect), and
the source text of workflow/core (ast).
"""

from __future__ import annotations

import ast
import importlib
import inspect
from dataclasses import fields
from pathlib import Path

import pytest

from workflow.core.errors import ConfigError
from workflow.core.options import describe_params, params_from_mapping, params_to_dict

CORE = Path(__file__).resolve().parents[1] / "workflow" / "core"

#: stage -> (core options class, the keys only the stage declares)
STAGE_OPTIONS = {
    "planefill": ("workflow.core.fill_options.FillOptions", {"plane_support"}),
    "triangulate": ("workflow.core.triangulate.TriangulateOptions", set()),
    "denoise": ("workflow.core.fuzzy.DenoiseOptions", set()),
    "fuse": ("workflow.core.fuse.FuseOptions", {"depth_source"}),
    "register": ("workflow.core.register.RegisterOptions", {"keep_model", "multiview"}),
    "mesh": ("workflow.core.mesh.MeshOptions", {"formats", "texture"}),
    "rectify": ("workflow.core.camera.RectifyOptions", {"max_mean_dy_px"}),
}


def _obj(dotted: str):
    module, name = dotted.rsplit(".", 1)
    return getattr(importlib.import_module(module), name)


def _params(stage: str):
    return importlib.import_module(f"workflow.stages.{stage}").SPEC.params


def _declared_in(cls, name: str):
    """The class of ``cls``'s MRO whose body declares field ``name``."""
    return next(c for c in cls.__mro__ if name in c.__dict__.get("__annotations__", {}))


@pytest.mark.parametrize("stage", sorted(STAGE_OPTIONS))
def test_stage_params_are_the_core_options(stage):
    core_cls, stage_only = STAGE_OPTIONS[stage]
    core_cls, params = _obj(core_cls), _params(stage)
    if not stage_only:
        assert params is core_cls
    assert issubclass(params, core_cls)
    # every key is declared once: in core, except the stage's own few, which core lacks
    by_stage = {f.name for f in fields(params)
                if not _declared_in(params, f.name).__module__.startswith("workflow.core.")}
    assert by_stage == stage_only
    assert not stage_only & {f.name for f in fields(core_cls)}


def _defaults(stage: str):
    """What project.yaml gives for ``stages.<stage>`` when it sets nothing."""
    return params_from_mapping(_params(stage), None)


def _kw(fn, name):
    return inspect.signature(fn).parameters[name].default


def test_core_keyword_defaults_are_the_project_yaml_defaults():
    from workflow.core import calibrate, fuse, fuzzy, mesh, mondrian, rectify, triangulate
    from workflow.core.register import RegisterOptions
    from workflow.io import colmap_workspace

    f, t, m = _defaults("fuse"), _defaults("triangulate"), _defaults("mesh")
    d, r, p = _defaults("denoise"), _defaults("rectify"), _defaults("planefill")
    reg = _defaults("register")
    # (core function, keyword, value the stage runs with by default)
    table = [
        (fuse.tsdf_volume, "voxel_mm", f.voxel_mm), (fuse.tsdf_volume, "trunc_mm", f.trunc_mm),
        (fuse.clean_volume, "min_share", f.min_component_share),
        (triangulate.points_from_disparity, "min_depth_mm", t.min_depth_mm),
        (triangulate.points_from_disparity, "max_depth_mm", t.max_depth_mm),
        (triangulate.points_from_disparity, "frame", t.frame),
        (triangulate.remove_outliers, "statistical_neighbors", t.statistical_neighbors),
        (triangulate.remove_outliers, "statistical_std_ratio", t.statistical_std_ratio),
        (triangulate.remove_outliers, "radius_mm", t.radius_mm),
        (triangulate.remove_outliers, "radius_min_points", t.radius_min_points),
        (mesh.grid_mesh, "jump_sigma", m.jump_sigma),
        (mesh.grid_mesh, "max_slant_deg", m.max_slant_deg),
        (mesh.grid_mesh, "trusted_only", m.trusted_only),
        (mesh.grid_faces, "jump_sigma", m.jump_sigma),
        (mesh.grid_faces, "max_slant_deg", m.max_slant_deg),
        (mesh.poisson_mesh, "depth", m.poisson_depth),
        (mesh.poisson_mesh, "density_quantile", m.poisson_density_quantile),
        (mesh.clean_mesh, "min_component_faces", m.min_component_faces),
        (mesh.clean_mesh, "min_component_share", m.min_component_share),
        (fuzzy.denoise, "window_px", d.window_px), (fuzzy.denoise, "k", d.k),
        (fuzzy.fuzzy_denoise, "window_px", d.window_px), (fuzzy.fuzzy_denoise, "k", d.k),
        (fuzzy.median_denoise, "window_px", d.window_px),
        (rectify.rectification, "alpha", r.alpha),
        (rectify.rectification, "zero_disparity", r.zero_disparity),
        (calibrate.calibrate_stereo, "alpha", r.alpha),
    ]
    for fn, name, value in table:
        assert _kw(fn, name) == value, f"{fn.__name__}({name}=...)"
    # functions that take the options object default to what the stage runs with
    core_fields = lambda obj, cls: {k: getattr(obj, k) for k in (x.name for x in fields(cls))}  # noqa: E731
    assert core_fields(_kw(fuse.refine_poses, "options"), fuse.FuseOptions) == \
        core_fields(f, fuse.FuseOptions)
    for fn in (mondrian.fill, mondrian.mondrian_disparity, mondrian.edge_search_range):
        # the stage adds one key of its own (plane_support), which the core functions lack
        assert core_fields(_kw(fn, "opts"), type(_kw(fn, "opts"))) == \
            core_fields(p, type(_kw(fn, "opts")))
    assert core_fields(_kw(colmap_workspace.reconstruct, "options"), RegisterOptions) == \
        core_fields(reg, RegisterOptions)


def test_internal_options_are_documented_but_no_yaml_keys():
    from workflow.core.fill_options import FillOptions

    internal = [fl for fl in fields(FillOptions) if fl.metadata["internal"]]
    assert {fl.name for fl in internal} >= {"min_support", "planar_min"}
    assert all(fl.metadata["help"] for fl in internal)
    with pytest.raises(ConfigError, match="unknown parameter") as exc:
        params_from_mapping(FillOptions, {"min_support": 5}, path="p.yaml",
                            key="stages.planefill")
    assert "min_support" not in str(exc.value).split("known keys:")[-1]
    keys = ["confidence_min", "segment_scale", "segment_min_px", "colour_tol", "plane_tol_px",
            "override_px", "range_margin_px", "variant", "bound_margin_px", "override_interior",
            "coverage_min", "speckle_px", "border_fill", "behind_gain", "unfatten_px",
            "split_planes"]
    # the docs table and the cache key hold the YAML keys only, in their order
    assert [r["name"] for r in describe_params(FillOptions)] == keys
    assert list(params_to_dict(FillOptions())) == keys


def test_match_overrides_take_bounds_and_help_from_match_options():
    from workflow.core.match_options import MatchOptions
    from workflow.core.sgm_options import SgmOptions
    from workflow.stages.match import _OVERRIDES, MatchParams

    # the subpixel_ and row_ keys are the semi-global matcher's own (SgmOptions); the rest
    # MatchOptions'
    core = {fl.name: fl.metadata for fl in fields(SgmOptions) + fields(MatchOptions)}
    for fl in fields(MatchParams):
        if fl.name not in _OVERRIDES:
            continue
        assert fl.default is None and fl.metadata["nullable"]
        assert fl.metadata["help"].endswith(core[fl.name]["help"])
        for k in ("min", "max", "choices", "odd"):
            assert fl.metadata[k] == core[fl.name][k], (fl.name, k)
    assert set(_OVERRIDES) == {"cost", "window_px", "census_px", "colour", "lr_check_px",
                               "uniqueness", "median_px", "fill", "refine", "subpixel_fit",
                               "subpixel_window_px", "subpixel_step_px", "subpixel_centre_px",
                               "row_correction_px"}
    # the same bound rejects a YAML value and an option built in code
    with pytest.raises(ConfigError, match="window_px: must be odd"):
        params_from_mapping(MatchParams, {"window_px": 8}, key="stages.match")
    assert MatchOptions(window_px=8).check() == "window_px must be odd (got 8)"
    assert MatchOptions(uniqueness=0.995).check().startswith("uniqueness must be <= 0.99")
    assert MatchOptions(cost="sad", aggregation="adaptive").check() is None


# --------------------------------------------------------------------------- a pure core

_UPPER = ("io", "stages", "pipeline", "cli", "render", "synth")
_FILE_CALLS = {"open", "imread", "imwrite", "read_text", "write_text", "read_bytes",
               "write_bytes", "mkdir", "symlink_to", "unlink", "rmtree", "FileStorage"}


def _core_sources():
    return sorted(CORE.rglob("*.py"))


@pytest.mark.parametrize("path", _core_sources(), ids=lambda p: str(p.relative_to(CORE)))
def test_core_imports_nothing_above_it_and_touches_no_files(path):
    tree = ast.parse(path.read_text())
    depth = len(path.relative_to(CORE).parts)       # core/x.py: 1, core/fit/x.py: 2
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            absolute = mod.split(".") if node.level == 0 else None
            if absolute is not None:
                assert not (absolute[0] == "workflow" and len(absolute) > 1
                            and absolute[1] in _UPPER), f"{path.name}: imports {mod}"
            elif node.level > depth:                 # climbs out of workflow/core
                names = mod.split(".")[:1] if mod else [a.name for a in node.names]
                assert not set(names) & set(_UPPER), f"{path.name}: imports {mod or names}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                assert not (parts[0] == "workflow" and parts[1:2] and parts[1] in _UPPER)
                assert parts[0] not in ("os", "shutil", "pathlib"), f"{path.name}: {alias.name}"
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.id if isinstance(fn, ast.Name) else getattr(fn, "attr", None)
            assert name not in _FILE_CALLS, f"{path.name}:{node.lineno}: {name}(...)"
