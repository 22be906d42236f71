"""Stage ``report``: ``report/index.html`` and ``report/summary.md`` for the project.

Inputs (all optional except ``rectify``)
-----------------------------------------
``measure?``      ``measurements.json``, ``<cap>/<object>.vertex_error_mm.npy``
``mesh?``         ``<cap>/mesh.ply`` (vertex colours and ``source``)
``rectify``       ``<cap>/left.png``, ``right.png``, ``stereo.yaml``, ``quality.json``
``match?``        ``<cap>/disparity.pfm``, ``<cap>/confidence.pfm``, ``<cap>/search_range.json``
``planefill?``    ``<cap>/disparity.pfm`` (dense), ``<cap>/source.png``; ``truth_error.pfm`` of
                  planefill (else match) for synthetic captures: the error-map figure
``calibrate?``    ``reprojection_errors.png``, ``coverage.png``, ``views.json`` (its warnings are
                  shown at the top of the page)
``fuse?``         ``mesh.ply`` (the fused model of all captures, common frame, vertex colours)
``texture?``      ``textured.npz``, ``texture.png``, ``texture.json`` (the texture-mapped fused
                  model: an interactive WebGL view embedded in the page, and renders from two
                  capture cameras; :func:`_texture_section`)

It also reads the runner's ``work/lock.json`` (stage timings of the current outputs) and
``work/manifest.json`` (tool and library versions; the runner writes it before each stage it
runs and at the end of the run) when they exist. Both are declared in ``SPEC.records``, so the
report reruns when what they say about the results changes: a stage's key, output or warnings,
or a library version. Times alone do not rerun it (they change on every run): the report shows
the times of the run that made it.

Outputs (``report/``): ``index.html`` (self-contained; pictures in ``img/`` beside it),
``summary.md``, ``measurements.json`` (a copy of the measure stage's), ``img/*.png``.
The page is rendered from the fragments of ``templates/report.html`` (:func:`_fill`); every
value filled in that is not itself a rendered fragment, such as any string that comes from
project.yaml, is HTML-escaped.
"""

from __future__ import annotations

import functools
import html
import json
import re
import shutil
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.options import param
from ..io.atomic import atomic_write_text
from .base import StageSpec

VIEW_NAMES = ("camera", "front", "front-left", "front-right", "top", "side")


@dataclass(frozen=True)
class ReportParams:
    views: tuple[str, ...] = param(("camera", "front-left", "front-right", "top"),
                                   "named views of the shaded mesh renders", choices=VIEW_NAMES)
    render_size_px: tuple[int, ...] = param((960, 720), "size of each mesh render [width, "
                                            "height], pixels", min=64, max=4096, length=2)
    epipolar_lines: int = param(14, "horizontal lines drawn across the rectified pair", min=0,
                                max=100)
    detail_captures: int = param(1, "captures (the first ones in project order) that get the "
                                 "full set of per-capture figures (pair, regions, disparities, "
                                 "confidence, mesh renders); the others get their matched "
                                 "disparity only; -1: every capture", min=-1)
    fused_views: int = param(4, "renders of the fused model from around it (equal steps of "
                             "azimuth about its vertical, at the reference camera's elevation)",
                             min=0, max=12)


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "pass" if v else "FAIL"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _verdict(p) -> str:
    return {True: "pass", False: "FAIL", None: "reported"}[p]


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class _Figures:
    """Collects pictures per section: (section, caption, relative path)."""

    def __init__(self, out: Path):
        self.out = out
        (out / "img").mkdir(parents=True, exist_ok=True)
        self.items: list[tuple[str, str, str]] = []

    def path(self, name: str) -> Path:
        return self.out / "img" / name

    def add(self, section: str, caption: str, name: str) -> None:
        self.items.append((section, caption, f"img/{name}"))


