"""Bad input to the configuration loader that once escaped as a traceback or was silently ignored:
bytes that are not UTF-8, integers no key can hold, misspelled CRANE_HIL_* sections, and errors
that blamed a key or a file the user never gave. Found by an audit of bad input."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from crane_hil.config import load_config
from crane_hil.config.loading import OTHER_VARIABLES
from crane_hil.errors import ConfigError
from crane_hil.resources import data_file


def one_line_error(**kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(**kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_a_file_that_is_not_utf8_is_named_with_the_reason(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b"\xff\xfe[loop]\n")
    message = one_line_error(path=path, env={})
    assert message.startswith(f"{path}: not UTF-8 text") and "0xff at offset 0" in message


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeff[loop]\nperiod = 0.004\n".encode())
    assert load_config(path, env={}).loop.period == 0.004


@pytest.mark.parametrize(
    ("env", "key"),
    [
        ({"CRANE_HIL_INJURY_BETA1": "9" * 30}, "injury.beta1"),
        ({"CRANE_HIL_SAFETY_HISTORY_TICKS": "99999999999999999999999"}, "safety.history_ticks"),
        ({"CRANE_HIL_CONTROL_KP": f"[1, 2, 3, 4, 5, {'9' * 40}]"}, "control.kp"),
    ],
)
def test_integers_no_key_can_hold_are_out_of_range(env, key):
    (name,) = env
    message = one_line_error(env=env)
    assert message.startswith(f"environment {name}: {key} = ") and "out of range; must be" in message


def test_a_huge_integer_in_a_file_is_out_of_range(tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text("[loop]\nperiod = 1" + "0" * 400 + "\n")
    message = one_line_error(path=path, env={})
    assert message == (
        f"{path}: loop.period = <an integer of about 401 digits>: out of range; "
        "must be a number > 0 and <= 0.1"
    )
    path.write_text("[loop]\nperiod = 1" + "0" * 5000 + "\n")  # past Python's int() digit limit
    assert one_line_error(path=path, env={}) == f"{path}: an integer of more than 4300 digits: out of range"
    message = one_line_error(env={"CRANE_HIL_LOOP_PERIOD": "9" * 5000})
    assert message.startswith("environment CRANE_HIL_LOOP_PERIOD: an integer of more than 4300 digits")


def test_run_with_a_non_utf8_config_is_one_line_exit_2(tmp_path):
    (tmp_path / "bad.toml").write_bytes(b"\xff\xfe[loop]\n")
    done = subprocess.run(
        [sys.executable, "-m", "crane_hil", "run", "--sim", "--config", "bad.toml"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert "bad.toml: not UTF-8 text" in done.stderr


def test_a_misspelled_section_in_the_environment_is_refused():
    message = one_line_error(env={"CRANE_HIL_LOPP_PERIOD": "0.004"})
    assert message.startswith("environment CRANE_HIL_LOPP_PERIOD: unknown section [lopp];")
    assert "LOOP, CONTROL" in message and "CRANE_HIL_DATA_DIR" in message


def test_the_variables_that_are_not_configuration_keep_working():
    env = dict.fromkeys(OTHER_VARIABLES, "/somewhere") | {"CRANE_HIL_LOOP_PERIOD": "0.004"}
    assert load_config(env=env).loop.period == 0.004


def test_every_crane_hil_variable_the_code_reads_is_known():
    """A variable read with os.environ / getenv that is not a config key must be listed, or
    setting it would now stop every run."""
    root = Path(__file__).resolve().parents[1]
    read = re.compile(r"""(?:environ\.get\(|environ\[|getenv\()\s*["'](CRANE_HIL_[A-Z0-9_]+)""")
    names = {
        name
        for folder in ("crane_hil", "tests", "tools")
        for path in (root / folder).rglob("*.py")
        for name in read.findall(path.read_text(encoding="utf-8"))
    }
    assert {"CRANE_HIL_DATA_DIR", "CRANE_HIL_HW_PORT"} <= names  # the scan finds them
    assert names <= set(OTHER_VARIABLES)


def test_default_toml_is_the_defaults_layer_not_a_file_the_user_gave():
    config = load_config(env={})
    assert dict(config.sources) == {}
    message = one_line_error(env={}, overrides={"loop.period": 0.0005})
    assert message == "command line: loop.period = 0.0005: must be >= plant.timestep = 0.001 s"
    assert str(data_file("config", "default.toml")) not in message


def test_an_error_between_two_keys_names_the_one_the_user_supplied(tmp_path):
    path = tmp_path / "ws.toml"
    path.write_text("[safety]\nworkspace_min_m = [1, 1, 1]\n")
    assert one_line_error(path=path, env={}) == (
        f"{path}: safety.workspace_min_m = [1.0, 1.0, 1.0]: must be below "
        "safety.workspace_max_m = [0.6, 0.4, 0.6] on every axis"
    )
    message = one_line_error(env={}, overrides={"control.strategy": "residual-stop", "loop.period": 0.1})
    assert message.startswith("command line: loop.period = 0.1: must be < 2 / baseline.residual_gain")
    # both supplied: the higher layer is named
    env = {"CRANE_HIL_SAFETY_WORKSPACE_MAX_M": "[0.5, 0.5, 0.5]"}
    message = one_line_error(path=path, env=env)
    assert message.startswith("environment CRANE_HIL_SAFETY_WORKSPACE_MAX_M: safety.workspace_max_m = ")


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        # 1e300 reached the supervisor: an overflow, then a safety stop (exit 3) mid-run
        ("reshaping.max_speed", 1e300, "must be a number > 0 and <= 1"),
        ("reshaping.max_angular_speed", 100.0, "must be a number > 0 and <= 3.14"),
        ("reshaping.predict_s", 1e300, "must be a number >= 0 and <= 1"),
        ("experiment.max_accel", 1e300, "must be a number > 0 and <= 10"),
        ("baseline.retreat_speed", 5.0, "must be a number > 0 and <= 1"),
        ("model.mass_scale", 1e300, "must be a number >= 0.1 and <= 10"),
        ("plant.dummy_stiffness", 1e-300, "must be a number >= 0.03"),
        ("plant.timestep", 1e-300, "must be a number >= 0.0001 and <= 0.001"),
    ],
)
def test_speeds_scales_and_plant_parameters_have_physical_bounds(tmp_path, key, value, allowed):
    section, name = key.split(".")
    path = tmp_path / "bounds.toml"
    path.write_text(f"[{section}]\n{name} = {value!r}\n")
    message = one_line_error(path=path, env={})
    assert message.startswith(f"{path}: {key} = ") and message.endswith(allowed)


def test_a_start_posture_outside_the_joint_limits_is_a_config_error(tmp_path):
    # J7 = 300 deg passed and the run stopped at t = 0 (exit 3) for a joint at its limit
    path = tmp_path / "posture.toml"
    path.write_text("[experiment]\nstart_posture_deg = [0, -20, 0, -90, 0, -70, 300]\n")
    message = one_line_error(path=path, env={})
    assert message.startswith(f"{path}: experiment.start_posture_deg = [")
    assert message.endswith("J7 = 300 deg must be within -164.0 .. 164.0 deg (J7's limits -167.0 .. 167.0 "
                            "deg less 3 deg)")
    result = subprocess.run([sys.executable, "-m", "crane_hil", "run", "--sim", "--config", str(path),
                             "--log", str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "J7 = 300 deg" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_a_margin_that_leaves_the_start_posture_outside_names_the_margin():
    message = one_line_error(env={"CRANE_HIL_SAFETY_JOINT_LIMIT_MARGIN_DEG": "30"})
    assert message.startswith("environment CRANE_HIL_SAFETY_JOINT_LIMIT_MARGIN_DEG: "
                              "safety.joint_limit_margin_deg = 30.0: leaves")
    assert "J6 = -70 deg" in message and "the margin must be at most 20.0 deg" in message


def test_the_joint_limits_read_from_the_mjcf_are_the_models():
    import numpy as np

    from crane_hil.model.postures import joint_limits_deg
    from crane_hil.model.robot import RobotModel

    robot = RobotModel.from_mjcf()
    limits = np.array(joint_limits_deg())
    np.testing.assert_allclose(np.deg2rad(limits[:, 0]), robot.q_lower, atol=1e-9)
    np.testing.assert_allclose(np.deg2rad(limits[:, 1]), robot.q_upper, atol=1e-9)
