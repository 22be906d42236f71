"""The real Bumblebee2 rig with default settings (projects/bumblebee2), a fast subset: two scenes.

The full eight-scene project takes minutes; here two scenes run from calibration to the mesh,
with nothing set but the files, as a new user would run it. Two, not one: with several
captures the plane fill and the triangulation run in forked worker processes after the match
stage ran numba's threads in the parent, the path of every multi-capture project (a parallel
kernel in those workers aborts them; it once broke every such project while the one-capture
demo passed).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

SCENE = "chair01"  # furniture in a room: near objects, a wall and a floor, a far background
OTHER = "chair02"  # the second capture: the stages' worker processes take one each


@pytest.fixture(scope="module")
def chair_run(shared_data, repo, tmp_path_factory):
    scenes = shared_data / "boofcv_bumblebee2" / "scenes"
    proj = tmp_path_factory.mktemp("bumblebee2") / "project.yaml"
    proj.write_text(
        "schema_version: 1\nname: chair\n"
        f"calibration: {repo / 'calib' / 'bumblebee2'}\n"
        "captures:\n" + "".join(
            f"  - {{name: {c}, left: {scenes / (c + '_left.jpg')}, "
            f"right: {scenes / (c + '_right.jpg')}}}\n" for c in (SCENE, OTHER)))
    r = subprocess.run([sys.executable, "-m", "workflow", "run", str(proj), "--until", "mesh"],
                       capture_output=True, text=True, cwd=repo)
    return proj.parent / "work", r


@pytest.mark.data
@pytest.mark.slow
def test_defaults_run_to_a_mesh_inside_the_automatic_range(chair_run):
    from workflow.io.mesh_io import read_ply
    from workflow.io.rectified import read_geometry

    work, r = chair_run
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rng = json.loads((work / "match" / SCENE / "search_range.json").read_text())
    assert rng["source"] == "automatic" and rng["matches"] >= 30
    g = read_geometry(work / "rectify" / SCENE / "stereo.yaml")
    verts, faces, _, _ = read_ply(work / "mesh" / SCENE / "mesh.ply")
    assert len(faces) > 10_000  # a scene of 640x480 px is not a handful of fragments
    z = verts[:, 2]
    d = g.f_px * g.baseline_mm / z - g.doffs_px  # each vertex's disparity (rectified frame)
    inside = (d >= rng["d_min"] - 0.5) & (d <= rng["d_max"] + 0.5)  # half a pixel: rounding
    # the acceptance bound: >= 95 % of the mesh inside the automatic depth range
    assert inside.mean() >= 0.95, inside.mean()
    assert np.isfinite(verts).all()


@pytest.mark.data
@pytest.mark.slow
def test_every_capture_of_a_multi_capture_run_gets_its_mesh(chair_run):
    from workflow.io.mesh_io import read_ply

    work, r = chair_run
    assert r.returncode == 0, r.stderr
    for cap in (SCENE, OTHER):
        _, faces, _, _ = read_ply(work / "mesh" / cap / "mesh.ply")
        assert len(faces) > 10_000, cap   # as above: not a handful of fragments