def _project_regions(objects, cap: str, first_cap: str, geom) -> list[tuple[str, np.ndarray]]:
    """(name, polygon px) of every object region of ``cap`` in the rectified left image."""
    out = []
    for o in objects:
        if (o.spec.capture or first_cap) != cap:
            continue
        if o.type == "distance":
            out.append((o.name, np.asarray(o.spec.points_px)))
        elif o.spec.region is None:
            continue
        elif o.spec.region.in_image:
            out.append((o.name, o.spec.region.polygon_px()))
        else:
            import cv2
            lo, hi = (np.asarray(v) for v in o.spec.region.values)
            corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                                for i, j, k in np.ndindex(2, 2, 2)])
            rect = corners @ np.asarray(geom.R1).T          # rig (original) -> rectified
            if np.any(rect[:, 2] <= 0):
                continue
            uv = np.c_[geom.f_px * rect[:, 0] / rect[:, 2] + geom.cx_px,
                       geom.f_px * rect[:, 1] / rect[:, 2] + geom.cy_px]
            hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
            out.append((o.name, hull))
    return out


def _disparity_figure(ctx, cap: str, figs: _Figures) -> None:
    """The one figure of a capture outside ``detail_captures``: its matched disparity."""
    from ..io.atomic import safe_name
    from ..io.images import read_pfm
    from ..render.images import scalar_map

    d_path = (ctx.optional("match") or Path("/nonexistent")) / cap / "disparity.pfm"
    if d_path.is_file():
        name = f"{safe_name(cap)}_disparity_match.png"
        scalar_map(read_pfm(d_path), figs.path(name), title=f"{cap}: disparity, matched",
                   label="disparity [px]", width_px=380)
        figs.add("Other captures", f"{cap}: disparity from the match stage (grey: no "
                 "estimate; detail_captures sets which captures get every figure).", name)


