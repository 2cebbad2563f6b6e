"""AliceSettings: defaults, TOML ← env precedence, and clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import pytest

from alice.cli import main
from alice.errors import ConfigError, InputFileError
from alice.service.settings import load_settings


def test_defaults_simulate_everything(tmp_path: Path) -> None:
    s = load_settings(environ={})
    assert (s.devices.camera, s.devices.pic) == ("sim", "sim")
    assert s.api.host == "127.0.0.1"
    assert s.loop.controller == "rf_actor_critic"
    assert s.learning.alpha == 0.1


def test_toml_then_environment_win_in_that_order(tmp_path: Path) -> None:
    config = tmp_path / "alice.toml"
    config.write_text(
        "[api]\nport = 9001\n[learning]\nalpha = 0.3\nepsilon = 0.2\n"
        '[devices]\ncamera = "opencv"\n',
        encoding="utf-8",
    )
    env = {"ALICE_LEARNING__ALPHA": "0.05", "ALICE_API_TOKEN": "not-a-setting-0123456789"}
    s = load_settings(config, environ=env)
    assert s.api.port == 9001  # from the file
    assert s.learning.epsilon == 0.2  # from the file
    assert s.learning.alpha == 0.05  # the environment wins over the file
    assert s.devices.camera == "opencv"
    assert load_settings(config, environ=env, sim=True).devices.camera == "sim"


@pytest.mark.parametrize(
    ("toml", "field"),
    [
        ("[learning]\nalpha = -0.5\n", "learning.alpha"),
        ("[learning]\nepsilon = 1.5\n", "learning.epsilon"),
        ('[loop]\ncontroller = "q_learnin"\n', "loop.controller"),
        ("[vision]\ndecimation = 3\n", "vision.decimation"),
        ("[servo]\nbaud = 0\n", "servo.baud"),
        ("[nonsense]\nx = 1\n", "nonsense"),
    ],
)
def test_bad_values_name_the_field(tmp_path: Path, toml: str, field: str) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(toml, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_settings(config, environ={})
    assert field in str(info.value)
    assert str(config) in str(info.value)


def test_unknown_controller_lists_the_allowed_names(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text('[loop]\ncontroller = "q_learnin"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="rf_sarsa"):
        load_settings(config, environ={})


def test_decimation_must_divide_the_simulated_frame(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[sim.camera]\nwidth_px = 102\nheight_px = 60\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="decimation 4 must divide"):
        load_settings(config, environ={})


def test_environment_lists_are_json() -> None:
    env = {"ALICE_TELEMETRY__ZENOH__LISTEN": '["tcp/127.0.0.1:17447"]'}
    assert load_settings(environ=env).telemetry.zenoh.listen == ["tcp/127.0.0.1:17447"]
    with pytest.raises(ConfigError, match=r"telemetry\.zenoh\.listen"):
        load_settings(environ={"ALICE_TELEMETRY__ZENOH__LISTEN": "[not json"})


def test_environment_values_are_validated_too() -> None:
    with pytest.raises(ConfigError, match=r"api\.port"):
        load_settings(environ={"ALICE_API__PORT": "eighty"})


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="does not exist"):
        load_settings(tmp_path / "nope.toml", environ={})
    broken = tmp_path / "broken.toml"
    broken.write_text("[api\nport = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(broken, environ={})


def test_alice_run_with_a_bad_config_exits_2_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[learning]\nalpha = -1\n", encoding="utf-8")
    assert main(["run", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "learning.alpha" in err and "greater than or equal to 0" in err
    assert "Traceback" not in err
