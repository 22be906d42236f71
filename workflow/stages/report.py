"""Stage ``report``: ``report/index.html`` and ``report/summary.md`` for the project.

Inputs (all optional except ``rectify``)
-----------------------------------------
``measure?``      ``measurements.json``, ``<cap>/<object>.vertex_error_mm.npy``
``mesh?``         ``<cap>/mesh.ply`` (vertex colours and ``source``)
``rectify``       ``<cap>/left.png``, ``right.png``, ``stereo.yaml``, ``quality.json``
``match?``        ``<cap>/disparity.pfm``, ``<cap>/confidence.pfm``
``planefill?``    ``<cap>/disparity.pfm`` (dense), ``<cap>/source.png``
``calibrate?``    ``reprojection_errors.png``, ``coverage.png``, ``views.json``
``fuse?``         ``mesh.ply`` (the fused model of all captures, common frame, vertex colours)

It also reads the runner's ``work/lock.json`` (stage timings of the current outputs) and
``work/manifest.json`` (tool and library versions; written at the end of each run, so the one
shown is from the previous run) when they exist.

Outputs (``report/``): ``index.html`` (self-contained; pictures in ``img/`` beside it),
``summary.md``, ``measurements.json`` (a copy of the measure stage's), ``img/*.png``.
Every string that comes from project.yaml is HTML-escaped.
"""

from __future__ import annotations

import html
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.options import param
from ..io.atomic import atomic_write_text
from .base import StageSpec

VIEW_NAMES = ("camera", "front-left", "front-right", "top", "side")


@dataclass(frozen=True)
class ReportParams:
    views: tuple[str, ...] = param(("camera", "front-left", "front-right", "top"),
                                   "named views of the shaded mesh renders", choices=VIEW_NAMES)
    render_size_px: tuple[int, ...] = param((960, 720), "size of each mesh render [width, "
                                            "height], pixels", min=64, max=4096, length=2)
    epipolar_lines: int = param(14, "horizontal lines drawn across the rectified pair", min=0,
                                max=100)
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


def _capture_figures(ctx, cap: str, figs: _Figures, measurements: list) -> None:
    from ..core.triangulate import SOURCE_MATCHED
    from ..io.atomic import safe_name
    from ..io.images import read_image, read_pfm
    from ..io.mesh_io import read_ply
    from ..io.rectified import read_geometry
    from ..render.images import epipolar_pair, regions_overlay, scalar_map
    from ..render.mesh import Colouring, render_mesh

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
        d_path = ctx.inputs.get(stage, Path("/nonexistent")) / cap / "disparity.pfm"
        if d_path.is_file():
            name = f"{cap_file}_disparity_{stage}.png"
            scalar_map(read_pfm(d_path), figs.path(name), title=f"disparity, {what}",
                       label="disparity [px]")
            figs.add(sec, f"Disparity from the {stage} stage (grey: no estimate).", name)
    c_path = ctx.inputs.get("match", Path("/nonexistent")) / cap / "confidence.pfm"
    if c_path.is_file():
        name = f"{cap_file}_confidence.png"
        scalar_map(read_pfm(c_path), figs.path(name), title="matching confidence",
                   label="confidence [0..1]", cmap="magma", vmin=0.0, vmax=1.0,
                   show_valid=False)
        figs.add(sec, "Matching confidence (1: unambiguous).", name)
    m_path = ctx.inputs.get("mesh", Path("/nonexistent")) / cap / "mesh.ply"
    if not m_path.is_file():
        return
    v, f, attrs, _ = read_ply(m_path)
    size = tuple(p.render_size_px)
    title = f"{ctx.project.name} / {cap}"
    for view in p.views:
        name = f"{cap_file}_mesh_{view}.png"
        render_mesh(v, f, figs.path(name), view=view, size=size, title=f"{title}: {view}")
        figs.add(sec, f"Shaded mesh, {view} view.", name)
    if "red" in attrs:
        rgb = np.stack([attrs["red"], attrs["green"], attrs["blue"]], axis=1)
        name = f"{cap_file}_mesh_colour.png"
        render_mesh(v, f, figs.path(name), view="front-left", size=size,
                    colouring=Colouring("shaded", rgb=rgb), title=f"{title}: image colours")
        figs.add(sec, "Mesh with the left image's colours, front-left view.", name)
    name = f"{cap_file}_mesh_depth.png"
    render_mesh(v, f, figs.path(name), view="front-left", size=size,
                colouring=Colouring("depth", v[:, 2], "depth Z [mm]"), title=f"{title}: depth")
    figs.add(sec, "Mesh coloured by depth (distance along the camera axis).", name)
    if "source" in attrs:
        name = f"{cap_file}_mesh_source.png"
        render_mesh(v, f, figs.path(name), view="camera", size=size,
                    colouring=Colouring("source", attrs["source"]),
                    title=f"{title}: where the depth came from")
        figs.add(sec, "Mesh coloured by source: matched, or filled (plane fit / interpolation).",
                 name)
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
        name = f"{cap_file}_mesh_error_{len(figs.items)}.png"
        render_mesh(v, f, figs.path(name), view="front-left", size=size,
                    colouring=Colouring("error", err, "signed distance [mm]"),
                    title=f"{title}: error vs {rec['name']}")
        figs.add(sec, f"Mesh coloured by signed distance to the reference of "
                 f"'{rec['name']}' (grey: farther than the outlier limit).", name)