def _capture_figures(ctx, cap: str, figs: _Figures, measurements: list) -> None:
    from ..core.triangulate import SOURCE_MATCHED, to_rectified
    from ..io.atomic import safe_name
    from ..io.images import read_image, read_pfm
    from ..io.mesh_io import ply_comment_value, read_ply
    from ..io.rectified import read_geometry
    from ..render.images import epipolar_pair, regions_overlay, scalar_map
    from ..render.mesh import Colouring, PinholeView, render_mesh

    p = ctx.params
    rect = ctx.input("rectify") / cap
    sec = f"Capture {cap}"
    cap_file = safe_name(cap)
    left, right = read_image(rect / "left.png"), read_image(rect / "right.png")
    geom = read_geometry(rect / "stereo.yaml")
    q = _read_json(rect / "quality.json") or {}
    dy = q.get("mean_abs_dy_px", q.get("mean_dy_px"))
    name = f"{cap_file}_rectified.png"
    epipolar_pair(left, right, figs.path(name), n_lines=p.epipolar_lines,
                  title=f"rectified pair {cap}" + (f" (mean |dy| {dy:.2f} px)" if
                                                   isinstance(dy, (int, float)) else ""))
    figs.add(sec, "Rectified pair with epipolar lines: a feature must lie on the same line in "
             "both images.", name)
    regions = _project_regions(ctx.project.objects, cap, ctx.project.captures[0].name, geom)
    if regions:
        name = f"{cap_file}_regions.png"
        regions_overlay(left, regions, figs.path(name), title="object regions (rectified left)")
        figs.add(sec, "Where each measured object is looked for.", name)
    for stage, what in (("match", "matched"), ("planefill", "dense (plane-filled)")):
        d_path = (ctx.optional(stage) or Path("/nonexistent")) / cap / "disparity.pfm"
        if d_path.is_file():
            name = f"{cap_file}_disparity_{stage}.png"
            scalar_map(read_pfm(d_path), figs.path(name), title=f"disparity, {what}",
                       label="disparity [px]")
            figs.add(sec, f"Disparity from the {stage} stage (grey: no estimate).", name)
    _truth_figure(ctx, cap, cap_file, sec, figs)
    c_path = (ctx.optional("match") or Path("/nonexistent")) / cap / "confidence.pfm"
    if c_path.is_file():
        name = f"{cap_file}_confidence.png"
        scalar_map(read_pfm(c_path), figs.path(name), title="matching confidence",
                   label="confidence [0..1]", cmap="magma", vmin=0.0, vmax=1.0,
                   show_valid=False)
        figs.add(sec, "Matching confidence (1: unambiguous).", name)
    m_path = (ctx.optional("mesh") or Path("/nonexistent")) / cap / "mesh.ply"
    if not m_path.is_file():
        return
    v, f, attrs, comments = read_ply(m_path)
    if ply_comment_value(comments, "frame") == "original":
        v = to_rectified(v, geom, "original")   # render in the rectified left camera's frame
    pinhole = PinholeView.from_geometry(geom)
    size = tuple(p.render_size_px)
    title = f"{ctx.project.name} / {cap}"

    def render(name, caption, view, colouring=Colouring("shaded"), what="", backdrop=None):
        r = render_mesh(v, f, figs.path(name), view=view, size=size, camera=pinhole,
                        colouring=colouring, title=f"{title}: {what or view + ' view'}",
                        backdrop=backdrop)
        figs.add(sec, f"{caption} {r.caption[0].upper()}{r.caption[1:]}.", name)
        return r

    if not len(f):
        ctx.warn(f"{cap}: the mesh has no faces; no mesh renders")
        return
    for view in p.views:
        r = render(f"{cap_file}_mesh_{view}.png", f"Mesh, {view} view"
                   + (" (compare with the rectified left image above)." if view == "camera"
                      else "."), view)
        ctx.metric(f"{cap}: {view} view, share of the model in view", round(r.in_view_share, 4))
    if "red" in attrs:
        rgb = np.stack([attrs["red"], attrs["green"], attrs["blue"]], axis=1)
        render(f"{cap_file}_mesh_colour.png", "Mesh with the left image's colours.", "camera",
               Colouring("shaded", rgb=rgb), "image colours, camera view")
        render(f"{cap_file}_mesh_colour_front-left.png", "Mesh with the left image's colours, "
               "front-left view.", "front-left", Colouring("shaded", rgb=rgb),
               "image colours, front-left view")
    render(f"{cap_file}_mesh_depth.png", "Mesh coloured by depth (distance along the camera "
           "axis).", "front-left", Colouring("depth", v[:, 2], "depth Z [mm]"), "depth")
    render(f"{cap_file}_mesh_over_photo.png", "Mesh coloured by depth, seen from the left "
           "camera, over the rectified left image (grey): where the photograph shows through, "
           "no trusted depth was meshed.", "camera", Colouring("depth", v[:, 2], "depth Z [mm]"),
           "depth over the photograph, camera view", backdrop=left)
    if "source" in attrs:
        render(f"{cap_file}_mesh_source.png", "Mesh coloured by source: matched, or filled "
               "(plane fit / interpolation).", "camera", Colouring("source", attrs["source"]),
               "where the depth came from")
        ctx.metric(f"{cap}: matched vertex share",
                   round(float(np.mean(attrs["source"] == SOURCE_MATCHED)), 4))
    for rec in measurements:
        rel = rec.get("vertex_error")
        if rec.get("capture") != cap or not rel:
            continue
        err = np.load(ctx.input("measure") / rel)
        if len(err) != len(v):
            ctx.warn(f"{rec['name']}: vertex errors do not match the mesh; rerun measure")
            continue
        render(f"{cap_file}_mesh_error_{len(figs.items)}.png", f"Mesh coloured by signed "
               f"distance to the reference of '{rec['name']}' (grey: farther than the outlier "
               "limit).", "front-left", Colouring("error", err, "signed distance [mm]"),
               f"error vs {rec['name']}")


