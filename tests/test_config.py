"""Config loading: TOML errors, validation errors naming fields, env overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, Field

from alice.config import deep_merge, env_overrides, read_toml, validate
from alice.errors import ConfigError, InputFileError


class _Inner(BaseModel):
    rate_hz: float = Field(10.0, gt=0)


class _Settings(BaseModel):
    name: str = "alice"
    inner: _Inner = _Inner()


def test_validation_error_names_the_nested_field_and_value() -> None:
    with pytest.raises(ConfigError) as info:
        validate(_Settings, {"inner": {"rate_hz": -3}}, source="alice.toml")
    text = str(info.value)
    assert "alice.toml: inner.rate_hz" in text
    assert "-3" in text


def test_missing_file_is_an_input_error_naming_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(InputFileError, match=r"nope\.toml"):
        read_toml(missing)


def test_malformed_toml_names_the_file_and_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[inner]\nrate_hz = = 3\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*line 2"):
        read_toml(bad)


def test_env_overrides_nest_by_double_underscore_and_merge() -> None:
    env = {"ALICE_INNER__RATE_HZ": "20", "ALICE_NAME": "bot", "PATH": "/bin"}
    over = env_overrides(env)
    assert over == {"inner": {"rate_hz": "20"}, "name": "bot"}
    merged = deep_merge({"inner": {"rate_hz": 5.0}, "name": "x"}, over)
    assert validate(_Settings, merged).inner.rate_hz == 20.0
