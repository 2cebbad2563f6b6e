"""The gate's and the connection protocol's refusals, against the real server and sockets.

Each refusal is the documented one (431, 413, 401, 503), names the limit and the setting
that sets it, and reaches a client that sends its whole request before reading.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import httpx
import pytest
from pydantic import SecretStr

from alice.api.models import ApiSettings
from tests.api.test_api import AUTH, TOKEN, FakeRobot, png_bytes, serve_in_thread, template_image

PER_PEER = 4


@pytest.fixture(scope="module")
def limited() -> Iterator[tuple[int, FakeRobot]]:
    settings = ApiSettings(
        port=0,
        token=SecretStr(TOKEN),
        max_template_bytes=64 * 1024,
        max_connections_per_peer=PER_PEER,
        snapshot_max_age_s=0.0,
        template_upload_interval_s=0.0,
    )
    robot = FakeRobot()
    server, thread = serve_in_thread(robot, settings)
    assert server.bound_port is not None
    yield server.bound_port, robot
    server.should_exit = True
    thread.join(timeout=30)


def exchange(port: int, data: bytes, source: str = "127.0.0.1") -> bytes:
    """Send ``data``, read until the server closes (at most 10 s)."""
    with socket.create_connection(("127.0.0.1", port), 10, source_address=(source, 0)) as sock:
        sock.settimeout(10)
        sock.sendall(data)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
        return answer


def test_too_many_headers_are_431_naming_the_limit(limited: tuple[int, FakeRobot]) -> None:
    headers = "".join(f"X-H{i}: v\r\n" for i in range(100_000)).encode()
    answer = exchange(limited[0], b"GET /status HTTP/1.1\r\nHost: x\r\n" + headers + b"\r\n")
    assert answer.startswith(b"HTTP/1.1 431 "), answer[:200]
    assert b"more than 64 header lines" in answer and b"max_header_count" in answer


def test_a_huge_header_is_431_naming_the_limit(limited: tuple[int, FakeRobot]) -> None:
    big = b"X-Big: " + b"a" * 40_000 + b"\r\n"
    answer = exchange(limited[0], b"GET /status HTTP/1.1\r\nHost: x\r\n" + big + b"\r\n")
    assert answer.startswith(b"HTTP/1.1 431 "), answer[:200]
    assert b"16384 bytes" in answer and b"max_header_bytes" in answer


def test_a_declared_oversized_body_is_413_before_it_is_sent(
    limited: tuple[int, FakeRobot],
) -> None:
    head = b"PATCH /params HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " + TOKEN.encode()
    head += b"\r\nContent-Type: application/json\r\nContent-Length: 10000000\r\n\r\n"
    answer = exchange(limited[0], head)  # the ten million bytes never come
    assert answer.startswith(b"HTTP/1.1 413 "), answer[:200]
    assert b"10000000 bytes exceeds 65536 bytes ([api] max_json_bytes)" in answer


def test_too_many_multipart_parts_are_422_even_with_the_token(
    limited: tuple[int, FakeRobot],
) -> None:
    port, robot = limited
    robot.reset()
    files = {"file": ("t.png", png_bytes(template_image()), "image/png")}
    fields = {f"f{i}": "x" for i in range(10)}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as api:
        answer = api.post("/template", files=files, data=fields, headers=AUTH)
    assert answer.status_code == 422, answer.text
    assert "11 parts" in answer.json()["message"]
    assert "max_multipart_parts" in answer.json()["detail"][0]["msg"]
    assert robot.templates == []


def test_a_template_upload_takes_only_its_file_part(limited: tuple[int, FakeRobot]) -> None:
    # The schema says additionalProperties: false; a part the route does not know is a 422
    # naming it, and the template is not taken.
    port, robot = limited
    robot.reset()
    files = {"file": ("t.png", png_bytes(template_image()), "image/png")}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as api:
        answer = api.post("/template", files=files, data={"colour": "red"}, headers=AUTH)
        schema = api.get("/openapi.json").json()["components"]["schemas"]
    assert answer.status_code == 422, answer.text
    assert "unexpected part 'colour'" in answer.json()["message"]
    assert robot.templates == []
    body = schema["Body_post_template_template_post"]
    assert body["additionalProperties"] is False and body["maxProperties"] == 1


@pytest.mark.parametrize("authorised", [True, False], ids=["413-with-token", "401-without"])
def test_a_client_sending_its_whole_body_first_reads_the_refusal(
    limited: tuple[int, FakeRobot], authorised: bool
) -> None:
    # 3 MB against a 128 KiB limit: the server answers at once, then discards the rest so the
    # client, which writes everything before it reads, sees the answer and not a reset.
    big = b"\x89PNG\r\n\x1a\n" + bytes(3 * 1024 * 1024)
    expected = 413 if authorised else 401
    with httpx.Client(base_url=f"http://127.0.0.1:{limited[0]}", timeout=20) as api:
        for _ in range(5):
            answer = api.post(
                "/template",
                files={"file": ("t.png", big, "image/png")},
                headers=AUTH if authorised else {},
            )
            assert answer.status_code == expected, answer.text


def test_a_peer_past_its_connection_cap_is_told_so(limited: tuple[int, FakeRobot]) -> None:
    port = limited[0]
    held = [
        socket.create_connection(("127.0.0.1", port), 10, source_address=("127.0.0.9", 0))
        for _ in range(PER_PEER)
    ]
    try:
        answer = exchange(port, b"", source="127.0.0.9")  # told at once, before a request
        assert answer.startswith(b"HTTP/1.1 503 "), answer[:200]
        assert b"max_connections_per_peer" in answer
        other = exchange(
            port, b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
        )
        assert other.startswith(b"HTTP/1.1 200 ")  # another address is not affected
    finally:
        for sock in held:
            sock.close()


def test_template_uploads_are_taken_one_per_interval() -> None:
    settings = ApiSettings(port=0, token=SecretStr(TOKEN), template_upload_interval_s=30.0)
    robot = FakeRobot()
    server, thread = serve_in_thread(robot, settings)
    files = {"file": ("t.png", png_bytes(template_image()), "image/png")}
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.bound_port}", timeout=10) as api:
            assert api.post("/template", files=files, headers=AUTH).status_code == 202
            again = api.post("/template", files=files, headers=AUTH)
            assert again.status_code == 429, again.text
            assert "template_upload_interval_s" in again.json()["detail"]
            assert int(again.headers["retry-after"]) >= 1
            assert api.post("/template", files=files).status_code == 401  # the token first
    finally:
        server.should_exit = True
        thread.join(timeout=30)
    assert len(robot.templates) == 1