def _truth_figure(ctx, cap: str, cap_file: str, sec: str, figs: _Figures) -> None:
    """|disparity - exact truth| of the final disparity (planefill, else match) of a synthetic
    capture: the stage's ``truth_error.pfm``."""
    from ..io.images import read_pfm
    from ..render.images import scalar_map

    for stage in ("planefill", "match"):
        e_path = (ctx.optional(stage) or Path("/nonexistent")) / cap / "truth_error.pfm"
        if not e_path.is_file():
            continue
        err = read_pfm(e_path)
        has = ~np.isnan(err)
        bad2 = 100.0 * float((has & ~(np.abs(err) <= 2)).sum()) / max(int(has.sum()), 1)
        name = f"{cap_file}_truth_error.png"
        scalar_map(np.where(np.isinf(err), np.nan, np.abs(err)), figs.path(name),
                   title=f"|disparity - exact truth|, {stage}: bad-2 {bad2:.2f} %",
                   label="error [px]", cmap="inferno", vmin=0.0, vmax=4.0)
        figs.add(sec, f"Error of the {stage} stage's disparity against the exact rendered "
                 "truth (grey: no truth or no estimate; bad-2 over all pixels with truth).", name)
        return


def _turn_about(points: np.ndarray, axis: np.ndarray, centre: np.ndarray, deg: float):
    import cv2
    r = cv2.Rodrigues(axis * np.radians(deg))[0]
    return (points - centre) @ r.T + centre


def _fused_figures(ctx, figs: _Figures) -> None:
    """Colour renders of the fused model from around it (it turns about its vertical in front
    of the reference camera, which keeps its elevation)."""
    from ..core.fit.plane import model_up
    from ..io.mesh_io import read_ply
    from ..render.mesh import Colouring, render_mesh

    p = ctx.params
    path = ctx.input("fuse") / "mesh.ply"
    if not path.is_file() or p.fused_views == 0:
        return
    v, f, attrs, _ = read_ply(path)     # one solid piece: fuse cleans its volume
    seen = ""
    if "source" in attrs:               # leave out what closes the volume where no camera saw
        f = f[np.any(attrs["source"][f] > 0, axis=1)]
        seen = " (the parts some camera saw)"
    used = np.unique(f)                 # only the drawn vertices (they frame the renders)
    index = np.zeros(len(v), np.int64)
    index[used] = np.arange(len(used))
    v, f = v[used], index[f]
    sec = "Fused model"
    rgb = (np.stack([attrs["red"], attrs["green"], attrs["blue"]], axis=1)[used] if "red" in attrs
           else None)
    up = model_up(v, f)
    centre = np.median(v, axis=0)
    size = tuple(p.render_size_px)
    for k in range(p.fused_views):
        az = 360.0 * k / p.fused_views
        name = f"fused_{int(round(az)):03d}.png"
        r = render_mesh(_turn_about(v, up, centre, az), f, figs.path(name), view="front",
                        size=size, colouring=Colouring("shaded", rgb=rgb),
                        title=f"{ctx.project.name}: fused model, turned {az:.0f} deg")
        figs.add(sec, f"Fused model{seen} with the images' colours, turned by {az:.0f} deg "
                 f"about its vertical, seen from the reference camera's side "
                 f"({100 * r.in_view_share:.0f} % of the model in view).", name)
    name = "fused_shaded_top.png"
    r = render_mesh(v, f, figs.path(name), view="top", size=size,
                    title=f"{ctx.project.name}: fused model, shaded, from above")
    figs.add(sec, f"Fused model{seen}, shaded (no colours: the shape alone), from above the "
             f"reference camera ({100 * r.in_view_share:.0f} % of the model in view).", name)
    ctx.metric("fused_faces", int(len(f)))


