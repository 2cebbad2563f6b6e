"""Zenoh session settings: safe defaults for a robot, validated TLS and user/password.

Zenoh's own defaults suit a lab, not a robot on a shared network: a peer listens on every
interface and announces itself by multicast, with access control off (FIELD-NOTES). Here the
default is a peer listening on ``tcp/127.0.0.1:7447`` only, with multicast scouting off; reaching
a remote operator means naming endpoints on purpose, and a remote router over ``tls/`` needs
the CA that signed its certificate (and, if it asks, a user name and password).

:func:`zenoh_config_entries` is a pure mapping from settings to Zenoh configuration keys (so
it is testable and documentable); :func:`open_session` applies them and opens the session.
"""

from __future__ import annotations

import json
import os
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator

from alice.errors import ConfigError, DeviceError

DEFAULT_PORT = 7447
DEFAULT_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"
_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws", "unixsock-stream")
_PORTED = ("tcp", "tls", "udp", "quic", "ws")


class ZenohMode(StrEnum):
    """Zenoh's node roles we use (text, because operators write them in TOML)."""

    PEER = "peer"
    CLIENT = "client"


def check_endpoint(endpoint: str) -> str:
    """``proto/host:port`` (optionally ``#iface=...`` / ``?...``) or ``ValueError`` saying why."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in _PROTOCOLS or not rest:
        raise ValueError(
            f"endpoint {endpoint!r} is not <protocol>/<address>; "
            f"use one of {', '.join(_PROTOCOLS)}, e.g. tcp/127.0.0.1:{DEFAULT_PORT}"
        )
    if proto in _PORTED:
        address = rest.split("#", 1)[0].split("?", 1)[0]
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(
                f"endpoint {endpoint!r} needs host:port with a port 0..65535, "
                f"e.g. {proto}/192.168.1.10:{DEFAULT_PORT}"
            )
    return endpoint


def _is_loopback(endpoint: str) -> bool:
    address = endpoint.partition("/")[2].split("#", 1)[0]
    host = address.rpartition(":")[0].strip("[]")
    return host in {"127.0.0.1", "localhost", "::1"} or endpoint.startswith("unixsock-stream/")


class ZenohSettings(BaseModel):
    """How this process joins Zenoh. ``listen`` is ignored in client mode."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: ZenohMode = ZenohMode.PEER
    listen: list[str] = Field(default_factory=lambda: [DEFAULT_LISTEN])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    connect_timeout_ms: int = Field(default=1000, ge=1, le=60_000)
    tls_root_ca_path: Path | None = Field(default=None, description="PEM of the CA to trust")
    tls_cert_path: Path | None = Field(default=None, description="our certificate (mutual TLS)")
    tls_key_path: Path | None = Field(default=None, description="our private key (mutual TLS)")
    username: str | None = Field(default=None, min_length=1)
    password: SecretStr | None = None
    password_file: Path | None = None

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        return [check_endpoint(e) for e in value]

    @field_validator("tls_root_ca_path", "tls_cert_path", "tls_key_path", "password_file")
    @classmethod
    def _readable_file(cls, value: Path | None) -> Path | None:
        if value is None:
            return None
        try:
            is_file = value.is_file()
        except OSError as exc:  # e.g. ENAMETOOLONG, EACCES on a parent: is_file re-raises
            raise ValueError(f"file {str(value)!r} cannot be checked: {exc.strerror}") from None
        if not is_file:
            raise ValueError(f"file {str(value)!r} does not exist or is not a file; fix the path")
        if not os.access(value, os.R_OK):
            raise ValueError(f"file {str(value)!r} is not readable by this user")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> ZenohSettings:
        if self.mode is ZenohMode.CLIENT and not self.connect:
            raise ValueError("client mode needs at least one connect endpoint (the router)")
        if (self.tls_cert_path is None) != (self.tls_key_path is None):
            raise ValueError("tls_cert_path and tls_key_path go together; give both or neither")
        if self.username is not None and (self.password is None) == (self.password_file is None):
            raise ValueError("username needs exactly one of password or password_file")
        if self.username is None and (self.password is not None or self.password_file):
            raise ValueError("password given without username; add username")
        tls_connect = [e for e in self.connect if e.startswith("tls/")]
        tls_listen = [e for e in self.active_listen() if e.startswith("tls/")]
        if tls_connect and self.tls_root_ca_path is None:
            raise ValueError(
                f"{tls_connect[0]} needs tls_root_ca_path (the CA that signed the router's "
                "certificate) so the robot can verify whom it talks to"
            )
        if tls_listen and self.tls_cert_path is None:
            raise ValueError(f"listening on {tls_listen[0]} needs tls_cert_path and tls_key_path")
        if self.tls_root_ca_path is not None and not (tls_connect or tls_listen):
            raise ValueError(
                "TLS files are set but no endpoint uses tls/, so traffic would go in clear; "
                "change the endpoints to tls/host:port"
            )
        return self

    def active_listen(self) -> list[str]:
        """The listen endpoints that apply (none in client mode)."""
        return [] if self.mode is ZenohMode.CLIENT else list(self.listen)

    def exposed_endpoints(self) -> list[str]:
        """Listen endpoints reachable from other hosts (worth a warning without auth)."""
        return [e for e in self.active_listen() if not _is_loopback(e)]

    def password_text(self) -> str | None:
        """The password, read from ``password_file`` if that is how it was given."""
        if self.password is not None:
            return self.password.get_secret_value()
        if self.password_file is None:
            return None
        try:
            return self.password_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError(f"password_file {str(self.password_file)!r}: {exc}") from None


def zenoh_config_entries(settings: ZenohSettings) -> dict[str, Any]:
    """Zenoh configuration key → value (plain JSON values) for ``settings``."""
    entries: dict[str, Any] = {
        "mode": settings.mode.value,
        "listen/endpoints": settings.active_listen(),
        "connect/endpoints": list(settings.connect),
        "connect/timeout_ms": settings.connect_timeout_ms,
        "scouting/multicast/enabled": settings.multicast_scouting,
        "adminspace/enabled": False,
    }
    tls = "transport/link/tls/"
    if settings.tls_root_ca_path is not None:
        entries[tls + "root_ca_certificate"] = str(settings.tls_root_ca_path)
    if settings.tls_cert_path is not None and settings.tls_key_path is not None:
        for side in ("connect", "listen"):
            entries[f"{tls}{side}_certificate"] = str(settings.tls_cert_path)
            entries[f"{tls}{side}_private_key"] = str(settings.tls_key_path)
    if settings.username is not None:
        entries["transport/auth/usrpwd/user"] = settings.username
        entries["transport/auth/usrpwd/password"] = settings.password_text()
    return entries


def build_zenoh_config(settings: ZenohSettings, base_file: Path | None = None) -> Any:
    """A ``zenoh.Config``: ``base_file`` (JSON5) if given, with ``settings`` applied on top."""
    import zenoh

    try:
        config = zenoh.Config.from_file(str(base_file)) if base_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise ConfigError(f"zenoh config file {str(base_file)!r} is invalid: {exc}") from None
    for key, value in zenoh_config_entries(settings).items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh rejected {key} = {value!r}: {exc}") from None
    return config


def open_session(settings: ZenohSettings, base_file: Path | None = None) -> Any:
    """Open a Zenoh session (blocking: call it from a thread) or raise ``DeviceError``."""
    import zenoh

    config = build_zenoh_config(settings, base_file)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = ", ".join(settings.connect or settings.active_listen()) or "(no endpoints)"
        raise DeviceError(
            f"cannot open a Zenoh {settings.mode.value} session via {where}: {exc}".strip()
        ) from None
