"""crest.toml kind tendon-tracker: parsing to SI and one-line errors naming the field."""

import math

import pytest

from crest.schemas import CrestInputError, parse_config

BASE = {
    "contract": 1,
    "dataset": {"kind": "tendon-tracker", "name": "t"},
    "robot": {
        "length_mm": 400.0,
        "backbone_diameter_mm": 1.4,
        "youngs_modulus_gpa": 207.0,
        "shear_modulus_gpa": 79.0,
        "linear_density_kg_per_m": 0.144,
        "gravity_m_per_s2": [0.0, -9.81, 0.0],
        "disks_mm": [44.4, 88.9, 133.3, 177.8, 222.2, 266.7, 311.1, 355.6, 400.0],
        "tendons": [{"name": "t1", "offset_mm": 7.0, "angle_deg": 90.0, "end_mm": 400.0}],
    },
}


def _with(**robot):
    import copy

    d = copy.deepcopy(BASE)
    d["robot"].update(robot)
    return d


def test_contract_example_parses_to_si():
    cfg = parse_config(BASE)
    rc = cfg.robot
    assert cfg.kind == "tendon-tracker"
    assert rc.length == pytest.approx(0.4) and rc.diameter == pytest.approx(1.4e-3)
    assert rc.disks[0] == pytest.approx(0.0444) and len(rc.disks) == 9
    t = rc.tendons[0]
    assert t.offset == pytest.approx(7e-3) and t.angle == pytest.approx(math.pi / 2) and t.end == pytest.approx(0.4)
    robot = rc.robot()
    assert robot.r[0] == pytest.approx([0.0, 7e-3, 0.0], abs=1e-15)
    assert cfg.estimate.solver == "ekf" and cfg.estimate.n_loads == 1
    assert cfg.rod.E == pytest.approx(207e9)


def test_density_is_optional():
    d = _with()
    del d["robot"]["linear_density_kg_per_m"]
    assert parse_config(d).robot.linear_density is None


@pytest.mark.parametrize(
    "change, field",
    [
        ({"disks_mm": [44.4, 30.0]}, "disks_mm[1]"),
        ({"disks_mm": [44.4, 500.0]}, "disks_mm[1]"),
        ({"tendons": [{"name": "t1", "offset_mm": 7.0, "end_mm": 250.0}]}, "end_mm"),
        ({"tendons": [{"name": "t1", "offset_mm": 7.0}, {"name": "t1", "offset_mm": 7.0}]}, "name"),
        ({"tendons": [{"name": "t1", "offset_mm": -7.0}]}, "offset_mm"),
        ({"backbone_diameter_mm": 500.0}, "backbone_diameter_mm"),
        ({"gravity_m_per_s2": [0.0, -9.81]}, "gravity_m_per_s2"),
    ],
)
def test_bad_robot_names_field(change, field):
    with pytest.raises(CrestInputError) as e:
        parse_config(_with(**change), "crest.toml")
    msg = str(e.value)
    assert "crest.toml" in msg and field in msg and "\n" not in msg


def test_unknown_solver():
    d = _with()
    d["estimate"] = {"solver": "newton"}
    with pytest.raises(CrestInputError, match="solver"):
        parse_config(d)
