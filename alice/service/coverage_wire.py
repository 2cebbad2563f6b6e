"""The coverage worker's pipe protocol: length-prefixed frames, pure functions only.

The daemon writes a request frame to the worker's stdin and reads one reply frame from its
stdout. A frame is a 12-byte header, its kind (4 ASCII bytes) and its payload's length (an
unsigned 64-bit big-endian integer), followed by the payload:

* ``REQ1``: a ``CoverageRequest`` (daemon → worker);
* ``RES1``: a ``CoverageResult`` (worker → daemon);
* ``ERR1``: a UTF-8 message: the computation raised (worker → daemon).

A request or result payload is data only, never code or objects: a 4-byte big-endian length,
that many bytes of JSON (the scalar fields, and which arrays follow), then each array in
``.npy`` format, read back with ``allow_pickle=False``. (Pickle would do between two processes
of one install, but nothing in alice deserialises objects from a pipe or a socket:
``tests/fuzz/test_telemetry_hostile.py`` keeps it so.) Anything else on the pipe (a stray
print, a truncated frame, a foreign program) is a ``WireError`` naming what was read, never a
wait for bytes that will not come.
"""

from __future__ import annotations

import io
import json
import struct
from typing import Any

import numpy as np
import numpy.typing as npt

from alice.errors import AliceError
from alice.learning.rough_sets import (
    CoverageRequest,
    CoverageResult,
    CoverageVariant,
    Probe,
    ThresholdMode,
)

HEADER = struct.Struct(">4sQ")  # kind, payload length
_LENGTH = struct.Struct(">I")  # of a payload's JSON part
REQUEST = b"REQ1"
RESULT = b"RES1"
ERROR = b"ERR1"
REPLIES = frozenset({RESULT, ERROR})
# A request of 10 M ethogram rows is ~320 MB of float64; anything past this is not a frame.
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


def _pack(fields: dict[str, Any], arrays: dict[str, npt.NDArray[Any] | None]) -> bytes:
    present = {name: value for name, value in arrays.items() if value is not None}
    head = json.dumps({"fields": fields, "arrays": list(present)}).encode("utf-8")
    out = io.BytesIO()
    out.write(_LENGTH.pack(len(head)))
    out.write(head)
    for value in present.values():
        np.save(out, np.ascontiguousarray(value), allow_pickle=False)
    return out.getvalue()


def _unpack(payload: bytes, what: str) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    try:
        (n,) = _LENGTH.unpack_from(payload)
        head = json.loads(payload[_LENGTH.size : _LENGTH.size + n].decode("utf-8"))
        fields, names = head["fields"], head["arrays"]
        if not isinstance(fields, dict) or not isinstance(names, list):
            raise TypeError("fields must be an object and arrays a list")
        data = io.BytesIO(payload[_LENGTH.size + n :])
        arrays = {str(name): np.load(data, allow_pickle=False) for name in names}
    except Exception as exc:
        raise WireError(f"a {what} frame's payload is not JSON + arrays: {exc!r}") from None
    return fields, arrays


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


def encode_request(request: CoverageRequest) -> bytes:
    fields = {
        "variant": int(request.variant),
        "probes": [int(p) for p in request.probes],
        "reward_bins": int(request.reward_bins),
        "threshold_mode": int(request.threshold_mode),
        "threshold_value": float(request.threshold_value),
        "previous_mean": _optional_float(request.previous_mean),
        "tag": request.tag,
    }
    arrays = {"rows": request.rows, "reference": request.reference}
    return frame(REQUEST, _pack(fields, arrays))


def encode_result(result: CoverageResult) -> bytes:
    fields = {
        "nu_bar": float(result.nu_bar),
        "variant": int(result.variant),
        **{
            name: int(getattr(result, name))
            for name in (
                "n_rows",
                "n_classes",
                "n_acceptable",
                "lower_size",
                "lower_classes",
                "upper_size",
                "boundary_size",
            )
        },
        "threshold": _optional_float(result.threshold),
        "mean_reward": _optional_float(result.mean_reward),
        "tag": result.tag,
    }
    return frame(RESULT, _pack(fields, {"lower_descriptions": result.lower_descriptions}))


def encode_error(message: str) -> bytes:
    return frame(ERROR, message.encode("utf-8", errors="replace"))


def decode_request(payload: bytes) -> CoverageRequest:
    fields, arrays = _unpack(payload, REQUEST.decode())
    try:
        return CoverageRequest(
            arrays["rows"],
            variant=CoverageVariant(fields["variant"]),
            probes=tuple(Probe(p) for p in fields["probes"]),
            reward_bins=int(fields["reward_bins"]),
            threshold_mode=ThresholdMode(fields["threshold_mode"]),
            threshold_value=float(fields["threshold_value"]),
            previous_mean=_optional_float(fields["previous_mean"]),
            tag=str(fields["tag"]),
            reference=arrays.get("reference"),
        )
    except AliceError:
        raise  # the request's own check (e.g. EthogramError): the worker answers it
    except Exception as exc:
        raise WireError(f"a REQ1 frame does not hold a CoverageRequest: {exc!r}") from None


def decode_reply(kind: bytes, payload: bytes) -> CoverageResult | str:
    """A ``CoverageResult``, or the worker's error message (a ``str``) for an ``ERR1`` frame."""
    if kind == ERROR:
        return payload.decode("utf-8", errors="replace")
    fields, arrays = _unpack(payload, RESULT.decode())
    try:
        return CoverageResult(
            nu_bar=float(fields["nu_bar"]),
            variant=CoverageVariant(fields["variant"]),
            n_rows=int(fields["n_rows"]),
            n_classes=int(fields["n_classes"]),
            n_acceptable=int(fields["n_acceptable"]),
            lower_size=int(fields["lower_size"]),
            lower_classes=int(fields["lower_classes"]),
            upper_size=int(fields["upper_size"]),
            boundary_size=int(fields["boundary_size"]),
            threshold=_optional_float(fields["threshold"]),
            mean_reward=_optional_float(fields["mean_reward"]),
            tag=str(fields["tag"]),
            lower_descriptions=arrays.get("lower_descriptions"),
        )
    except Exception as exc:
        raise WireError(f"a RES1 frame does not hold a CoverageResult: {exc!r}") from None
