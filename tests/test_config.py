"""load_config: defaults, one-line validation errors, precedence CLI > env > file > defaults."""

import tomllib

import numpy as np
import pytest

from crane_hil.config import Config, load_config, parse_assignment
from crane_hil.errors import ConfigError, CraneHilError
from crane_hil.resources import data_file


def write(tmp_path, text: str, name: str = "bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_defaults_load_from_default_toml_and_match_the_dataclasses():
    config = load_config(env={})
    assert config.to_dict() == Config().to_dict()
    with open(data_file("config", "default.toml"), "rb") as fh:
        listed = tomllib.load(fh)
    assert {s: set(t) for s, t in listed.items()} == {
        s: set(t) for s, t in Config().to_dict().items()
    }  # default.toml lists every key
    assert config.control.pattern == "III" and config.loop.period == 0.002
    np.testing.assert_array_equal(config.control.kp, np.full(6, 2000.0))
    assert config.injury.beta1 == 22.7 and config.reshaping.stop == "force-gate"


def test_gains_are_read_only_arrays_and_accept_six_values(tmp_path):
    path = write(tmp_path, "[control]\nkd = [25, 25, 30, 1, 1, 1]\n", "ok.toml")
    config = load_config(path, env={})
    np.testing.assert_array_equal(config.control.kd, [25, 25, 30, 1, 1, 1])
    with pytest.raises(ValueError):
        config.control.kd[0] = 3.0
    assert config.control.kp.shape == (6,)


@pytest.mark.parametrize(
    ("text", "key", "value"),
    [
        ("[control]\nkpp = 5.0\n", "control.kpp", "5.0"),
        ("[control]\nkp = -5.0\n", "control.kp", "-5.0"),
        ("[control]\nkp = [1, 2, 3]\n", "control.kp", "[1, 2, 3]"),
        ('[control]\nkd = "high"\n', "control.kd", '"high"'),
        ("[control]\nmu = 0.0\n", "control.mu", "0.0"),
        ("[control]\nmu = -1\n", "control.mu", "-1"),
        ("[loop]\nperiod = 0.0\n", "loop.period", "0.0"),
        ("[loop]\nperiod = -0.002\n", "loop.period", "-0.002"),
        ('[control]\npattern = "IV"\n', "control.pattern", '"IV"'),
        ("[nullspace]\nenabled = 1\n", "nullspace.enabled", "1"),
        ("[plant]\nseed = 1.5\n", "plant.seed", "1.5"),
        ("[control]\nk2 = 0.0\n", "control.k2", "0.0"),  # observer poles on the unit circle
    ],
)
def test_bad_values_raise_one_line_naming_file_key_and_value(tmp_path, text, key, value):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path, env={})
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key} = {value}")


def test_messages_say_what_is_allowed(tmp_path):
    with pytest.raises(ConfigError, match=r"must be a number >= 0 or a list of 6 such numbers"):
        load_config(write(tmp_path, "[control]\nkp = -5.0\n"), env={})
    allowed = r"allowed keys in \[control\]: contact_compensation, external_momentum, k1, k2, kd, kp"
    with pytest.raises(ConfigError, match=allowed):
        load_config(write(tmp_path, "[control]\nkpp = 5.0\n"), env={})
    with pytest.raises(ConfigError, match=r"unknown section \[contrl\]; allowed sections: loop"):
        load_config(write(tmp_path, "[contrl]\nkp = 5.0\n"), env={})
    with pytest.raises(ConfigError, match=r"inside the unit circle"):
        load_config(write(tmp_path, "[control]\nk1 = [49, 49, 0, 49, 49, 49]\n"), env={})
    with pytest.raises(ConfigError, match=r"not valid TOML"):
        load_config(write(tmp_path, "[control\n"), env={})
    with pytest.raises(CraneHilError, match=r"missing.toml: cannot read: No such file") as missing:
        load_config(tmp_path / "missing.toml", env={})
    assert not isinstance(missing.value, ConfigError)  # a file error (exit 1), not a bad value


def test_exact_zoh_observer_is_stable_at_the_largest_period(tmp_path):
    """At 0.1 s with K1 = 49, K2 = 14 the ZOH poles are exp(-0.7) = 0.50: accepted. Only k1 = 0
    or k2 = 0 puts them on the unit circle (negative gains are refused before)."""
    config = load_config(write(tmp_path, "[loop]\nperiod = 0.1\n", "slow.toml"), env={})
    assert config.loop.period == 0.1
    expected = r"slow2.toml: control.k2 = 0.0 \(axis x, control.k1 = 49.0\): the observer"
    with pytest.raises(ConfigError, match=expected):
        load_config(write(tmp_path, "[loop]\nperiod = 0.1\n[control]\nk2 = 0\n", "slow2.toml"), env={})


def test_precedence_command_line_over_environment_over_file_over_defaults(tmp_path):
    path = write(tmp_path, "[control]\nkp = 1000.0\nkd = 20.0\n", "run.toml")
    env = {"CRANE_HIL_CONTROL_KP": "1500", "CRANE_HIL_LOOP_PERIOD": "0.004"}
    assert load_config(env={}).control.kp[0] == 2000.0
    assert load_config(path, env={}).control.kp[0] == 1000.0
    config = load_config(path, env=env)
    assert config.control.kp[0] == 1500.0 and config.control.kd[0] == 20.0
    assert config.loop.period == 0.004
    config = load_config(path, env=env, overrides={"control.kp": 1800.0})
    assert config.control.kp[0] == 1800.0 and config.loop.period == 0.004
    assert config.sources["control.kp"] == "command line"
    assert config.sources["control.kd"] == str(path)
    assert config.sources["loop.period"] == "environment CRANE_HIL_LOOP_PERIOD"


