"""Scene parameters: conversion, range checks, pair keys, did-you-mean, the --list-params table."""

import pytest

from warpdem.errors import ParameterError
from warpdem.scenes.params import (
    PAIR_PROPERTY_SPECS,
    ParamSet,
    ParamSpec,
    contact_specs,
    did_you_mean,
    pair_key,
    parse_assignment,
    register_params,
    scene_params,
    time_step_spec,
)

MATERIALS = ("fertilizer", "PA", "PC", "PLA")


def metering_like() -> ParamSet:
    return ParamSet(
        "metering_test",
        [
            ParamSpec("inscribed_diameter_mm", 38.0, "mm", lo=20.0, hi=70.0, help="inscribed-circle diameter D"),
            ParamSpec("grooves", 6, "", kind="int", lo=3, hi=12, help="number of grooves Z"),
            ParamSpec("lead_angle_deg", 65.0, "deg", lo=0.0, hi=90.0, hi_open=True, help="lead angle"),
            ParamSpec("shaft_speed_rpm", 35.0, "rpm", lo=0.0, lo_open=True, help="shaft speed n"),
            ParamSpec("render", True, kind="bool", help="write renders"),
            ParamSpec("label", "run", kind="str", help="a label"),
            *contact_specs(("PA", "PC", "PLA"), "PA", 0.422, 0.276, 0.156),
            time_step_spec(),
        ],
        materials=MATERIALS,
    )


def error_of(ps, *sets, values=None) -> ParameterError:
    with pytest.raises(ParameterError) as info:
        ps.resolve(values, sets)
    return info.value


def test_defaults_and_conversion_from_strings():
    r = metering_like().resolve(sets=["grooves=7", "inscribed_diameter_mm=37", "render=no", "material=pla",
                                      "dt=2e-6", "label=centre point"])
    assert r["grooves"] == 7 and isinstance(r["grooves"], int)
    assert r["inscribed_diameter_mm"] == 37.0 and isinstance(r["inscribed_diameter_mm"], float)
    assert r["render"] is False
    assert r["material"] == "PLA"  # case folded onto the declared choice
    assert r["dt"] == pytest.approx(2e-6)
    assert r["label"] == "centre point"
    assert r["lead_angle_deg"] == 65.0  # default kept


def test_integral_float_is_accepted_for_int():
    assert metering_like().resolve({"grooves": 7.0})["grooves"] == 7


def test_set_overrides_dict():
    r = metering_like().resolve({"grooves": 5}, ["grooves=7"])
    assert r["grooves"] == 7


def test_non_integral_groove_count_refused():
    err = error_of(metering_like(), "grooves=6.5")
    assert err.field == "grooves" and err.value == "6.5"
    assert "an integer in [3, 12]" in str(err)


def test_bool_is_not_a_number():
    err = error_of(metering_like(), values={"grooves": True})
    assert err.field == "grooves"


def test_open_and_closed_bounds():
    ps = metering_like()
    assert ps.resolve(sets=["lead_angle_deg=0"])["lead_angle_deg"] == 0.0  # closed end
    err = error_of(ps, "lead_angle_deg=90")  # open end
    assert "[0, 90)" in str(err)
    err = error_of(ps, "shaft_speed_rpm=0")
    assert "(0, inf) rpm" in str(err)


def test_unknown_key_did_you_mean():
    err = error_of(metering_like(), "groves=6")
    assert err.field == "parameter" and err.value == "groves"
    assert "did you mean 'grooves'?" in str(err)


def test_unit_typed_in_value_is_explained():
    err = error_of(metering_like(), "inscribed_diameter_mm=38 mm")
    assert "give a plain number" in str(err) and "(mm)" in str(err)


def test_metres_for_millimetres_is_explained():
    err = error_of(metering_like(), "inscribed_diameter_mm=0.038")
    assert "given in metres" in str(err)


def test_radians_for_degrees_is_explained():
    ps = ParamSet("t", [ParamSpec("lead_angle_deg", 65.0, "deg", lo=45.0, hi=80.0)])
    err = error_of(ps, "lead_angle_deg=1.13")  # 1.13 rad = 64.7 deg lies in the range
    assert "given in radians" in str(err)
    err = error_of(ps, "lead_angle_deg=10")  # 10 rad is not in the range either: no hint
    assert "radians" not in str(err)


def test_nan_and_inf_refused():
    ps = metering_like()
    assert "finite" in str(error_of(ps, "shaft_speed_rpm=inf"))
    assert error_of(ps, "shaft_speed_rpm=nan").field == "shaft_speed_rpm"


def test_choice_did_you_mean():
    err = error_of(metering_like(), "material=PCC")
    assert "one of 'PA', 'PC', 'PLA'" in str(err) and "did you mean" in str(err)


