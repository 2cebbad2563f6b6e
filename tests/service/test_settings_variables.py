"""``ALICE_<SECTION>__<KEY>`` variables through pydantic-settings' environment source.

Beside tests/service/test_service_settings.py (precedence, errors naming the field): which
environment is read, what counts as JSON, and the variables refused rather than ignored.
The tables are compared with ``alice.config.env_overrides``, the hand-written splitter that
pydantic-settings replaced here, as an independent reader of the same names.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from alice.config import env_overrides
from alice.errors import ConfigError
from alice.service.setting_variables import SettingVariables
from alice.service.settings import load_settings


def test_the_process_environment_is_read_unless_an_environment_is_given(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ALICE_API__PORT", "8123")
    assert load_settings().api.port == 8123
    assert load_settings(environ={}).api.port == 8080
    assert load_settings(environ={"ALICE_API__PORT": "9"}).api.port == 9


def test_nested_tables_and_names_in_any_case() -> None:
    s = load_settings(
        environ={
            "ALICE_SIM__CAMERA__WIDTH_PX": "320",
            "alice_sim__camera__height_px": "240",
            "ALICE_Loop__Controller": "sarsa",
        }
    )
    assert (s.sim.camera.width_px, s.sim.camera.height_px) == (320, 240)
    assert s.loop.controller == "sarsa"


def test_json_only_where_the_field_is_a_list_or_table() -> None:
    s = load_settings(
        environ={"ALICE_SIM__SPEED_PX": "[1.5, 2]", "ALICE_DEVICES__CAMERA_SOURCE": "[0]"}
    )
    assert s.sim.speed_px == (1.5, 2.0)
    assert s.devices.camera_source == "[0]"  # a string field keeps the string


def test_the_tables_match_the_hand_written_splitter() -> None:
    environ = {
        "ALICE_API__PORT": "81",
        "ALICE_LEARNING__ALPHA": "0.2",
        "ALICE_SIM__CAMERA__WIDTH_PX": "320",
        "ALICE_TELEMETRY__ROBOT_ID": "r2",
        "ALICE_API_TOKEN": "not-a-setting",
        "PATH": "/bin",
    }
    expected = {k: v for k, v in env_overrides(environ).items() if isinstance(v, dict)}
    assert SettingVariables(environ)() == expected


@pytest.mark.parametrize(
    ("environ", "named"),
    [
        ({"ALICE_NONSENSE__X": "1"}, "ALICE_NONSENSE__X: 'nonsense' is not a settings table"),
        ({"ALICE_LERNING__ALPHA": "0.2"}, "ALICE_LERNING__ALPHA"),
        (
            {"ALICE_LEARNING__ALPHA": "0.1", "ALICE_LEARNING__ALPHA__X": "1"},
            "ALICE_LEARNING__ALPHA and ALICE_LEARNING__ALPHA__X conflict",
        ),
        ({"ALICE_API__NOPE": "1"}, "api.nope: Extra inputs are not permitted"),
        ({"ALICE_SIM__SPEED_PX": "[1, "}, "sim.speed_px"),
    ],
)
def test_bad_variables_are_refused_naming_them(environ: dict[str, str], named: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(environ=environ)
    assert named in str(info.value)


def test_variables_without_a_section_are_not_settings() -> None:
    s = load_settings(environ={"ALICE_API_TOKEN": "x" * 32, "ALICE_LOG_LEVEL": "DEBUG"})
    assert s == load_settings(environ={})


def test_pydantic_settings_is_imported_only_when_there_are_setting_variables() -> None:
    """A daemon configured by its file alone does not pay for pydantic-settings' imports
    (a fresh interpreter each: this one has imported everything already)."""
    code = (
        "import sys, json\n"
        "from alice.service.settings import load_settings\n"
        "port = load_settings(environ=json.loads(sys.argv[1])).api.port\n"
        "print(port, 'pydantic_settings' in sys.modules)\n"
    )

    def run(environ: dict[str, str]) -> str:
        out = subprocess.run(
            [sys.executable, "-c", code, json.dumps(environ)],
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        )
        return out.stdout.strip()

    assert run({"ALICE_API_TOKEN": "not-a-setting"}) == "8080 False"
    assert run({"ALICE_API__PORT": "9"}) == "9 True"
