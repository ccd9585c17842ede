"""Configuration errors: every bad value is refused with one line naming key, value and rule."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from mobets.core.config import DEFAULT_CONFIG, ConfigError, MobetsConfig, load_config, parse_config
from mobets.core.schema import N_JOINTS, per_joint
from mobets.core.scenario import load_scenario, parse_scenario, scenario_path
from mobets.core.overrides import apply_overrides, parse_value

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SOURCE = str(DEFAULT_CONFIG)

with DEFAULT_CONFIG.open("rb") as _f:
    _SHIPPED = tomllib.load(_f)


@pytest.fixture()
def data() -> dict:
    # A fresh copy per test: tests mutate it to build one bad configuration each.
    return copy.deepcopy(_SHIPPED)


def error_lines(*overrides: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(overrides=overrides)
    return str(info.value).splitlines()


def single_error(*overrides: str) -> str:
    lines = error_lines(*overrides)
    assert len(lines) == 1, f"expected one line for one bad value, got {lines}"
    # Every line says where the bad value came from: the `--set` that put it there (a user
    # who typed it looks there, not in the file), or the file for a rule across keys.
    assert lines[0].startswith(("--set: ", f"{SOURCE} with --set ")), lines[0]
    return lines[0]


def parse_error(data: dict, source: str = "config") -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(data, source)
    return str(info.value)


# --- the shipped files are valid -----------------------------------------------------------


def test_shipped_config_loads_and_broadcasts_scalar_gains():
    cfg = load_config()
    assert cfg.controller.sigma1 == 2.0
    assert cfg.loop.rate_hz == 250.0
    # The paper gives each gain once; the schema turns it into diag(k, ..., k).
    assert cfg.controller.k3 == (36.0,) * N_JOINTS
    assert cfg.controller.k4 == (215.0,) * N_JOINTS


@pytest.mark.parametrize("path", sorted(DEFAULT_CONFIG.parent.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_configuration_finds_its_scenario(path):
    """A file `--config` takes names its scenario relative to itself (a tuned file written
    elsewhere and copied into configs/ once named one two directories up from nowhere)."""
    cfg = load_config(path)
    assert load_scenario(scenario_path(cfg, path)) is not None


def test_parse_config_accepts_the_shipped_dict(data):
    assert parse_config(data).eso.w0 == 5.0


# --- the paper's constraints -----------------------------------------------------------------


@pytest.mark.parametrize("gain", ["k1", "k2", "k3", "k4"])
@pytest.mark.parametrize("value", ["0", "-1", "-0.5"])
def test_scalar_gain_not_positive_is_refused(gain, value):
    line = single_error(f"controller.{gain}={value}")
    assert f"controller.{gain} = {value}:" in line
    assert "must be > 0 on every joint" in line


@pytest.mark.parametrize("gain", ["k1", "k2", "k3", "k4"])
def test_gain_not_positive_on_one_joint_is_refused(gain):
    line = single_error(f"controller.{gain}=[1.0, 1.0, 0.0, 1.0, 1.0]")
    assert f"controller.{gain} = [1.0, 1.0, 0.0, 1.0, 1.0]:" in line
    assert "must be > 0 on every joint" in line


def test_gain_given_per_joint_is_kept_per_joint():
    cfg = load_config(overrides=("controller.k4=[1, 2, 3, 4, 5]",))
    assert cfg.controller.k4 == (1.0, 2.0, 3.0, 4.0, 5.0)


@pytest.mark.parametrize("value", ["1", "1.0", "2", "2.5", "0.5"])
def test_sigma2_outside_open_interval_1_2_is_refused(value):
    # sigma1 = 3 keeps sigma1 > sigma2 true, so only the interval rule can fire.
    line = single_error("controller.sigma1=3.0", f"controller.sigma2={value}")
    assert f"controller.sigma2 = {value}:" in line
    assert "1 < sigma2 < 2" in line


@pytest.mark.parametrize("sigma1", ["1.5", "1.6666666666666667", "-2"])
def test_sigma1_not_above_sigma2_is_refused(sigma1):
    line = single_error(f"controller.sigma1={sigma1}")
    assert "controller" in line
    assert f"sigma1 = {sigma1}" in line
    assert "must be greater than sigma2 = 1.6666666666666667" in line


def test_sigma_pair_just_inside_the_rules_is_accepted():
    cfg = load_config(overrides=("controller.sigma1=1.95", "controller.sigma2=1.9"))
    assert (cfg.controller.sigma1, cfg.controller.sigma2) == (1.95, 1.9)


@pytest.mark.parametrize("value", ["0", "-5.0"])
def test_w0_not_positive_is_refused(value):
    line = single_error(f"eso.w0={value}")
    assert f"eso.w0 = {value}:" in line
    assert "greater than 0" in line


@pytest.mark.parametrize("alpha", ["alpha1", "alpha2"])
@pytest.mark.parametrize("value, rule", [("0", "greater than 0"), ("-0.5", "greater than 0"),
                                         ("1.5", "less than or equal to 1")])
def test_alpha_outside_0_1_is_refused(alpha, value, rule):
    line = single_error(f"eso.{alpha}={value}")
    assert f"eso.{alpha} = {value}:" in line
    assert rule in line


def test_alpha_equal_to_one_is_accepted():
    # The interval is half-open: alpha = 1 makes fal() linear, which the paper allows.
    cfg = load_config(overrides=("eso.alpha1=1", "eso.alpha2=1.0"))
    assert (cfg.eso.alpha1, cfg.eso.alpha2) == (1.0, 1.0)


@pytest.mark.parametrize("value", ["0", "-0.01"])
def test_delta_not_positive_is_refused(value):
    line = single_error(f"eso.delta={value}")
    assert f"eso.delta = {value}:" in line
    assert "greater than 0" in line


@pytest.mark.parametrize("value", ["0", "-500", "-0.1"])
def test_loop_rate_not_positive_is_refused(value):
    line = single_error(f"loop.rate_hz={value}")
    assert f"loop.rate_hz = {value}:" in line
    assert "greater than 0" in line


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_non_finite_numbers_are_refused(value):
    line = single_error(f"eso.w0={value}")
    assert f"eso.w0 = {value}:" in line
    assert "finite" in line


# --- a reachable path ----------------------------------------------------------------------


@pytest.mark.parametrize("key, point, z", [("start", "[1.5, 0.0, 2.0, 0.0]", "2.0"),
                                           ("end", "[5.5, 0.0, -1.0, 0.0]", "-1.0")])
def test_path_height_out_of_reach_is_refused(key, point, z):
    line = single_error(f"trajectory.{key}={point}")
    assert f"trajectory.{key} Z = {z} m is out of the arm's reach" in line
    # shoulder = 0.15 + 0.16, reach = 0.20 + 0.12: the rule states the interval it checks.
    assert "Z must lie in (-0.010, 0.630) m" in line


def test_reach_follows_the_geometry():
    # A longer forearm puts Z = 0.7 within reach, so the check uses the configured lengths.
    cfg = load_config(overrides=("robot.arm.lengths_m=[0.16, 0.30, 0.12]",
                                 "trajectory.start=[1.5, 0.0, 0.7, 0.0]"))
    assert cfg.trajectory.start[2] == 0.7


# --- units -----------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["start", "end"])
def test_phi_in_degrees_is_refused(key):
    line = single_error(f"trajectory.{key}=[1.5, 0.0, 0.42, 90]")
    assert f"trajectory.{key} = [1.5, 0.0, 0.42, 90]:" in line
    assert "radians" in line


@pytest.mark.parametrize("key, value", [("robot.arm.nominal_posture_rad", "[0.0, 45, -0.9]"),
                                        ("initial_offset.theta_rad", "[0.2, -0.2, 0.05, -0.05, 90]")])
def test_joint_angles_in_degrees_are_refused(key, value):
    line = single_error(f"{key}={value}")
    assert f"{key} = {value}:" in line
    assert "radians" in line and "degrees" in line


def test_link_length_in_millimetres_is_refused():
    line = single_error("robot.arm.lengths_m=[160, 200, 120]")
    assert "robot.arm.lengths_m = [160, 200, 120]:" in line
    assert "metres" in line


@pytest.mark.parametrize("key", ["robot.platform.arm_mount_z_m", "robot.platform.wheel_radius_m"])
def test_platform_length_in_millimetres_is_refused(key):
    line = single_error(f"{key}=160")
    assert f"{key} = 160:" in line
    assert "less than or equal to" in line


# --- types -----------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["loop.rate_hz", "controller.sigma1", "eso.w0"])
def test_word_for_a_number_is_refused(key):
    line = single_error(f"{key}='fast'")
    assert f"{key} = 'fast':" in line
    assert "valid number" in line


@pytest.mark.parametrize("key, value", [("loop.rate_hz", '"500"'), ("loop.rate_hz", "true"),
                                        ("eso.w0", "false"), ("controller.k1", "true")])
def test_value_of_another_toml_type_is_refused(key, value):
    # TOML types its values, so a quoted number or a boolean where a number belongs is a
    # mistake; accepting it turns `rate_hz = true` into a 1 Hz loop.
    line = single_error(f"{key}={value}")
    assert f"{key} = " in line
    assert "valid number" in line


def test_wrong_length_vector_is_refused():
    line = single_error("initial_offset.theta_rad=[0.2, -0.2, 0.05, -0.05]")
    assert "initial_offset.theta_rad = [0.2, -0.2, 0.05, -0.05]:" in line
    assert "needs exactly 5 numbers, got 4" in line


@pytest.mark.parametrize("value, rule", [("[1, 2, 3, 4]", "needs exactly 5 numbers, got 4"),
                                         ("'abc'", "number")])
def test_bad_gain_gets_one_line_with_key_and_value(value, rule):
    # A gain is a number or a 5-list; a bad one is still one bad value and gets one line,
    # under the key the user wrote, not one line per alternative of the schema.
    line = single_error(f"controller.k3={value}")
    assert f"controller.k3 = {value}:" in line
    assert ".float" not in line
    assert rule in line


def test_unknown_choice_is_refused():
    line = single_error('controller.discretization="implicitt"')
    assert "controller.discretization = 'implicitt':" in line
    assert "'implicit' or 'explicit'" in line


def test_fractional_count_is_refused():
    line = single_error("actuators.arm.counts_per_rev=4096.5")
    assert "actuators.arm.counts_per_rev = 4096.5:" in line
    assert "integer" in line


# --- unknown and missing keys ------------------------------------------------------------------


def test_unknown_top_level_key_with_near_miss_hint(data):
    data["controler"] = {"k1": 1.0}
    msg = parse_error(data)
    assert msg == "config: unknown key 'controler'; did you mean 'controller'?"


def test_unknown_nested_key_with_near_miss_hint(data):
    data["controller"]["k_4"] = 215.0
    msg = parse_error(data)
    assert msg == "config: unknown key 'controller.k_4'; did you mean 'k4'?"


def test_unit_slip_in_a_key_name_is_caught(data):
    # The unit is part of the key, so "mm" where "m" belongs fails as an unknown key.
    data["robot"]["platform"]["wheel_radius_mm"] = 50
    msg = parse_error(data)
    assert "unknown key 'robot.platform.wheel_radius_mm'; did you mean 'wheel_radius_m'?" in msg


def test_unknown_key_without_near_miss_lists_the_known_ones(data):
    data["frobnicate"] = 1
    msg = parse_error(data)
    assert "unknown key 'frobnicate'" in msg
    known = sorted(MobetsConfig.model_fields)
    assert {"controller", "eso", "loop", "trajectory"} <= set(known)
    assert msg.endswith("; known keys: " + ", ".join(known))


def test_unknown_key_via_set_names_the_set():
    line = single_error("controler.k1=1")
    assert line == "--set: unknown key 'controler'; did you mean 'controller'?"


def test_a_bad_value_in_the_file_is_still_the_file_s_beside_a_set(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(DEFAULT_CONFIG.read_text().replace("w0 = ", "w0 = -", 1))
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides=("controller.sigma2=1.5",))
    assert str(info.value).startswith(f"{path}: eso.w0 = -"), str(info.value)


def test_a_list_too_short_says_how_many_items_it_needs():
    # pydantic reports a fixed-length tuple short of an item as the item "missing"
    assert single_error("dynamixel.ids=[1, 2]") == "--set: dynamixel.ids = [1, 2]: needs exactly 3 items, got 2"


def test_missing_keys_are_named(data):
    del data["eso"]["w0"]
    del data["loop"]
    lines = parse_error(data, "my.toml").splitlines()
    assert sorted(lines) == ["my.toml: missing key 'eso.w0'", "my.toml: missing key 'loop'"]


def test_optional_sections_have_defaults(data):
    del data["metrics"]
    del data["controller"]["boundary_layer"]
    cfg = parse_config(data)
    assert cfg.metrics.convergence_threshold_mm == 1.0
    assert cfg.controller.boundary_layer == 0.0


# --- several problems at once ----------------------------------------------------------------


def test_several_bad_values_give_one_line_each():
    lines = error_lines("controller.sigma2=2.5", "eso.w0=0", "loop.rate_hz=-1", "eso.typo=1")
    assert len(lines) == 4, lines
    assert all(line.startswith("--set: ") for line in lines)
    expected = ["controller.sigma2 = 2.5: must satisfy 1 < sigma2 < 2",
                "eso.w0 = 0: Input should be greater than 0",
                "loop.rate_hz = -1: Input should be greater than 0",
                "unknown key 'eso.typo'"]
    for fragment in expected:
        assert sum(fragment in line for line in lines) == 1, (fragment, lines)


# --- files -----------------------------------------------------------------------------------


def test_missing_config_file_is_named(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert "no such configuration file" in str(info.value)


def test_invalid_toml_is_named(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[controller]\nsigma1 = = 2\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: not valid TOML")


def test_config_errors_name_the_file_they_came_from(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(DEFAULT_CONFIG.read_text().replace("rate_hz = 250.0", "rate_hz = -1.0"))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: loop.rate_hz = -1.0: Input should be greater than 0"


# --- scenarios -------------------------------------------------------------------------------


def test_default_scenario_loads():
    sc = load_scenario(CONFIGS / "scenarios" / "default.toml")
    assert sc.name == "default"
    assert sc.payload.mass_kg == 0.3
    assert [d.kind for d in sc.disturbance] == ["step", "sine"]
    assert sc.disturbance[0].start_s == 3.0
    assert sc.parameter_errors.link_mass_scale == (1.15, 1.2, 1.25)


def test_nominal_scenario_is_the_exact_model():
    sc = load_scenario(CONFIGS / "scenarios" / "nominal.toml")
    assert sc.name == "nominal"
    assert sc.payload.mass_kg == 0.0
    assert sc.disturbance == ()
    assert sc.friction.coulomb_nm == (0.0,) * 5
    assert sc.parameter_errors.platform_mass_scale == 1.0


def test_scenario_path_is_relative_to_the_config(tmp_path):
    cfg = load_config()
    assert scenario_path(cfg) == (CONFIGS / "scenarios" / "default.toml").resolve()
    assert scenario_path(cfg, tmp_path / "x.toml") == (tmp_path / "scenarios" / "default.toml").resolve()


def _scenario_error(tmp_path, text: str) -> tuple[Path, str]:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    return path, str(info.value)


def test_scenario_unknown_disturbance_kind_is_refused(tmp_path):
    path, msg = _scenario_error(tmp_path, 'name = "x"\n[[disturbance]]\nkind = "impulse"\n'
                                          "amplitude_nm = [0.1, 0.1, 0.1, 0.1, 0.1]\n")
    assert msg.startswith(f"{path}: disturbance[0]")
    assert "'impulse'" in msg and "'kind'" in msg
    assert "'step', 'sine'" in msg


def test_scenario_negative_payload_is_refused(tmp_path):
    path, msg = _scenario_error(tmp_path, 'name = "x"\n[payload]\nmass_kg = -0.1\n')
    assert msg == f"{path}: payload.mass_kg = -0.1: Input should be greater than or equal to 0"


def test_scenario_unknown_key_is_refused(tmp_path):
    path, msg = _scenario_error(tmp_path, 'name = "x"\n[friction]\ncoulomb = [0, 0, 0, 0, 0]\n')
    assert msg == f"{path}: unknown key 'friction.coulomb'; did you mean 'coulomb_nm'?"


def test_scenario_missing_name_is_refused():
    with pytest.raises(ConfigError, match=r"^scenario: missing key 'name'$"):
        parse_scenario({"description": "no name"})


def test_scenario_bad_disturbance_value_shows_the_value(tmp_path):
    # Disturbances are a tagged union; the value must still be found and shown.
    path, msg = _scenario_error(tmp_path, 'name = "x"\n[[disturbance]]\nkind = "sine"\n'
                                          "amplitude_nm = [0.1, 0.1, 0.1, 0.1, 0.1]\nfrequency_hz = -1.0\n")
    assert msg == f"{path}: disturbance[0].frequency_hz = -1.0: Input should be greater than 0"


# --- per_joint -------------------------------------------------------------------------------


def test_per_joint_broadcasts_a_scalar():
    assert per_joint(2) == (2.0, 2.0, 2.0, 2.0, 2.0)
    assert all(type(x) is float for x in per_joint(2))
    assert per_joint(0.5, n=3) == (0.5, 0.5, 0.5)


def test_per_joint_keeps_a_vector():
    assert per_joint((1, 2, 3, 4, 5)) == (1.0, 2.0, 3.0, 4.0, 5.0)
    assert all(type(x) is float for x in per_joint([1, 2, 3, 4, 5]))


# --- --set parsing ---------------------------------------------------------------------------


@pytest.mark.parametrize("text, value", [
    ("5", 5), ("-2.5", -2.5), ("1e3", 1000.0), ("[1, 2.5, 3]", [1, 2.5, 3]),
    ("true", True), ("false", False), ('"explicit"', "explicit"), ("'a b'", "a b"),
    ("explicit", "explicit"), ("scenarios/nominal.toml", "scenarios/nominal.toml"),
])
def test_parse_value(text, value):
    parsed = parse_value(text)
    assert parsed == value
    assert type(parsed) is type(value)


def test_apply_overrides_sets_typed_values():
    out = apply_overrides({"a": {"x": 1}}, ("a.x=2.5", "a.flag=true", "a.v=[1, 2]", 'a.s="q"', "a.w=word"))
    assert out == {"a": {"x": 2.5, "flag": True, "v": [1, 2], "s": "q", "w": "word"}}


def test_apply_overrides_creates_nested_tables_and_leaves_input_alone():
    data = {"a": {"x": 1}}
    out = apply_overrides(data, ("b.c.d=3", " a.y = 4 "))
    assert out == {"a": {"x": 1, "y": 4}, "b": {"c": {"d": 3}}}
    assert data == {"a": {"x": 1}}


def test_apply_overrides_later_wins_and_keeps_equals_in_value():
    out = apply_overrides({}, ("k=1", "k=2", "p=a=b"))
    assert out == {"k": 2, "p": "a=b"}


@pytest.mark.parametrize("item", ["controller.sigma1", "=3", "  =3", ""])
def test_malformed_set_item_is_refused(item):
    with pytest.raises(ConfigError, match="expected KEY=VALUE") as info:
        apply_overrides({}, (item,))
    assert repr(item) in str(info.value)


def test_set_through_a_value_is_refused():
    with pytest.raises(ConfigError, match=r"'rate_hz' is a value, not a table"):
        apply_overrides({"loop": {"rate_hz": 500.0}}, ("loop.rate_hz.x=1",))


def test_overrides_reach_the_validated_config():
    cfg = load_config(overrides=("controller.boundary_layer=0", "controller.discretization=explicit",
                                 "controller.saturate=false"))
    assert cfg.controller.boundary_layer == 0.0
    assert cfg.controller.discretization == "explicit"
    assert cfg.controller.saturate is False
