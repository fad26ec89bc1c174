"""Presets as data: loading, overrides, immutability and one-line validation errors."""

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

import pkmerror as pe
from pkmerror.errors_base import PresetError


def _preset_text(name="2pru-1prs"):
    return (resources.files("pkmerror") / "presets" / f"{name}.toml").read_text()


def test_builtin_presets_load():
    assert {"2pru-1prs", "3prs"} <= set(pe.presets())
    head = pe.load_mechanism("2pru-1prs")
    assert (head.ra, head.rb, head.a, head.stroke) == (300.0, 150.0, 400.0, (0.0, 300.0))
    assert head.limits_rad["revolute"] == pytest.approx(math.radians(45))
    # spec README: z_home = 520.81 mm, all actuators at mid-stroke
    assert head.z_home == pytest.approx(150.0 + math.sqrt(400.0**2 - 150.0**2), abs=1e-9)
    np.testing.assert_allclose(head.limbs[0].base_point, [300, 0, 0])
    np.testing.assert_allclose(head.limbs[1].base_point, [-300, 0, 0], atol=1e-12)
    np.testing.assert_allclose(head.limbs[2].base_point, [0, 300, 0], atol=1e-12)
    np.testing.assert_allclose(head.limbs[2].platform_point, [0, 150, 0], atol=1e-12)
    assert [limb.joints for limb in head.limbs] == ["PRU", "PRU", "PRS"]


def test_overrides_are_validated_and_applied():
    head = pe.load_mechanism("2pru-1prs", ra=320.0, rb=140.0, a=420.0)
    assert (head.ra, head.rb, head.a) == (320.0, 140.0, 420.0)
    np.testing.assert_allclose(head.limbs[0].base_point, [320, 0, 0])
    assert head.z_home == pytest.approx(150 + math.sqrt(420**2 - 180**2))
    head = pe.load_mechanism("2pru-1prs", **{"limits.revolute": 30.0, "tolerances.position": 0.01})
    assert head.limits_rad["revolute"] == pytest.approx(math.radians(30))
    assert head.tolerances.position_mm == 0.01
    with pytest.raises(PresetError, match="override nonsense"):
        pe.load_mechanism("2pru-1prs", nonsense=1.0)


def test_mechanism_is_immutable(head):
    with pytest.raises(Exception):
        head.ra = 1.0
    with pytest.raises(ValueError):
        head.limbs[0].base_point[0] = 1.0


def test_load_from_path(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(_preset_text().replace("a = 400.0", "a = 410.0"))
    assert pe.load_mechanism(path).a == 410.0
    bad = tmp_path / "mine.py"
    bad.write_text("print('never run')")
    with pytest.raises(PresetError, match="TOML"):
        pe.load_mechanism(bad)


BAD = [
    ("a = 400.0", "a = -400.0", "geometry.a"),
    ("a = 400.0", "a = 100.0", "geometry.a"),          # too short to reach
    ("a = 400.0", "a = nan", "geometry.a"),
    ("rb = 150.0", "rb = 0.0", "geometry.rb"),
    ("ra = 300.0", 'ra = "300"', "geometry.ra"),
    ('joints = "PRS"', 'joints = "PRP"', "joints"),
    ('length = "mm"', 'length = "inch"', "units.length"),
    ('angle = "deg"', 'angle = "grad"', "units.angle"),
    ("stroke = [0.0, 300.0]", "stroke = [300.0, 0.0]", "geometry.stroke"),
    ("revolute = 45.0", "revolute = -1.0", "limits.revolute"),
    ("position = 0.02", "position = -0.02", "tolerances.position"),
    ('1 = ["C1", "F2", "F3"]', '1 = ["C1", "C2", "F3"]', "models.1"),   # singular selection
    ('1 = ["C1", "F2", "F3"]', '1 = ["C9"]', "models.1"),
    ("revolute_axis = [1.0, 0.0, 0.0]", "revolute_axis = [0.0, 0.0, 1.0]", "revolute_axis"),
]


@pytest.mark.parametrize("old,new,field", BAD)
def test_bad_presets_give_one_line_naming_the_field(tmp_path, old, new, field):
    text = _preset_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(PresetError) as info:
        pe.load_mechanism(path)
    message = str(info.value)
    assert field in message and "\n" not in message


def test_missing_key_is_named(tmp_path):
    data = tomllib.loads(_preset_text())
    text = _preset_text().replace("rb = 150.0", "")
    path = tmp_path / "missing.toml"
    path.write_text(text)
    with pytest.raises(PresetError, match="geometry.rb: missing"):
        pe.load_mechanism(path)
    assert "geometry" in data


def test_tolerance_file(tmp_path, head):
    from pkmerror.tolerances_io import load_tolerances

    path = tmp_path / "tol.toml"
    path.write_text("[tolerances]\nposition = 0.01\n[tolerances.errors]\ndx_1_0 = 0.005\nda_3_5 = 10.0\n")
    tol = load_tolerances(path, head)
    assert tol.of("dx_1_0") == 0.005 and tol.of("dy_1_0") == 0.01
    assert tol.of("da_3_5") == pytest.approx(10.0 / 3600 * math.pi / 180)
    assert tol.of("db_1_0") == head.tolerances.orientation_rad
    path.write_text("[tolerances.errors]\nbogus_1_0 = 0.1\n")
    with pytest.raises(PresetError, match="bogus_1_0"):
        load_tolerances(path, head)
    path.write_text("[tolerances]\nposition = -1\n")
    with pytest.raises(PresetError, match="tolerances.position"):
        load_tolerances(path, head)


def test_tolerance_file_refines_the_head(tmp_path):
    from pkmerror.tolerances_io import load_tolerances

    head = pe.load_mechanism("2pru-1prs", **{"tolerances.errors": {"dx_1_0": 0.004}})
    path = tmp_path / "tol.toml"
    path.write_text("[tolerances.errors]\ndy_2_0 = 0.003\ndth_1_U1 = 30.0\n")
    tol = load_tolerances(path, head)
    assert tol.of("dx_1_0") == 0.004 and tol.of("dy_2_0") == 0.003
    assert tol.of("dth_1_U1") == pytest.approx(30.0 / 3600 * math.pi / 180)
