"""Telemetry and Zenoh settings: safe defaults, validation messages, config mapping."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import zenoh

from alice.config import validate
from alice.errors import ConfigError
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import (
    ZenohMode,
    ZenohSettings,
    build_zenoh_config,
    check_endpoint,
    zenoh_config_entries,
)


def pem(tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    path.write_text("-----BEGIN CERTIFICATE-----\nnot checked here\n-----END CERTIFICATE-----\n")
    return path


def test_defaults_listen_on_loopback_only_without_multicast() -> None:
    entries = zenoh_config_entries(ZenohSettings())
    assert entries["mode"] == "peer"
    assert entries["listen/endpoints"] == ["tcp/127.0.0.1:7447"]
    assert entries["connect/endpoints"] == []
    assert entries["scouting/multicast/enabled"] is False
    assert entries["adminspace/enabled"] is False
    assert not any(k.startswith("transport/") for k in entries)


def test_default_telemetry_settings() -> None:
    s = TelemetrySettings()
    assert s.enabled and s.robot_id == "alice2"
    assert s.frame_rate_hz == 10.0 and s.frame_period_s == pytest.approx(0.1)
    assert s.jpeg_quality == 80 and s.jpeg_width_px == 640
    assert TelemetrySettings(frame_rate_hz=0).frame_period_s is None


def test_entries_are_accepted_by_zenoh_and_read_back() -> None:
    settings = ZenohSettings(listen=["tcp/127.0.0.1:17001"], connect=["tcp/10.0.0.2:7447"])
    config = build_zenoh_config(settings)
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17001"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("mode")) == "peer"


def test_client_mode_ignores_listen_and_needs_a_router() -> None:
    with pytest.raises(ConfigError, match="client mode needs at least one connect endpoint"):
        validate(ZenohSettings, {"mode": "client"}, "telemetry.zenoh")
    s = ZenohSettings(mode=ZenohMode.CLIENT, connect=["tcp/10.0.0.2:7447"])
    assert zenoh_config_entries(s)["listen/endpoints"] == []


@pytest.mark.parametrize(
    ("endpoint", "fragment"),
    [
        ("127.0.0.1:7447", "not <protocol>/<address>"),
        ("http/127.0.0.1:80", "not <protocol>/<address>"),
        ("tcp/127.0.0.1", "needs host:port"),
        ("tcp/127.0.0.1:99999", "needs host:port"),
        ("tcp/:7447", "needs host:port"),
    ],
)
def test_bad_endpoints_are_named(endpoint: str, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        check_endpoint(endpoint)
    with pytest.raises(ConfigError, match=r"telemetry\.zenoh: connect: .*" + re.escape(endpoint)):
        validate(ZenohSettings, {"connect": [endpoint]}, "telemetry.zenoh")


def test_good_endpoints_pass() -> None:
    for endpoint in ("tcp/[::1]:7447", "tls/router.example.org:7447", "tcp/0.0.0.0:0#iface=eth0"):
        assert check_endpoint(endpoint) == endpoint


def test_missing_tls_file_names_the_field_and_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "ca.pem"
    with pytest.raises(ConfigError) as err:
        validate(
            ZenohSettings,
            {"connect": ["tls/10.0.0.2:7447"], "tls_root_ca_path": str(missing)},
            "telemetry.zenoh",
        )
    assert "tls_root_ca_path" in str(err.value)
    assert str(missing) in str(err.value)


def test_tls_endpoint_requires_a_root_ca() -> None:
    with pytest.raises(ConfigError, match="needs tls_root_ca_path"):
        validate(ZenohSettings, {"connect": ["tls/10.0.0.2:7447"]}, "z")


def test_tls_files_without_tls_endpoint_are_refused(tmp_path: Path) -> None:
    ca = pem(tmp_path, "ca.pem")
    with pytest.raises(ConfigError, match="no endpoint uses tls/"):
        validate(ZenohSettings, {"connect": ["tcp/10.0.0.2:7447"], "tls_root_ca_path": ca}, "z")


def test_cert_and_key_go_together(tmp_path: Path) -> None:
    ca, cert = pem(tmp_path, "ca.pem"), pem(tmp_path, "cert.pem")
    data = {"connect": ["tls/10.0.0.2:7447"], "tls_root_ca_path": ca, "tls_cert_path": cert}
    with pytest.raises(ConfigError, match="tls_cert_path and tls_key_path go together"):
        validate(ZenohSettings, data, "z")


def test_user_needs_exactly_one_password_source(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="exactly one of password or password_file"):
        validate(ZenohSettings, {"username": "robot"}, "z")
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    both = {"username": "robot", "password": "x", "password_file": secret}
    with pytest.raises(ConfigError, match="exactly one"):
        validate(ZenohSettings, both, "z")
    with pytest.raises(ConfigError, match="without username"):
        validate(ZenohSettings, {"password": "x"}, "z")


def test_tls_and_password_map_to_zenoh_keys(tmp_path: Path) -> None:
    ca, cert, key = pem(tmp_path, "ca.pem"), pem(tmp_path, "c.pem"), pem(tmp_path, "k.pem")
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    s = ZenohSettings(
        mode=ZenohMode.CLIENT,
        connect=["tls/router.example.org:7447"],
        tls_root_ca_path=ca,
        tls_cert_path=cert,
        tls_key_path=key,
        username="robot1",
        password_file=secret,
    )
    e = zenoh_config_entries(s)
    assert e["transport/link/tls/root_ca_certificate"] == str(ca)
    assert e["transport/link/tls/connect_certificate"] == str(cert)
    assert e["transport/link/tls/connect_private_key"] == str(key)
    assert e["transport/auth/usrpwd/user"] == "robot1"
    assert e["transport/auth/usrpwd/password"] == "s3cret"  # the file's newline is dropped
    config = build_zenoh_config(s)
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "robot1"
    assert "s3cret" not in repr(s)  # the secret does not leak into logs of the settings


def test_exposed_endpoints_are_the_non_loopback_listeners() -> None:
    s = ZenohSettings(listen=["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/0.0.0.0:7448"])
    assert s.exposed_endpoints() == ["tcp/0.0.0.0:7448"]


@pytest.mark.parametrize("robot_id", ["a/b", "*", "", "robot 1", "x$y", "r" * 65])
def test_bad_robot_id_is_refused(robot_id: str) -> None:
    with pytest.raises(ConfigError, match="robot_id"):
        validate(TelemetrySettings, {"robot_id": robot_id}, "telemetry")


def test_unknown_setting_is_named() -> None:
    with pytest.raises(ConfigError, match="frame_rate"):
        validate(TelemetrySettings, {"frame_rate": 5}, "telemetry")


def test_zenoh_rejects_nothing_we_generate_for_a_router_client(tmp_path: Path) -> None:
    ca = pem(tmp_path, "ca.pem")
    s = ZenohSettings(mode=ZenohMode.CLIENT, connect=["tls/10.0.0.2:7447"], tls_root_ca_path=ca)
    assert isinstance(build_zenoh_config(s), zenoh.Config)


def test_the_monitor_command_names_the_endpoint_a_local_monitor_must_connect_to(
    tmp_path: Path,
) -> None:
    import shlex

    from alice.monitor.cli import build_parser
    from alice.telemetry.settings import monitor_command

    ca = tmp_path / "ca.pem"
    ca.write_text("x", encoding="utf-8")
    password = tmp_path / "pw"
    password.write_text("secret", encoding="utf-8")
    client = ZenohSettings(
        mode=ZenohMode.CLIENT,
        connect=["tls/ground.example:7447"],
        tls_root_ca_path=ca,
        username="alice2",
        password_file=password,
    )
    cases = [
        ("alice monitor --robot r1", ZenohSettings()),
        ("alice monitor --robot r1", ZenohSettings(listen=["tcp/0.0.0.0:7447"])),
        (
            "alice monitor --robot r1 --connect tcp/127.0.0.1:7500",
            ZenohSettings(listen=["tcp/0.0.0.0:7500", "tcp/192.168.1.20:7501"]),
        ),
        (
            "alice monitor --robot r1 --connect 'tcp/[::1]:7448'",
            ZenohSettings(listen=["tcp/[::]:7448"]),
        ),
        (
            "alice monitor --robot r1 --connect tcp/192.168.1.20:7447",
            ZenohSettings(listen=["tcp/192.168.1.20:7447"]),
        ),
        (
            "alice monitor --robot r1 --mode client --connect tls/ground.example:7447 "
            f"--tls-root-ca {ca} --user alice2 --password-file {password}",
            client,
        ),
        (
            "alice monitor --robot r1 --connect tcp/10.0.0.2:7447",
            ZenohSettings(listen=[], connect=["tcp/10.0.0.2:7447"]),
        ),
    ]
    for expected, chosen in cases:
        command = monitor_command(TelemetrySettings(robot_id="r1", zenoh=chosen))
        assert command == expected, chosen
        args = build_parser("alice monitor").parse_args(shlex.split(command)[2:])
        assert args.robot == "r1"
    silent = ZenohSettings(listen=[], connect=[])
    assert "unreachable" in monitor_command(TelemetrySettings(robot_id="r1", zenoh=silent))