def _turn_about(points: np.ndarray, axis: np.ndarray, centre: np.ndarray, deg: float):
    import cv2
    r = cv2.Rodrigues(axis * np.radians(deg))[0]
    return (points - centre) @ r.T + centre


def _fused_figures(ctx, figs: _Figures) -> None:
    """Colour renders of the fused model from around it (it turns about its vertical in front
    of the reference camera, which keeps its elevation)."""
    from ..core.fit import model_up
    from ..io.mesh_io import read_ply
    from ..render.mesh import Colouring, render_mesh

    p = ctx.params
    path = ctx.inputs["fuse"] / "mesh.ply"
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
        render_mesh(_turn_about(v, up, centre, az), f, figs.path(name), view="camera", size=size,
                    colouring=Colouring("shaded", rgb=rgb),
                    title=f"{ctx.project.name}: fused model, turned {az:.0f} deg")
        figs.add(sec, f"Fused model{seen} with the images' colours, turned by {az:.0f} deg "
                 "about its vertical, seen from the reference camera.", name)
    name = "fused_shaded_top.png"
    render_mesh(v, f, figs.path(name), view="top", size=size,
                title=f"{ctx.project.name}: fused model, shaded, from above")
    figs.add(sec, f"Fused model{seen}, shaded (no colours: the shape alone), from above the "
             "reference camera.", name)
    ctx.metric("fused_faces", int(len(f)))


def _calibration_figures(ctx, figs: _Figures) -> dict | None:
    if "calibrate" not in ctx.inputs:
        return None
    cal = ctx.inputs["calibrate"]
    for fname, caption in (("reprojection_errors.png", "Calibration: reprojection error per "
                            "view (rejected views marked)."),
                           ("coverage.png", "Calibration: where the board corners fell in each "
                            "image.")):
        if (cal / fname).is_file():
            shutil.copyfile(cal / fname, figs.path(f"calibration_{fname}"))
            figs.add("Calibration", caption, f"calibration_{fname}")
    return _read_json(cal / "views.json")


