"""The coverage worker's frames: pure encode and decode, and every way bytes can be wrong."""

from __future__ import annotations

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
    # mutant: _unpack without its try (a raw JSONDecodeError/KeyError escapes) -> fails
    with pytest.raises(wire.WireError, match="does not hold a CoverageResult"):
        wire.decode_reply(wire.RESULT, wire._pack({"nu_bar": 1.0}, {}))
    with pytest.raises(wire.WireError, match="is not JSON \\+ arrays"):
        wire.decode_reply(wire.RESULT, b"\x80\x05garbage")
    with pytest.raises(wire.WireError, match="does not hold a CoverageRequest"):
        wire.decode_request(wire._pack({"tag": "x"}, {"rows": np.zeros((2, 3))}))


def test_a_payload_carries_data_only_never_objects() -> None:
    # an object array is refused by np.load(allow_pickle=False): no pickle on the pipe
    import io
    import json
    import struct

    head = json.dumps({"fields": {}, "arrays": ["rows"]}).encode()
    out = io.BytesIO()
    np.save(out, np.array([object()], dtype=object), allow_pickle=True)
    payload = struct.pack(">I", len(head)) + head + out.getvalue()
    with pytest.raises(wire.WireError, match="not JSON \\+ arrays"):
        wire.decode_request(payload)


def test_a_reference_request_and_its_descriptions_survive_the_pipe() -> None:
    from alice.learning.rough_sets import CoverageVariant

    first = compute_nu_bar(CoverageRequest(ROWS, variant=CoverageVariant.REFERENCE_SUM))
    request = CoverageRequest(
        ROWS, variant=CoverageVariant.REFERENCE_SUM, reference=first.lower_descriptions
    )
    back = wire.decode_request(wire.encode_request(request)[wire.HEADER.size :])
    np.testing.assert_array_equal(back.reference, request.reference)
    result = compute_nu_bar(back)
    payload = wire.encode_result(result)[wire.HEADER.size :]
    again = wire.decode_reply(wire.RESULT, payload)
    assert again == result
    np.testing.assert_array_equal(again.lower_descriptions, result.lower_descriptions)
