"""Where the API token comes from, and where the server may listen."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from pydantic import SecretStr

from alice.api.access import ApiToken, check_bind, is_loopback, resolve_token
from alice.api.app import build_server, create_app
from alice.api.models import ApiSettings
from alice.errors import ConfigError

GOOD = "abcdefghijklmnop0123456789"


def token_file(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    path = tmp_path / "api-token"
    path.write_text(text)
    path.chmod(mode)
    return path


def test_sources_in_order_of_precedence(tmp_path: Path) -> None:
    file_path = token_file(tmp_path, "from-the-file-0123456789\n")
    creds = tmp_path / "creds"
    creds.mkdir()
    token_file(creds, "from-systemd-credential-0123")
    env = {"ALICE_API_TOKEN": "from-the-environment-0123", "CREDENTIALS_DIRECTORY": str(creds)}
    everything = ApiSettings(token=SecretStr("from-the-settings-0123"), token_file=file_path)
    assert resolve_token(everything, env).value == "from-the-settings-0123"
    no_setting = ApiSettings(token_file=file_path)
    assert resolve_token(no_setting, env).value == "from-the-environment-0123"
    only_file = resolve_token(no_setting, {"CREDENTIALS_DIRECTORY": str(creds)})
    assert only_file.value == "from-the-file-0123456789"  # trailing newline stripped
    credential = resolve_token(ApiSettings(), {"CREDENTIALS_DIRECTORY": str(creds)})
    assert credential.value == "from-systemd-credential-0123"
    assert credential.source == "systemd credential api-token" and not credential.generated


def test_without_any_source_a_run_only_token_is_made_for_loopback() -> None:
    first = resolve_token(ApiSettings(), {})
    second = resolve_token(ApiSettings(), {})
    assert first.generated and len(first.value) >= 32
    assert first.value != second.value
    assert first.value not in repr(first)  # never printed by accident


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "robot.local"])
def test_listening_beyond_loopback_needs_a_configured_token(host: str) -> None:
    with pytest.raises(ConfigError, match="not a loopback address"):
        resolve_token(ApiSettings(host=host), {})
    with pytest.raises(ConfigError, match="ALICE_API_TOKEN"):
        create_app(object(), ApiSettings(host=host))  # type: ignore[arg-type]
    configured = resolve_token(ApiSettings(host=host), {"ALICE_API_TOKEN": GOOD})
    check_bind(host, configured)  # no error


def test_build_server_refuses_a_run_only_token_beyond_loopback() -> None:
    loopback_app = create_app(object(), ApiSettings())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="not a loopback address"):
        build_server(loopback_app, ApiSettings(host="0.0.0.0"))


@pytest.mark.parametrize(
    ("host", "expected"),
    [
        ("127.0.0.1", True),
        ("127.3.2.1", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("10.0.0.1", False),
        ("example.org", False),
    ],
)
def test_is_loopback(host: str, expected: bool) -> None:
    assert is_loopback(host) is expected


def test_token_file_readable_by_everyone_is_refused(tmp_path: Path) -> None:
    path = token_file(tmp_path, GOOD, mode=0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        resolve_token(ApiSettings(token_file=path), {})


def test_missing_token_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        resolve_token(ApiSettings(token_file=tmp_path / "nope"), {})


@pytest.mark.parametrize("bad", ["short", "has spaces inside it!!", "ünïcödé-0123456789"])
def test_weak_or_odd_tokens_are_refused(bad: str) -> None:
    with pytest.raises(ConfigError, match="API token from ALICE_API_TOKEN"):
        resolve_token(ApiSettings(), {"ALICE_API_TOKEN": bad})


@pytest.mark.parametrize(
    ("header", "ok"),
    [
        (f"Bearer {GOOD}", True),
        (f"bearer {GOOD}", True),  # the scheme is case-insensitive
        (f"Bearer {GOOD[:-1]}", False),
        (f"Bearer {GOOD}0", False),
        (f"Token {GOOD}", False),
        (GOOD, False),
        ("", False),
        (None, False),
        ("Bearer ünï", False),
    ],
)
def test_bearer_header_matching(header: str | None, ok: bool) -> None:
    assert ApiToken(GOOD, "test").matches(header) is ok


def test_a_port_in_use_is_a_config_error_not_an_exit() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    port = holder.getsockname()[1]
    try:
        settings = ApiSettings(port=port, token=SecretStr(GOOD))
        server = build_server(create_app(object(), settings), settings)  # type: ignore[arg-type]
        with pytest.raises(ConfigError, match=f"cannot listen on 127.0.0.1:{port}"):
            server.bind()
    finally:
        holder.close()


def test_settings_from_environment_strings_are_typed() -> None:
    # [api] values arrive from ALICE_API__* variables as strings; the settings convert them.
    settings = ApiSettings.model_validate({"port": "9001", "stream_fps": "5", "enabled": "false"})
    assert (settings.port, settings.stream_fps, settings.enabled) == (9001, 5.0, False)
    with pytest.raises(ValueError, match="port"):
        ApiSettings.model_validate({"port": "70000"})
