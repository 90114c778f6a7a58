"""TOML run files: structure, types, syntax errors with line and column, and the bad-input cases."""

import pytest

from warpdem.cli.config import ConfigError, load_run_config, parse_run_config
from warpdem.errors import ParameterError, WarpDEMError
from warpdem.scenes.params import ParamSet, ParamSpec, contact_specs

GOOD = """
scene = "metering"
preset = "tiny"
device = "cuda:0"
seed = 3
out = "runs/centre"

[params]
grooves = 7
shaft_speed_rpm = 28
material = "PC"

[pair.fertilizer.PA]
restitution = 0.422
rolling_friction = 0.156
"""


def scene() -> ParamSet:
    return ParamSet(
        "metering",
        [
            ParamSpec("grooves", 6, kind="int", lo=3, hi=12, help="number of grooves Z"),
            ParamSpec("shaft_speed_rpm", 35.0, "rpm", lo=0.0, lo_open=True, help="shaft speed n"),
            ParamSpec("inscribed_diameter_mm", 38.0, "mm", lo=20.0, hi=70.0, help="D"),
            *contact_specs(("PA", "PC", "PLA"), "PA", 0.42, 0.28, 0.16),
        ],
        materials=("fertilizer", "PA", "PC", "PLA"),
    )


def test_good_file_round_trip(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(GOOD)
    cfg = load_run_config(path)
    assert (cfg.scene, cfg.preset, cfg.device, cfg.seed, cfg.out) == ("metering", "tiny", "cuda:0", 3, "runs/centre")
    assert cfg.path == path
    r = cfg.resolve(scene(), sets=["grooves=5"])
    assert r["grooves"] == 5  # --set wins over the file
    assert r["shaft_speed_rpm"] == 28.0 and isinstance(r["shaft_speed_rpm"], float)
    assert r["material"] == "PC"
    assert r.pair("PA", "fertilizer", "restitution") == 0.422
    assert r.pair("fertilizer", "PA", "rolling_friction") == 0.156


def test_dotted_pair_key_inside_params():
    cfg = parse_run_config('[params]\npair.fertilizer.PLA.sliding_friction = 0.173\n', "run.toml")
    assert cfg.resolve(scene()).pair("PLA", "fertilizer", "sliding_friction") == 0.173


def test_syntax_error_names_file_line_and_column():
    text = 'scene = "metering"\n[params]\ngrooves = = 6\n'
    with pytest.raises(ConfigError) as info:
        parse_run_config(text, "run.toml")
    msg = str(info.value)
    assert msg.startswith("run.toml, line 3, column 11: TOML syntax error")
    assert "grooves = = 6" in msg
    caret_line = msg.splitlines()[-1]
    assert caret_line.index("^") == 4 + 10  # four spaces of indent, then column 11


def test_syntax_error_is_a_user_error():
    assert issubclass(ConfigError, WarpDEMError)


# Bad input: (file text, scene --set strings, fragment that the one message must contain).
BAD_CASES = [
    # 1. TOML syntax: unclosed table header
    ('scene = "m"\n[params\n', (), "line 2, column 8: TOML syntax error: Expected ']'"),
    # 2. TOML syntax: unterminated string
    ('scene = "metering\n', (), "line 1, column 18: TOML syntax error"),
    # 3. TOML syntax: duplicate key
    ('[params]\ngrooves = 6\ngrooves = 7\n', (), "line 3"),
    # 4. unknown top-level key with a close name
    ('scen = "metering"\n', (), "'scen' is invalid: accepted a top-level key: scene, preset"),
    # 5. a scene parameter at top level instead of in [params]
    ('grooves = 6\n', (), "scene parameters go in the [params] table"),
    # 6. wrong type of scene
    ('scene = 3\n', (), "run.toml: scene = 3 is invalid: accepted a scene name (string) (got a TOML integer)"),
    # 7. preset misspelled
    ('preset = "smal"\n', (), "did you mean 'small'?"),
    # 8. device not a device
    ('device = "gpu"\n', (), "device = 'gpu' is invalid: accepted 'cpu', 'cuda' or 'cuda:N'"),
    # 9. seed negative
    ('seed = -1\n', (), "seed = -1 is invalid: accepted a non-negative integer"),
    # 10. seed float
    ('seed = 1.5\n', (), "(got a TOML float)"),
    # 11. params not a table
    ('params = 3\n', (), "accepted a table [params]"),
    # 12. unknown parameter, did you mean
    ('[params]\ngroves = 6\n', (), "run.toml: parameter = 'groves' is invalid"),
    # 13. non-integral groove count
    ('[params]\ngrooves = 6.5\n', (), "run.toml: grooves = 6.5 is invalid: accepted an integer in [3, 12] (not an integer)"),
    # 14. groove count given as a string in TOML is refused only if not a number; a bool is refused
    ('[params]\ngrooves = true\n', (), "grooves = True is invalid"),
    # 15. a unit inside the value
    ('[params]\ninscribed_diameter_mm = "38 mm"\n', (), "give a plain number"),
    # 16. metres for millimetres
    ('[params]\ninscribed_diameter_mm = 0.038\n', (), "was it given in metres?"),
    # 17. an array where a number is expected
    ('[params]\nshaft_speed_rpm = [35, 45]\n', (), "shaft_speed_rpm = [35, 45] is invalid: accepted a number in (0, inf) rpm"),
    # 18. restitution out of range in a pair table
    ('[pair.fertilizer.PA]\nrestitution = 1.5\n', (), "run.toml: pair.fertilizer.PA.restitution = 1.5 is invalid: accepted a number in (0, 1]"),
    # 19. unknown material in a pair table
    ('[pair.fertilizer.steel]\nrestitution = 0.5\n', (), "accepted a material of scene 'metering'"),
    # 20. unknown pair property
    ('[pair.fertilizer.PA]\nrolling = 0.1\n', (), "accepted a pair property"),
    # 21. pair table one level short
    ('[pair.fertilizer]\nrestitution = 0.5\n', (), "pair.<material a>.<material b>.<property>"),
    # 22. material not a choice
    ('[params]\nmaterial = "glass"\n', (), "material = 'glass' is invalid: accepted one of 'PA', 'PC', 'PLA'"),
    # 23. --set after a good file, out of range; not blamed on the file
    ('[params]\ngrooves = 6\n', ("grooves=2",), "grooves = '2' is invalid: accepted an integer in [3, 12]"),
    # 24. a date where a number is expected
    ('[params]\nshaft_speed_rpm = 2024-01-01\n', (), "shaft_speed_rpm = datetime.date(2024, 1, 1) is invalid"),
]


@pytest.mark.parametrize("text, sets, fragment", BAD_CASES, ids=[f"case{i + 1}" for i in range(len(BAD_CASES))])
def test_bad_input_message(text, sets, fragment):
    with pytest.raises(WarpDEMError) as info:
        parse_run_config(text, "run.toml").resolve(scene(), sets)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value) or isinstance(info.value, ConfigError)


def test_file_level_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_run_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_run_config(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('scene = "d\xe9p\xf4t"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_run_config(bad)


def test_file_errors_name_the_file(tmp_path):
    path = tmp_path / "centre.toml"
    path.write_text("[params]\ngrooves = 20\n")
    with pytest.raises(ParameterError) as info:
        load_run_config(path).resolve(scene())
    assert info.value.field == "centre.toml: grooves"
    assert str(info.value).startswith("centre.toml: grooves = 20 is invalid")
