"""The objects: schema of project.yaml (workflow/objects.py)."""

import pytest

from workflow.core.errors import ConfigError
from workflow.stages.objects import BoxSpec, Region, parse_objects, tolerance_for

BOX = {"name": "crate", "type": "box", "edges_mm": [200, 150, 100],
       "region": {"box_px": [10, 20, 300, 400]}}


def test_valid_list_gives_typed_specs():
    objs = parse_objects([BOX, {"name": "ball", "type": "sphere", "diameter_mm": 50.8,
                                "region": {"box_mm": [[-1, -2, 3], [4, 5, 6]]}},
                          {"name": "tip", "type": "distance", "points_px": [[1, 2], [3, 4]],
                           "distance_mm": 10}],
                         path="p.yaml", lines={"objects[0]": 12})
    assert [o.name for o in objs] == ["crate", "ball", "tip"]
    assert isinstance(objs[0].spec, BoxSpec) and objs[0].spec.edges_mm == (200.0, 150.0, 100.0)
    assert objs[0].spec.region == Region("box_px", (10.0, 20.0, 300.0, 400.0))
    assert objs[0].line == 12
    assert objs[1].spec.region.values == ((-1.0, -2.0, 3.0), (4.0, 5.0, 6.0))
    assert objs[2].spec.region is None and objs[2].spec.points_px == ((1.0, 2.0), (3.0, 4.0))
    assert parse_objects(None, path="p.yaml") == ()


@pytest.mark.parametrize("change, expect", [
    ({"type": "boxx"}, "did you mean 'box'"),
    ({"edges_mm": [1, 2]}, "must have 3 elements"),
    ({"edge_mm": [1, 2, 3]}, "did you mean 'edges_mm'"),
    ({"region": None}, "needs a region"),
    ({"region": {"box_px": [5, 5, 1, 1]}}, "u1 > u0"),
    ({"region": {"polygon_px": [[0, 0], [1, 1]]}}, "at least 3"),
    ({"region": {"box_mm": [[0, 0, 9], [1, 1, 1]]}}, "each max > min"),
    ({"region": {"sphere": 1}}, "one of box_mm"),
    ({"tolerance_mm": -1}, "must be >= 0"),
    ({"name": ""}, "needs a name"),
])
def test_bad_entries_name_line_and_key(change, expect):
    raw = {**BOX, **change}
    with pytest.raises(ConfigError) as err:
        parse_objects([raw], path="proj.yaml", lines={"objects[0]": 7})
    msg = str(err.value)
    assert expect in msg and msg.startswith("proj.yaml:7: objects[0]") and "\n" not in msg


def test_missing_required_and_duplicates():
    with pytest.raises(ConfigError, match="a sphere needs 'diameter_mm'"):
        parse_objects([{"name": "s", "type": "sphere", "region": {"box_px": [0, 0, 1, 1]}}],
                      path="p.yaml")
    with pytest.raises(ConfigError, match="duplicate object name"):
        parse_objects([BOX, BOX], path="p.yaml")
    with pytest.raises(ConfigError, match="must be a list"):
        parse_objects({"a": 1}, path="p.yaml")


def test_tolerance_is_larger_of_mm_and_percent():
    spec = BoxSpec(edges_mm=(200, 150, 100), tolerance_mm=0.5, tolerance_pct=0.5)
    assert tolerance_for(spec, 200.0) == pytest.approx(1.0)   # 0.5 % of 200 mm > 0.5 mm
    assert tolerance_for(spec, 50.0) == pytest.approx(0.5)    # 0.5 mm > 0.5 % of 50 mm
    assert tolerance_for(BoxSpec(tolerance_mm=None, tolerance_pct=None), 10.0) is None
