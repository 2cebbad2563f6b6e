"""The coverage worker's pipe protocol: length-prefixed frames, pure functions only.

The daemon writes a request frame to the worker's stdin and reads one reply frame from its
stdout. A frame is a 12-byte header, its kind (4 ASCII bytes) and its payload's length (an
unsigned 64-bit big-endian integer), followed by the payload:

* ``REQ1``: a pickled ``CoverageRequest`` (daemon → worker);
* ``RES1``: a pickled ``CoverageResult`` (worker → daemon);
* ``ERR1``: a UTF-8 message: the computation raised (worker → daemon).

Both ends are the same installation (the worker is the daemon's own child, started from the
same interpreter and venv), so pickle is a safe and complete encoding of the two dataclasses.
Anything else on the pipe (a stray print, a truncated frame, a foreign program) is a
``WireError`` naming what was read, never a wait for bytes that will not come.
"""

from __future__ import annotations

import pickle
import struct

from alice.errors import AliceError
from alice.learning.rough_sets import CoverageRequest, CoverageResult

HEADER = struct.Struct(">4sQ")  # kind, payload length
REQUEST = b"REQ1"
RESULT = b"RES1"
ERROR = b"ERR1"
REPLIES = frozenset({RESULT, ERROR})
# A request of 10 M ethogram rows pickles to ~320 MB; anything past this is not a frame.
MAX_PAYLOAD = 1 << 32


class WireError(AliceError):
    """Bytes on the coverage worker's pipe that are not a frame of the protocol."""


def frame(kind: bytes, payload: bytes) -> bytes:
    """One frame: the header for ``kind`` and ``payload``, then ``payload``."""
    return HEADER.pack(kind, len(payload)) + payload


def parse_header(header: bytes, expected: frozenset[bytes]) -> tuple[bytes, int]:
    """(kind, payload length) of a frame header, checked against the ``expected`` kinds."""
    if len(header) != HEADER.size:
        raise WireError(f"a frame header is {HEADER.size} bytes, got {len(header)}: {header!r}")
    kind, length = HEADER.unpack(header)
    if kind not in expected:
        wanted = " or ".join(sorted(k.decode() for k in expected))
        raise WireError(f"expected a {wanted} frame, got the bytes {header!r}")
    if length > MAX_PAYLOAD:
        raise WireError(
            f"a {kind.decode()} frame announces {length} bytes, more than the {MAX_PAYLOAD} a"
            " frame may hold"
        )
    return kind, length


def encode_request(request: CoverageRequest) -> bytes:
    return frame(REQUEST, pickle.dumps(request, protocol=pickle.HIGHEST_PROTOCOL))


def encode_result(result: CoverageResult) -> bytes:
    return frame(RESULT, pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))


def encode_error(message: str) -> bytes:
    return frame(ERROR, message.encode("utf-8", errors="replace"))


def _unpickle(payload: bytes, expected: type[object], what: str) -> object:
    try:
        value = pickle.loads(payload)  # our own child process, from the same install
    except Exception as exc:
        raise WireError(f"a {what} frame's payload does not unpickle: {exc!r}") from None
    if not isinstance(value, expected):
        raise WireError(f"a {what} frame holds a {type(value).__name__}, not a {expected.__name__}")
    return value


def decode_request(payload: bytes) -> CoverageRequest:
    value = _unpickle(payload, CoverageRequest, REQUEST.decode())
    assert isinstance(value, CoverageRequest)
    return value


def decode_reply(kind: bytes, payload: bytes) -> CoverageResult | str:
    """A ``CoverageResult``, or the worker's error message (a ``str``) for an ``ERR1`` frame."""
    if kind == ERROR:
        return payload.decode("utf-8", errors="replace")
    value = _unpickle(payload, CoverageResult, RESULT.decode())
    assert isinstance(value, CoverageResult)
    return value