def test_environment_values_parse_as_toml_with_bare_strings():
    env = {
        "CRANE_HIL_CONTROL_PATTERN": "II",
        "CRANE_HIL_CONTROL_KD": "[1, 2, 3, 4, 5, 6]",
        "CRANE_HIL_NULLSPACE_ENABLED": "true",
        "CRANE_HIL_RESHAPING_STOP": '"literal"',
        "CRANE_HIL_DATA_DIR": "/somewhere",
        "CRANE_HIL_HW_PORT": "/dev/ttyUSB0",
    }
    config = load_config(env=env)
    assert config.control.pattern == "II" and config.nullspace.enabled
    assert config.reshaping.stop == "literal"
    np.testing.assert_array_equal(config.control.kd, [1, 2, 3, 4, 5, 6])


def test_environment_and_command_line_errors_name_their_source():
    with pytest.raises(ConfigError) as info:
        load_config(env={"CRANE_HIL_LOOP_PERIOD": "-1"})
    assert str(info.value).startswith("environment CRANE_HIL_LOOP_PERIOD: loop.period = -1: must be")
    with pytest.raises(ConfigError, match=r"^environment CRANE_HIL_CONTROL_KPP: control.kpp = 3"):
        load_config(env={"CRANE_HIL_CONTROL_KPP": "3"})
    with pytest.raises(ConfigError, match=r"^command line: control.mu = 0: must be a number > 0"):
        load_config(env={}, overrides={"control.mu": 0})
    with pytest.raises(ConfigError, match=r"^command line: kp = 5: unknown key"):
        load_config(env={}, overrides={"kp": 5})


def test_parse_assignment():
    assert parse_assignment("control.kp=3000") == ("control.kp", 3000)
    assert parse_assignment("control.pattern = II") == ("control.pattern", "II")
    assert parse_assignment("control.kd=[1,2,3,4,5,6]") == ("control.kd", [1, 2, 3, 4, 5, 6])
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_assignment("pattern")


def test_to_dict_round_trips_through_overrides():
    config = load_config(env={}, overrides={"control.kp": [1, 2, 3, 4, 5, 6], "plant.seed": 7})
    flat = {f"{s}.{k}": v for s, table in config.to_dict().items() for k, v in table.items()}
    assert load_config(env={}, overrides=flat).to_dict() == config.to_dict()


def test_default_toml_is_the_schema_rendered():
    """config/default.toml documents the schema; it is generated, so it cannot drift."""
    from crane_hil.config import default_toml

    assert data_file("config", "default.toml").read_text(encoding="utf-8") == default_toml.render(), (
        "config/default.toml is stale: run python -m crane_hil.config.default_toml"
    )


def test_every_key_has_a_check_and_a_reason():
    from dataclasses import fields

    from crane_hil.config.schema import SECTIONS

    for cls in SECTIONS.values():
        for f in fields(cls):
            assert f.metadata["doc"].strip() and f.metadata["check"].allowed


def test_supervisor_thresholds_are_safety_keys(tmp_path):
    config = load_config(
        env={}, overrides={"safety.voltage_range_v": [10.0, 15.0], "safety.workspace_min_m": [0.0, -0.5, 0.0]}
    )
    assert config.safety.voltage_range_v == (10.0, 15.0)
    assert config.safety.workspace_min_m == (0.0, -0.5, 0.0)
    with pytest.raises(ConfigError, match=r"^command line: safety.voltage_range_v = \[16, 9\]: must be"):
        load_config(env={}, overrides={"safety.voltage_range_v": [16, 9]})
    with pytest.raises(ConfigError, match=r"must exceed safety.workspace_min_m"):
        load_config(env={}, overrides={"safety.workspace_max_m": [0.6, 0.4, 0.0]})


def test_observer_pole_radius_matches_the_discretised_observer():
    from crane_hil.control.observer import discrete_poles
    from crane_hil.control.params import observer_pole_radius

    for k1, k2, dt in [
        (49.0, 14.0, 0.002),
        (49.0, 14.0, 0.1),
        (100.0, 1.0, 0.004),
        (49.0, 0.0, 0.002),
        (0.0, 14.0, 0.002),
        (1e4, 300.0, 0.002),
    ]:
        expected = float(np.max(np.abs(discrete_poles(k1, k2, dt))))
        assert observer_pole_radius(k1, k2, dt) == pytest.approx(expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        ("experiment.duration", 3600.5, "<= 3600"),  # its rows are reserved before the run
        ("experiment.duration", 1e12, "<= 3600"),
        ("safety.history_ticks", 100_001, "1..100000"),  # the fault log is preallocated too
    ],
)
def test_what_is_reserved_in_memory_up_front_is_bounded(key, value, allowed):
    with pytest.raises(ConfigError, match=allowed):
        load_config(None, env={}, overrides={key: value})
    assert load_config(None, env={}, overrides={key: 3600.0 if "duration" in key else 100_000})


def test_a_period_too_long_for_the_state_age_limit_names_the_period():
    from crane_hil.runtime.session import safety_config

    cfg = load_config(None, env={}, overrides={"loop.period": 0.05})
    with pytest.raises(ConfigError) as caught:
        safety_config(cfg)
    message = str(caught.value)
    assert message.startswith("command line: loop.period = 0.05 s is too long for the state-age limit")
    assert "the period must be below 0.04 s" in message
    assert safety_config(cfg, watchdog_s=0.2).max_state_age == pytest.approx(0.18)  # a longer watchdog
