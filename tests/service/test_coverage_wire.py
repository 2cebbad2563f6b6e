"""The coverage worker's frames: pure encode and decode, and every way bytes can be wrong."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from alice.learning.rough_sets import CoverageRequest, compute_nu_bar
from alice.service import coverage_wire as wire

ROWS = np.array([[0, 4, 0, 0.95], [5, 4, 0, 0.92], [10, 1, 3, 0.55]], dtype=np.float64)


def split(data: bytes) -> tuple[bytes, int, bytes]:
    kind, length = wire.parse_header(data[: wire.HEADER.size], wire.REPLIES | {wire.REQUEST})
    return kind, length, data[wire.HEADER.size :]


def test_a_request_and_its_result_survive_the_pipe() -> None:
    request = CoverageRequest(ROWS, tag="episode 3", previous_mean=0.4)
    kind, length, payload = split(wire.encode_request(request))
    assert (kind, length) == (wire.REQUEST, len(payload))
    back = wire.decode_request(payload)
    assert back.tag == "episode 3" and back.previous_mean == 0.4
    np.testing.assert_array_equal(back.rows, ROWS)
    result = compute_nu_bar(request)
    kind, _, payload = split(wire.encode_result(result))
    assert wire.decode_reply(kind, payload) == result


def test_an_error_frame_carries_its_message() -> None:
    kind, _, payload = split(wire.encode_error("EthogramError: row 3 holds NaN"))
    assert wire.decode_reply(kind, payload) == "EthogramError: row 3 holds NaN"


@pytest.mark.parametrize(
    ("header", "match"),
    [
        (b"RES1\x00", "is 12 bytes, got 5"),
        (b"HTTP/1.1 200", "expected a ERR1 or RES1 frame, got the bytes b'HTTP/1.1 200'"),
        (wire.REQUEST + (1).to_bytes(8, "big"), "expected a ERR1 or RES1 frame"),
        (wire.RESULT + (1 << 40).to_bytes(8, "big"), "announces 1099511627776 bytes"),
    ],
)
def test_a_header_that_is_not_a_reply_is_named(header: bytes, match: str) -> None:
    # mutant: parse_header without the length bound -> the last case passes -> fails
    with pytest.raises(wire.WireError, match=match):
        wire.parse_header(header, wire.REPLIES)


def test_a_payload_that_is_not_a_result_is_named() -> None:
    with pytest.raises(wire.WireError, match="holds a dict, not a CoverageResult"):
        wire.decode_reply(wire.RESULT, pickle.dumps({"nu_bar": 1.0}))
    with pytest.raises(wire.WireError, match="does not unpickle"):
        wire.decode_reply(wire.RESULT, b"\x80\x05garbage")
    with pytest.raises(wire.WireError, match="not a CoverageRequest"):
        wire.decode_request(pickle.dumps([1, 2, 3]))
