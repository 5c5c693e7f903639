import pytest

from bladevib_ros.io.points import PointsError, check_inside, dump_points, parse_points

DOC = {"measure_axis": "x", "reference_length_mm": 800.0, "points": [
    {"id": "P1", "role": "blade", "x": 412.3, "y": 120.5, "size": 32},
    {"id": "P2", "role": "blade", "x": 410.0, "y": 180.0, "size": [24, 40]},
    {"id": "F1", "role": "fixed", "x": 100.0, "y": 300.0, "size": 48},
    {"id": "F2", "role": "fixed", "x": 100.0, "y": 420.0, "size": 48}]}


def test_parse_interface_example():
    cfg = parse_points(DOC)
    assert cfg.ids == ["P1", "P2", "F1", "F2"]
    assert [p.id for p in cfg.blade] == ["P1", "P2"] and [p.id for p in cfg.fixed] == ["F1", "F2"]
    assert (cfg.points[1].width_px, cfg.points[1].height_px) == (24, 40)
    assert parse_points(__import__("yaml").safe_load(dump_points(cfg))) == cfg


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["points"].append(dict(d["points"][0])), "duplicate point id"),
    (lambda d: d.update(measure_axis="z"), "measure_axis"),
    (lambda d: d["points"][0].update(x="nan"), "finite"),
    (lambda d: d.update(points=[p for p in d["points"] if p["role"] == "fixed"]), "blade points"),
    (lambda d: d["points"].pop(), "two fixed points"),
])
def test_bad_points_are_rejected_with_reason(mutate, message):
    import copy
    doc = copy.deepcopy(DOC)
    mutate(doc)
    with pytest.raises(PointsError, match=message):
        parse_points(doc)


def test_point_outside_image():
    cfg = parse_points(DOC)
    check_inside(cfg, 640, 480)
    with pytest.raises(PointsError, match="outside"):
        check_inside(cfg, 420, 400)