# ----------------------------------------------------------------------------- writers

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:2em auto;max-width:1180px;
color:#1d232a;background:#fff;padding:0 1em}
h1{font-size:1.7em;margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #d5dde5}
table{border-collapse:collapse;margin:.6em 0;font-size:.93em}
th,td{padding:.28em .7em;border-bottom:1px solid #e3e8ee;text-align:right}
th{background:#f1f4f7}td.l,th.l{text-align:left}
.pass{color:#1b5e20;font-weight:600}.FAIL{color:#b71c1c;font-weight:700}.reported{color:#555}
.verdict{font-size:1.15em;padding:.5em .8em;border-radius:6px;display:inline-block}
.ok{background:#e8f5e9}.bad{background:#ffebee}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #d5dde5;border-radius:4px}
figcaption{color:#444;font-size:.92em}.grid{display:grid;grid-template-columns:1fr 1fr;gap:1em}
pre{background:#f6f8fa;padding:.8em;overflow:auto;font-size:.82em;max-height:30em}
.muted{color:#666;font-size:.9em}
"""


def _table_html(measurements: list) -> str:
    e = html.escape
    rows = ["<table><tr><th class=l>object</th><th class=l>type</th><th class=l>model</th>"
            "<th class=l>quantity</th>"
            "<th>measured</th><th>true</th><th>error</th><th>error %</th><th>tolerance</th>"
            "<th>unit</th><th class=l>result</th><th>points used</th></tr>"]
    for r in measurements:
        for k, q in enumerate(r["quantities"]):
            v = _verdict(q["pass"])
            first = k == 0
            rows.append(
                "<tr>" + (f"<td class=l>{e(r['name'])}</td><td class=l>{e(r['type'])}</td>"
                          f"<td class=l>{e(str(r.get('capture') or ''))}</td>"
                          if first else "<td></td><td></td><td></td>")
                + f"<td class=l>{e(q['quantity'])}</td><td>{_fmt(q['measured'])}</td>"
                f"<td>{_fmt(q['true'])}</td><td>{_fmt(q['error'])}</td>"
                f"<td>{_fmt(q.get('error_pct'), 2)}</td><td>{_fmt(q['tolerance'])}</td>"
                f"<td>{e(q['unit'])}</td><td class='l {v}'>{v}</td>"
                f"<td>{r['points_used'] if first else ''}</td></tr>")
        if r.get("problem"):
            rows.append(f"<tr><td></td><td></td><td></td><td class='l FAIL' colspan=9>"
                        f"{e(r['problem'])}</td></tr>")
    rows.append("</table>")
    return "\n".join(rows)


def _timings_html(lock: dict | None, manifest: dict | None) -> str:
    e = html.escape
    parts = []
    if lock:
        parts.append("<table><tr><th class=l>stage</th><th>seconds</th><th class=l>finished "
                     "(UTC)</th><th class=l>warnings</th></tr>")
        for name, rec in lock.items():
            if not isinstance(rec, dict):
                continue
            warns = "; ".join(rec.get("warnings", []) or [])
            parts.append(f"<tr><td class=l>{e(name)}</td><td>{_fmt(rec.get('seconds'), 2)}</td>"
                         f"<td class=l>{e(str(rec.get('finished', '')))}</td>"
                         f"<td class=l>{e(warns)}</td></tr>")
        parts.append("</table>")
    if manifest:
        parts.append("<p class=muted>Manifest of the previous completed run "
                     "(<code>work/manifest.json</code>):</p>")
        parts.append(f"<pre>{e(json.dumps(manifest, indent=1, default=str))}</pre>")
    return "\n".join(parts) or "<p class=muted>No timings yet (the runner writes them).</p>"


def _write_html(out: Path, project, measurements: list, figs: _Figures, views: dict | None,
                lock, manifest) -> None:
    e = html.escape
    checked = [r["pass"] for r in measurements if r["pass"] is not None]
    failed = [r["name"] for r in measurements if r["pass"] is False]
    if not measurements:
        verdict = "<p class=muted>No objects to check (add an <code>objects:</code> list).</p>"
    elif failed:
        verdict = (f"<p class='verdict bad'>{len(failed)} of {len(checked)} checked objects out "
                   f"of tolerance: {e(', '.join(failed))}</p>")
    else:
        verdict = f"<p class='verdict ok'>All {len(checked)} checked objects within tolerance.</p>"
    body = [f"<h1>{e(project.name)}</h1>",
            f"<p class=muted>{e(str(project.path))}</p>", "<h2>Dimensions</h2>", verdict]
    if measurements:
        body.append(_table_html(measurements))
        body.append("<p class=muted>error = measured − true; a quantity passes when |error| ≤ "
                    "tolerance. Sphere: probing error size (diameter) and form (range of radial "
                    "residuals); ball bar: sphere-spacing error; plane: flatness (range about the "
                    "best-fit plane); range statistics leave out the 0.3 % most extreme points. "
                    "VDI/VDE 2634-style checks, not a certified acceptance test.</p>")
    sections: dict[str, list] = {}
    for sec, cap, rel in figs.items:
        sections.setdefault(sec, []).append((cap, rel))
    for sec, items in sections.items():
        body.append(f"<h2>{e(sec)}</h2><div class=grid>")
        for cap, rel in items:
            body.append(f"<figure><a href='{e(rel)}'><img src='{e(rel)}' alt='{e(cap)}' "
                        f"loading=lazy></a><figcaption>{e(cap)}</figcaption></figure>")
        body.append("</div>")
    if views:
        body.append("<h2>Calibration summary</h2>")
        body.append(f"<pre>{e(json.dumps(views, indent=1, default=str)[:6000])}</pre>")
    body.append("<h2>Stages and manifest</h2>")
    body.append(_timings_html(lock, manifest))
    doc = ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
           f"<title>{e(project.name)} – report</title><style>{_CSS}</style></head><body>"
           + "\n".join(body) + "</body></html>\n")
    atomic_write_text(out / "index.html", doc)


def _write_markdown(out: Path, project, measurements: list, figs: _Figures) -> None:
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
    lines += ["", "Pictures: see index.html (" + str(len(figs.items)) + " figures in img/).", ""]
    atomic_write_text(out / "summary.md", "\n".join(lines))


def run(ctx) -> None:
    from ..io.atomic import atomic_write_json

    out = ctx.out
    figs = _Figures(out)
    measurements = []
    if "measure" in ctx.inputs:
        measurements = _read_json(ctx.inputs["measure"] / "measurements.json") or []
    atomic_write_json(out / "measurements.json", measurements)
    views = _calibration_figures(ctx, figs)
    if "fuse" in ctx.inputs:
        _fused_figures(ctx, figs)
    for cap in ctx.progress([c.name for c in ctx.project.captures], desc="report"):
        _capture_figures(ctx, cap, figs, measurements)
    work = ctx.project.work_dir
    lock = _read_json(work / "lock.json")
    manifest = _read_json(work / "manifest.json")
    _write_html(out, ctx.project, measurements, figs, views, lock, manifest)
    _write_markdown(out, ctx.project, measurements, figs)
    ctx.metric("figures", len(figs.items))


SPEC = StageSpec(
    name="report",
    version="3",
    run=run,
    params=ReportParams,
    inputs=("rectify", "measure?", "mesh?", "match?", "planefill?", "calibrate?", "fuse?"),
    libraries=("numpy", "pyvista", "vtk", "matplotlib"),
    output_root="report",
    description="HTML report: dimension table, mesh renders, rectified pair, disparity, "
                "calibration, timings",
)
