"""deploy/zenohd.json5 for real: a TLS router with user/password auth and access control,
a robot publishing through it, and ``alice monitor`` watching through it.

The certificates are made here with the ``openssl`` command (a throwaway CA and a router
certificate for ``localhost``); the router runs in this process from the shipped file, with
only its paths and ports replaced.
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from alice.telemetry.publisher import ZenohTelemetry
from alice.telemetry.schema import StateRecord
from alice.telemetry.settings import TelemetrySettings
from alice.telemetry.zenoh_config import ZenohMode, ZenohSettings

ROUTER_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "zenohd.json5"
WAIT_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("pki")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    openssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
            "-subj", "/CN=alice test CA", cwd=d)  # fmt: skip
    openssl("req", *ec, "-keyout", "router-key.pem", "-out", "router.csr",
            "-subj", "/CN=localhost", cwd=d)  # fmt: skip
    (d / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n"
    )
    openssl("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
            "-CAcreateserial", "-out", "router.pem", "-days", "2", "-extfile", "ext.cnf",
            cwd=d)  # fmt: skip
    (d / "credentials.txt").write_text("alice2:alice2-pw\noperator:operator-pw\n")
    for user in ("alice2", "operator"):
        (d / f"{user}.pw").write_text(f"{user}-pw\n")
    (d / "wrong.pw").write_text("guess\n")
    return d


@dataclass(frozen=True)
class Router:
    tls_port: int
    tcp_port: int
    session: Any


@pytest.fixture
def router(pki: Path) -> Iterator[Router]:
    tls_port, tcp_port = free_port(), free_port()
    config = zenoh.Config.from_file(str(ROUTER_CONFIG))
    listen = [f"tls/127.0.0.1:{tls_port}", f"tcp/127.0.0.1:{tcp_port}"]
    config.insert_json5("listen/endpoints", json.dumps(listen))
    for key, name in {
        "root_ca_certificate": "ca.pem",
        "listen_certificate": "router.pem",
        "listen_private_key": "router-key.pem",
    }.items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(str(pki / name)))
    dictionary = json.dumps(str(pki / "credentials.txt"))
    config.insert_json5("transport/auth/usrpwd/dictionary_file", dictionary)
    session = zenoh.open(config)
    yield Router(tls_port, tcp_port, session)
    session.close()


def robot_settings(pki: Path, port: int, password: str = "alice2.pw") -> TelemetrySettings:
    zenoh_settings = ZenohSettings(
        mode=ZenohMode.CLIENT,
        connect=[f"tls/localhost:{port}"],
        tls_root_ca_path=pki / "ca.pem",
        username="alice2",
        password_file=pki / password,
        connect_timeout_ms=1000,
    )
    return TelemetrySettings(
        robot_id="r1", zenoh=zenoh_settings, reconnect_min_s=30, reconnect_max_s=30
    )


async def until(condition: Callable[[], bool]) -> None:
    deadline_s = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline_s, "condition not met in time"
        await asyncio.sleep(0.01)


def test_the_shipped_router_config_is_valid_zenoh_and_safe() -> None:
    config = zenoh.Config.from_file(str(ROUTER_CONFIG))
    assert json.loads(config.get_json("mode")) == "router"
    listen = json.loads(config.get_json("listen/endpoints"))
    assert all(e.startswith("tls/") or e.startswith("tcp/127.0.0.1:") for e in listen)
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("access_control/enabled")) is True
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"


async def test_robot_and_monitor_meet_through_the_tls_router(pki: Path, router: Router) -> None:
    async with ZenohTelemetry(robot_settings(pki, router.tls_port)) as tel:
        assert tel.stats().connected

        async def publish() -> None:
            for i in range(10_000):
                tel.publish_state(StateRecord(t_s=float(i), controller="q_learning", state=4))
                tel.publish_health({"t_s": float(i), "ok": True})
                await asyncio.sleep(0.05)

        task = asyncio.create_task(publish())
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "alice", "monitor", "--mode", "client",
            "--connect", f"tls/localhost:{router.tls_port}", "--tls-root-ca", str(pki / "ca.pem"),
            "--user", "operator", "--password-file", str(pki / "operator.pw"), "--once",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        task.cancel()
        stats = tel.stats()
    assert proc.returncode == 0, err.decode()
    assert "robot r1 via tls/localhost" in out.decode() and "q_learning" in out.decode()
    assert stats.put_errors == 0 and stats.state_sent > 0


async def test_access_control_passes_only_alice_keys(pki: Path, router: Router) -> None:
    async with ZenohTelemetry(robot_settings(pki, router.tls_port)) as tel:
        operator = zenoh.open(_operator_config(pki, router.tcp_port))
        try:
            got: list[str] = []
            for key in ("alice/**", "elsewhere/**"):
                operator.declare_subscriber(key, lambda s: got.append(str(s.key_expr)))
            await asyncio.sleep(0.2)
            assert tel._session is not None
            for _ in range(50):
                tel._session.put("elsewhere/r1/state", b"not telemetry")
                tel.publish_state(StateRecord(t_s=1.0, controller="sarsa"))
                if "alice/r1/state" in got:
                    break
                await asyncio.sleep(0.05)
        finally:
            operator.close()
    assert "alice/r1/state" in got
    assert "elsewhere/r1/state" not in got  # denied by the router's access control


def _operator_config(pki: Path, tcp_port: int) -> Any:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{tcp_port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/auth/usrpwd/user", '"operator"')
    config.insert_json5("transport/auth/usrpwd/password", '"operator-pw"')
    return config


async def test_a_wrong_password_is_refused_and_the_robot_runs_on(pki: Path, router: Router) -> None:
    async with ZenohTelemetry(robot_settings(pki, router.tls_port, "wrong.pw")) as tel:
        assert not tel.publish_state(StateRecord(t_s=0.0, controller="sarsa"))
        stats = tel.stats()
    assert not stats.connected and stats.offline_drops == 1
    assert stats.session_error is not None and "tls/localhost" in stats.session_error