def test_bool_words():
    ps = metering_like()
    assert ps.resolve(sets=["render=on"])["render"] is True
    assert "true or false" in str(error_of(ps, "render=maybe"))


def test_str_kind_refuses_numbers_from_toml():
    assert error_of(metering_like(), values={"label": 3}).field == "label"


def test_pair_keys_unordered_and_checked():
    ps = metering_like()
    r = ps.resolve({"pair.fertilizer.PA.restitution": 0.5}, ["pair.PA.fertilizer.rolling_friction=0.2"])
    assert r.pair("PA", "fertilizer", "restitution") == 0.5
    assert r.pair("fertilizer", "PA", "rolling_friction") == 0.2
    assert r.pair("fertilizer", "PC", "restitution", default=-1) == -1
    assert r.as_dict()["pair.PA.fertilizer.restitution"] == 0.5
    assert pair_key("b", "a") == pair_key("a", "b") == ("a", "b")


@pytest.mark.parametrize(
    "assignment, fragment",
    [
        ("pair.fertilizer.PA.restitution=0", "(0, 1]"),  # e = 0 excluded
        ("pair.fertilizer.PA.restitution=1.2", "(0, 1]"),
        ("pair.fertilizer.PA.sliding_friction=-0.1", "[0, inf)"),
        ("pair.fertilizer.PA.rolling_friction=-1", "[0, inf)"),
        ("pair.fertilizer.PA.cohesion_energy_density=-5", "[0, inf) J/m^3"),
        ("pair.fertilizer.PA.restitutio=0.3", "did you mean 'restitution'?"),
        ("pair.fertilizer.steel.restitution=0.3", "fertilizer, PA, PC, PLA"),
        ("pair.fertiliser.PA.restitution=0.3", "did you mean 'fertilizer'?"),
        ("pair.fertilizer.restitution=0.3", "pair.<material a>.<material b>.<property>"),
    ],
)
def test_pair_key_errors(assignment, fragment):
    err = error_of(metering_like(), assignment)
    assert fragment in str(err)
    assert "pair." in err.field or err.field == "parameter"


def test_pair_keys_any_identifier_when_materials_open():
    ps = ParamSet("open", [], materials=None)
    assert ps.resolve(sets=["pair.a.b.restitution=0.3"]).pair("a", "b", "restitution") == 0.3
    assert "material name" in str(error_of(ps, "pair.a-1.b.restitution=0.3"))
    closed = ParamSet("closed", [], materials=())
    assert "no pair keys" in str(error_of(closed, "pair.a.b.restitution=0.3"))


def test_assignment_syntax():
    assert parse_assignment(" grooves = 6 ") == ("grooves", "6")
    assert parse_assignment("label=a=b") == ("label", "a=b")
    with pytest.raises(ParameterError, match="key=value"):
        parse_assignment("grooves")
    with pytest.raises(ParameterError, match="non-empty key"):
        parse_assignment("=6")


def test_declaration_errors_are_programming_errors():
    with pytest.raises(ValueError):
        ParamSpec("x", 1.0, kind="complex")
    with pytest.raises(ValueError):
        ParamSpec("x", "a", kind="choice")
    with pytest.raises(ParameterError):  # a default outside its own range
        ParamSpec("x", 5.0, lo=0.0, hi=1.0)
    with pytest.raises(ValueError):
        ParamSet("dup", [ParamSpec("x", 1.0), ParamSpec("x", 2.0)])


def test_format_table_lists_every_parameter():
    table = metering_like().format_table()
    lines = table.splitlines()
    assert lines[0].split()[:4] == ["name", "default", "unit", "accepted"]
    row = next(line for line in lines if line.startswith("grooves "))
    assert "6" in row and "an integer in [3, 12]" in row and "number of grooves Z" in row
    row = next(line for line in lines if line.startswith("inscribed_diameter_mm"))
    assert " mm " in row and "[20, 70]" in row
    assert any(line.startswith("dt ") and "auto" in line for line in lines)
    for prop in PAIR_PROPERTY_SPECS:
        assert f"pair.<a>.<b>.{prop}" in table
    assert "fertilizer, PA, PC, PLA" in table


def test_registry():
    ps = register_params(ParamSet("registry_probe", [ParamSpec("x", 1.0)]))
    assert scene_params("registry_probe") is ps
    with pytest.raises(ParameterError, match="did you mean 'registry_probe'"):
        scene_params("registry_prob")


def test_did_you_mean_case_slip():
    assert did_you_mean("pa", ["PA", "PC"]) == "did you mean 'PA'?"
    assert did_you_mean("zzz", ["PA"]) == ""


def test_pair_properties_match_the_material_table():
    from warpdem.engine.materials import PAIR_PROPERTIES

    assert tuple(PAIR_PROPERTY_SPECS) == PAIR_PROPERTIES