def _texture_section(ctx, figs: _Figures) -> str | None:
    """The textured model: an interactive view (self-written WebGL, mesh and texture embedded
    as base64: nothing is fetched when the page is viewed) and, as figures, the textured model
    rendered from the reference capture's camera and the one farthest round from it."""
    import cv2

    from ..core.fit.plane import model_up
    from ..io.images import read_image
    from ..render.mesh import PinholeView
    from ..render.textured import render_textured
    from ..render.viewer import viewer_html

    tex_dir = ctx.input("texture")
    info = _read_json(tex_dir / "texture.json")
    if not info or not (tex_dir / "textured.npz").is_file():
        return None
    data = np.load(tex_dir / "textured.npz")
    v, f, uv = data["vertices"], data["faces"], data["uv"]
    bgr = read_image(tex_dir / "texture.png")
    names = list(info["cameras"])
    sec = "Textured model: renders"
    for name in dict.fromkeys([names[0], names[len(names) // 2]]):
        cam = info["cameras"][name]
        T = np.asarray(cam["common_from_rect"], np.float64)
        fname = f"textured_{len(figs.items)}.png"
        render_textured((v - T[:3, 3]) @ T[:3, :3], f, uv, bgr[..., ::-1], figs.path(fname),
                        PinholeView(cam["f_px"], cam["cx_px"], cam["cy_px"],
                                    *cam["image_size"]),
                        width_px=ctx.params.render_size_px[0],
                        title=f"{ctx.project.name}: textured model seen from {name}'s camera")
        figs.add(sec, f"The texture-mapped fused model rendered from the camera of {name} "
                 f"(unlit; texel {info['texel_mm']:.2f} mm, texture {info['texture_px'][0]} x "
                 f"{info['texture_px'][1]} px): compare with that capture's rectified left "
                 "image.", fname)
    up = model_up(v, f)
    centre = np.median(v, axis=0)
    towards = -centre - (-centre @ up) * up        # to the reference camera, level
    z = towards / max(np.linalg.norm(towards), 1e-9)
    x = np.cross(up, z)
    small = bgr if max(bgr.shape[:2]) <= 2048 else cv2.resize(
        bgr, None, fx=2048 / max(bgr.shape[:2]), fy=2048 / max(bgr.shape[:2]),
        interpolation=cv2.INTER_AREA)
    jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    view = viewer_html((v - centre) @ np.stack([x, up, z], axis=1), f, uv, jpeg,
                       caption=f"Drag to turn the textured model, wheel to zoom, double click "
                               f"for the first view ({len(f)} triangles; texture "
                               f"{small.shape[1]} x {small.shape[0]} px JPEG; embedded, "
                               f"works offline).", pitch_deg=25.0)
    return Html(_fill("model_view", section="Textured model: interactive view",
                      viewer=Html(view)))


def _calibration_figures(ctx, figs: _Figures) -> dict | None:
    if ctx.optional("calibrate") is None:
        return None
    cal = ctx.input("calibrate")
    for fname, caption in (("reprojection_errors.png", "Calibration: reprojection error per "
                            "view (rejected views marked)."),
                           ("coverage.png", "Calibration: where the board corners fell in each "
                            "image.")):
        if (cal / fname).is_file():
            shutil.copyfile(cal / fname, figs.path(f"calibration_{fname}"))
            figs.add("Calibration", caption, f"calibration_{fname}")
    return _read_json(cal / "views.json")


def range_line(rec: dict) -> str:
    """``search range: a..b px (where it came from)`` of a match stage ``search_range.json``."""
    where = {"automatic": f"automatic, from {rec.get('matches')} feature matches",
             "project.yaml": "set in project.yaml",
             "fallback": f"a quarter of the image width: no automatic range from "
                         f"{rec.get('matches')} feature matches"}.get(rec.get("source"), "?")
    return f"search range: {rec['d_min']}..{rec['d_max']} px ({where})"


def _notes(ctx, views: dict | None) -> tuple[list[str], list[str]]:
    """(calibration warnings with their fixes, ``capture: search range`` lines)."""
    warnings = [f"{w['problem']}; {w['fix']}" for w in (views or {}).get("warnings", [])]
    ranges = []
    for cap in ctx.project.captures:
        rec = _read_json((ctx.optional("match") or Path("/nonexistent")) / cap.name /
                         "search_range.json")
        if rec:
            ranges.append(f"{cap.name}: {range_line(rec)}")
    return warnings, ranges


# ----------------------------------------------------------------------------- writers

TEMPLATE = Path(__file__).with_name("templates") / "report.html"
_MARKER = re.compile(r"^<!-- template (\w+) -->\n", re.MULTILINE)


class Html(str):
    """Markup rendered from the template: filled in as it is (other values are escaped)."""


@functools.cache
def _fragments(path: Path = TEMPLATE) -> dict[str, string.Template]:
    """The named fragments of the report template (see the comment at its top)."""
    text = path.read_text(encoding="utf-8")
    parts = _MARKER.split(text)[1:]
    return {name: string.Template(body.removesuffix("\n"))
            for name, body in zip(parts[::2], parts[1::2])}


def _fill(fragment: str, /, **values) -> Html:
    """Fragment ``fragment`` of the template with ``values``: :class:`Html` as it is, anything
    else as HTML-escaped text."""
    return Html(_fragments()[fragment].substitute(
        {k: v if isinstance(v, Html) else html.escape(str(v)) for k, v in values.items()}))


def _lines(parts) -> Html:
    """Fragments one per line, each ending in a newline (the rows of a table, the figures)."""
    return Html("".join(f"{p}\n" for p in parts))


def _table_html(measurements: list) -> Html:
    rows = []
    for r in measurements:
        for k, q in enumerate(r["quantities"]):
            v = _verdict(q["pass"])
            first = k == 0
            cells = (_fill("object_cells", name=r["name"], type=r["type"],
                           model=str(r.get("capture") or "")) if first
                     else _fill("no_object_cells"))
            rows.append(_fill("quantity_row", object=cells, quantity=q["quantity"],
                              measured=_fmt(q["measured"]), true=_fmt(q["true"]),
                              error=_fmt(q["error"]), error_pct=_fmt(q.get("error_pct"), 2),
                              tolerance=_fmt(q["tolerance"]), unit=q["unit"], result=v,
                              points_used=r["points_used"] if first else ""))
        if r.get("problem"):
            rows.append(_fill("problem_row", problem=r["problem"]))
    return _fill("dimension_table", rows=_lines(rows))


def _timings_html(lock: dict | None, manifest: dict | None) -> Html:
    parts = []
    if lock:
        rows = [_fill("stage_row", stage=name, seconds=_fmt(rec.get("seconds"), 2),
                      finished=str(rec.get("finished", "")),
                      warnings="; ".join(rec.get("warnings", []) or []))
                for name, rec in lock.items() if isinstance(rec, dict)]
        parts.append(_fill("stage_table", rows=_lines(rows)))
    if manifest:
        parts.append(_fill("manifest", manifest=json.dumps(manifest, indent=1, default=str)))
    return Html("\n".join(parts)) if parts else _fill("no_timings")


def _write_html(out: Path, project, measurements: list, figs: _Figures, views: dict | None,
                lock, manifest, notes=((), ()), model_view: Html | None = None) -> None:
    checked = [r["pass"] for r in measurements if r["pass"] is not None]
    failed = [r["name"] for r in measurements if r["pass"] is False]
    if not measurements:
        verdict = _fill("no_objects")
    elif failed:
        verdict = _fill("verdict_failed", failed=len(failed), checked=len(checked),
                        names=", ".join(failed))
    else:
        verdict = _fill("verdict_passed", checked=len(checked))
    body = [_fill("heading", name=project.name, path=str(project.path)), verdict]
    if measurements:
        body += [_table_html(measurements), _fill("dimension_notes")]
    if notes[0]:
        body.append(_fill("calibration_warnings", items=_lines(_fill("item", text=w)
                                                               for w in notes[0])))
    if notes[1]:
        body.append(_fill("search_ranges", items=_lines(_fill("item", text=r) for r in notes[1])))
    if model_view is not None:
        body.append(model_view)
    sections: dict[str, list] = {}
    for sec, cap, rel in figs.items:
        sections.setdefault(sec, []).append((cap, rel))
    for sec, items in sections.items():
        body.append(_fill("figure_section", section=sec, figures=_lines(
            _fill("figure", src=rel, caption=cap) for cap, rel in items)))
    if views:
        body.append(_fill("calibration", views=json.dumps(views, indent=1, default=str)[:6000]))
    body += [_fill("stages_heading"), _timings_html(lock, manifest)]
    doc = _fill("page", title=project.name, body=Html("\n".join(body)))
    atomic_write_text(out / "index.html", doc + "\n")


def _write_markdown(out: Path, project, measurements: list, figs: _Figures,
                    notes=((), ())) -> None:
    def cell(s) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    lines = [f"# {cell(project.name)}: measurement summary", ""]
    failed = [r["name"] for r in measurements if r["pass"] is False]
    if measurements:
        lines.append(f"**{'FAIL' if failed else 'PASS'}**: "
                     + (f"out of tolerance: {', '.join(map(cell, failed))}" if failed else
                        "every checked object is within tolerance"))
        lines += ["", "| object | model | quantity | measured | true | error | error % | "
                  "tolerance | unit | result | points |",
                  "|---|---|---|---:|---:|---:|---:|---:|---|---|---:|"]
        for r in measurements:
            for q in r["quantities"]:
                lines.append(f"| {cell(r['name'])} | {cell(r.get('capture') or '')} | "
                             f"{cell(q['quantity'])} | "
                             f"{_fmt(q['measured'])} | {_fmt(q['true'])} | {_fmt(q['error'])} | "
                             f"{_fmt(q.get('error_pct'), 2)} | {_fmt(q['tolerance'])} | "
                             f"{q['unit']} | {_verdict(q['pass'])} | {r['points_used']} |")
            if r.get("problem"):
                lines.append(f"| {cell(r['name'])} | | problem: {cell(r['problem'])} "
                             "| | | | | | | FAIL | |")
    else:
        lines.append("No objects to check.")
    if notes[0]:
        lines += ["", "**Calibration warnings** (the calibration is used):", ""]
        lines += [f"- {cell(w)}" for w in notes[0]]
    if notes[1]:
        lines += ["", "Search ranges:", ""] + [f"- {cell(r)}" for r in notes[1]]
    lines += ["", "Pictures: see index.html (" + str(len(figs.items)) + " figures in img/).", ""]
    atomic_write_text(out / "summary.md", "\n".join(lines))


def run(ctx) -> None:
    from ..io.atomic import atomic_write_json

    out = ctx.out
    figs = _Figures(out)
    measurements = []
    if ctx.optional("measure") is not None:
        measurements = _read_json(ctx.input("measure") / "measurements.json") or []
    atomic_write_json(out / "measurements.json", measurements)
    views = _calibration_figures(ctx, figs)
    if ctx.optional("fuse") is not None:
        _fused_figures(ctx, figs)
    model_view = _texture_section(ctx, figs) if ctx.optional("texture") is not None else None
    caps = [c.name for c in ctx.project.captures]
    detail = len(caps) if ctx.params.detail_captures < 0 else ctx.params.detail_captures
    for k, cap in enumerate(ctx.progress(caps, desc="report")):
        if k < detail:
            _capture_figures(ctx, cap, figs, measurements)
        else:
            _disparity_figure(ctx, cap, figs)
    lock, manifest = ctx.record("lock.json"), ctx.record("manifest.json")
    notes = _notes(ctx, views)
    _write_html(out, ctx.project, measurements, figs, views, lock, manifest, notes, model_view)
    _write_markdown(out, ctx.project, measurements, figs, notes)
    ctx.metric("figures", len(figs.items))


SPEC = StageSpec(
    name="report",
    run=run,
    params=ReportParams,
    inputs=("rectify", "measure?", "mesh?", "match?", "planefill?", "calibrate?", "fuse?",
            "texture?"),
    files=lambda project, params: [TEMPLATE],    # hashed: an edited template reruns the report
    # the runner's files it shows (stage timings and warnings, tool and library versions):
    # declared, so the runner hashes them into the key (Runner.records)
    records=("lock.json", "manifest.json"),
    libraries=("numpy", "pyvista", "vtk", "matplotlib"),
    output_root="report",
    description="HTML report: dimension table, mesh renders, rectified pair, disparity, "
                "calibration, timings",
)
