"""Fuzzing the saved-table loader with real files.

``NpzTableStore.load`` must never raise for a bad file: it returns LOADED only for a file
that is exactly right, otherwise REJECTED with a reason, the file moved aside byte for byte
(never overwritten, never deleted). Inputs: random mutations of a real saved file, and
archives built member by member with wrong names, shapes, dtypes, NaN, forged huge
dimensions and bad metadata, judged by an oracle written from the store's documented rules.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from alice.service.store import LearnedTables, LoadStatus, NpzTableStore, TableSpec

SPECS = {"q": TableSpec((9, 12)), "visits": TableSpec((9,), "int64")}
SLOW_OK = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
GOOD_META = {
    "schema_version": 1,
    "algorithm": "q_learning",
    "nu_bar": 0.25,
    "episodes": 3,
    "steps": 15,
    "saved_utc": "2026-12-14T06:30:00+00:00",
    "extra": {},
    "tables": {"q": {}, "visits": {}},
}


def good_file_bytes(tmp_path: Path) -> bytes:
    q = np.linspace(-1.0, 1.0, 108).reshape(9, 12)
    visits = np.arange(9, dtype=np.int64)
    store = NpzTableStore(tmp_path / "seed")
    result = store.save(LearnedTables("q_learning", {"q": q, "visits": visits}, 0.25, 3, 15))
    assert result.ok
    return result.path.read_bytes()


def npy_bytes(array: np.ndarray[Any, Any]) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


def forged_npy(shape: tuple[int, ...], dtype: str, data: bytes) -> bytes:
    """A .npy member whose header declares ``shape`` whatever ``data`` really holds."""
    buffer = io.BytesIO()
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(buffer, header)
    return buffer.getvalue() + data


def archive(members: dict[str, bytes], compression: int = zipfile.ZIP_STORED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=compression) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buffer.getvalue()


def assert_load_is_safe(directory: Path, data: bytes) -> LoadStatus:
    """Write ``data`` as the saved file, load it, check the store's promises."""
    path = directory / "q_learning.npz"
    path.write_bytes(data)
    store = NpzTableStore(directory)
    result = store.load("q_learning", SPECS)  # must not raise, whatever the bytes
    if result.status is LoadStatus.LOADED:
        assert result.tables is not None and path.read_bytes() == data
        for name, spec in SPECS.items():
            table = result.tables.tables[name]
            assert table.shape == spec.shape and str(table.dtype) == spec.dtype
            assert np.isfinite(table).all()
        assert 0.0 <= result.tables.nu_bar <= 1.0
        return result.status
    assert result.status is LoadStatus.REJECTED, result
    assert result.reason and str(path) in result.reason
    assert result.moved_to is not None and not path.exists()
    assert result.moved_to.read_bytes() == data  # moved aside byte for byte
    # the next save writes a fresh file and leaves the rejected one alone
    fresh = LearnedTables("q_learning", {"q": np.zeros((9, 12)), "visits": np.zeros(9, np.int64)})
    assert store.save(fresh).ok
    assert result.moved_to.read_bytes() == data
    assert store.load("q_learning", SPECS).status is LoadStatus.LOADED
    for leftover in directory.iterdir():
        leftover.unlink()
    return result.status


mutations = st.lists(
    st.tuples(
        st.sampled_from(["flip", "cut", "insert", "truncate", "splice"]),
        st.integers(0, 10**6),
        st.binary(min_size=1, max_size=16),
    ),
    min_size=1,
    max_size=6,
)


def mutate(data: bytes, steps: list[tuple[str, int, bytes]]) -> bytes:
    out = bytearray(data)
    for kind, position, blob in steps:
        at = position % (len(out) + 1)
        if kind == "flip" and at < len(out):
            out[at] ^= blob[0] or 1
        elif kind == "cut":
            del out[at : at + len(blob)]
        elif kind == "insert":
            out[at:at] = blob
        elif kind == "truncate":
            del out[at:]
        elif kind == "splice":
            out[at : at + len(blob)] = blob
    return bytes(out)


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(mutations)
def test_mutated_saved_files_load_or_are_moved_aside(
    tmp_path: Path, steps: list[tuple[str, int, bytes]]
) -> None:
    data = mutate(good_file_bytes(tmp_path), steps)
    (tmp_path / "store").mkdir(exist_ok=True)
    assert_load_is_safe(tmp_path / "store", data)


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(st.binary(max_size=600))
def test_garbage_is_moved_aside(tmp_path: Path, data: bytes) -> None:
    assert assert_load_is_safe(tmp_path, data) is LoadStatus.REJECTED


# -- archives built member by member, judged by an oracle ---------------------------------

DTYPES = ["float64", "int64", "float32", ">f8", "bool", "complex128", "<U3", "|S2", "object"]
SHAPES = [(9, 12), (9,), (12, 9), (108,), (), (0,), (9, 12, 1), (1, 9)]


@st.composite
def table_members(draw: st.DrawFn) -> tuple[dict[str, bytes], bool]:
    """Members for ``q`` and ``visits`` (or wrong names), and whether they are acceptable."""
    members: dict[str, bytes] = {}
    valid = True
    names = draw(st.sampled_from([("q", "visits"), ("q",), ("q", "visits", "v"), ("q", "x")]))
    valid &= set(names) == set(SPECS)
    for name in names:
        dtype = draw(st.sampled_from(DTYPES))
        shape = draw(st.sampled_from(SHAPES))
        spec = SPECS.get(name)
        valid &= spec is not None and (shape, dtype) == (spec.shape, spec.dtype)
        array = np.empty(shape, object) if dtype == "object" else np.ones(shape, dtype)
        poison = draw(st.sampled_from([None, np.nan, np.inf, -np.inf]))
        if poison is not None and array.dtype.kind in "fc" and array.size:
            array.flat[draw(st.integers(0, array.size - 1))] = poison
            valid = False
        if draw(st.booleans()) and dtype != "object":
            huge = draw(st.sampled_from([(10**12,), (2**31, 2**31), (9, 10**9)]))
            members[f"{name}.npy"] = forged_npy(huge, np.dtype(dtype).str, array.tobytes())
            valid = False
        else:
            members[f"{name}.npy"] = npy_bytes(array)
    return members, valid


@st.composite
def metadata(draw: st.DrawFn) -> tuple[bytes | None, bool]:
    meta: dict[str, Any] = dict(GOOD_META)
    valid = True
    for key, bad in (
        ("schema_version", [2, 0, "1", None]),
        ("algorithm", ["sarsa", "", None]),
        ("nu_bar", [-0.1, 1.5, "0.5", None, float("nan")]),
        ("episodes", [-1, 2.5, "3", None]),
        ("steps", [-5, None]),
        ("extra", [[], {"a": {"b": 1}}, {"a": [1]}]),
        ("tables", [[], None]),
    ):
        if draw(st.integers(0, 9)) == 0:
            meta[key] = draw(st.sampled_from(bad))
            valid = False
    text = json.dumps(meta)
    form = draw(st.sampled_from(["ok", "ok", "ok", "missing", "deep", "not-json", "bytes"]))
    if form == "missing":
        return None, False
    if form == "deep":
        text = "[" * 50_000 + "]" * 50_000
    elif form == "not-json":
        text = text[: len(text) // 2]
    if form == "bytes":
        return npy_bytes(np.array(text.encode())), False
    return npy_bytes(np.array(text)), valid and form == "ok"


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=SLOW_OK)
@given(table_members(), metadata(), st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
def test_built_archives_load_exactly_when_valid(
    tmp_path: Path,
    tables: tuple[dict[str, bytes], bool],
    meta: tuple[bytes | None, bool],
    compression: int,
) -> None:
    members, tables_ok = tables
    meta_bytes, meta_ok = meta
    if meta_bytes is not None:
        members = {"meta.npy": meta_bytes, **members}
    status = assert_load_is_safe(tmp_path, archive(members, compression))
    expected = LoadStatus.LOADED if tables_ok and meta_ok else LoadStatus.REJECTED
    assert status is expected


def good_members() -> dict[str, bytes]:
    return {
        "meta.npy": npy_bytes(np.array(json.dumps(GOOD_META))),
        "q.npy": npy_bytes(np.zeros((9, 12))),
        "visits.npy": npy_bytes(np.zeros(9, np.int64)),
    }


def with_flags(data: bytes, compress_type: int | None = None, encrypted: bool = False) -> bytes:
    """Rewrite every local and central header's method / encryption flag."""
    out = bytearray(data)
    for signature, flag_at, method_at in ((b"PK\x03\x04", 6, 8), (b"PK\x01\x02", 8, 10)):
        at = out.find(signature)
        while at >= 0:
            if encrypted:
                out[at + flag_at] |= 1
            if compress_type is not None:
                out[at + method_at : at + method_at + 2] = compress_type.to_bytes(2, "little")
            at = out.find(signature, at + 4)
    return bytes(out)


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        # regressions: each of these escaped load() as an exception before the fix
        ("huge-dims", "declares float64[1000000000000]"),  # MemoryError
        ("deep-meta", "nested too deeply"),  # RecursionError
        ("npy-then-zip", "does not start as a zip archive"),  # TypeError
        ("compression-99", "compression method 99"),  # NotImplementedError
        ("bzip2", "compression method 12"),  # OSError / bz2 error
        ("encrypted", "is encrypted"),  # RuntimeError
        ("bad-deflate", "not a readable table archive"),  # zlib.error
        ("nested-extra", "'extra' holds values that are not text or numbers"),  # accepted
        ("directory-offset", "not a readable table archive"),  # OSError: file "unreadable"
        ("zip-version-7.5", "zip file version 7.5"),  # NotImplementedError (found by atheris)
        ("npy-header-unclosed", "malformed .npy header"),  # TokenError (found by atheris)
    ],
)
def test_files_that_crashed_the_loader_are_rejected(tmp_path: Path, kind: str, reason: str) -> None:
    members = good_members()
    if kind == "huge-dims":
        members["q.npy"] = forged_npy((10**12,), "<f8", bytes(64))
        data = archive(members)
    elif kind == "deep-meta":
        members["meta.npy"] = npy_bytes(np.array("[" * 100_000 + "]" * 100_000))
        data = archive(members)
    elif kind == "npy-then-zip":
        data = npy_bytes(np.zeros(3)) + archive(members)
    elif kind == "compression-99":
        data = with_flags(archive(members), compress_type=99)
    elif kind == "bzip2":
        data = archive(members, zipfile.ZIP_BZIP2)
    elif kind == "encrypted":
        data = with_flags(archive(members), encrypted=True)
    elif kind == "bad-deflate":
        raw = bytearray(archive(members, zipfile.ZIP_DEFLATED))
        start = raw.find(b"meta.npy") + len(b"meta.npy")
        raw[start + 5 : start + 40] = b"\xff" * 35
        data = bytes(raw)
    elif kind == "npy-header-unclosed":
        header = b"{'descr': '<f8', 'fortran_order': False, 'shape': ((9, 12),}"
        header = header.ljust(118) + b"\n"  # magic (6) + version (2) + length (2) + 118 = 128
        members["q.npy"] = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header
        data = archive(members)
    elif kind == "zip-version-7.5":
        raw = bytearray(archive(members))
        central = raw.find(b"PK\x01\x02")
        raw[central + 6] = 75  # "version needed to extract" of the first member: 7.5
        data = bytes(raw)
    elif kind == "directory-offset":
        raw = bytearray(archive(members))
        end_record = raw.rfind(b"PK\x05\x06")
        raw[end_record + 17] ^= 0x40  # central directory offset + 16 KiB: seeks before byte 0
        data = bytes(raw)
    else:
        meta = dict(GOOD_META, extra={"note": {"nested": [1, 2]}})
        members["meta.npy"] = npy_bytes(np.array(json.dumps(meta)))
        data = archive(members)
    path = tmp_path / "q_learning.npz"
    path.write_bytes(data)
    result = NpzTableStore(tmp_path).load("q_learning", SPECS)
    assert result.status is LoadStatus.REJECTED and reason in result.reason
    assert result.moved_to is not None and result.moved_to.read_bytes() == data


def test_a_forged_header_never_allocates_what_it_declares(tmp_path: Path) -> None:
    # 2**31 × 2**31 float64 is 32 EiB: any attempt to allocate it fails at once
    members = good_members()
    members["q.npy"] = forged_npy((2**31, 2**31), "<f8", bytes(8))
    (tmp_path / "q_learning.npz").write_bytes(archive(members))
    loaded = NpzTableStore(tmp_path).load("q_learning", SPECS)
    assert loaded.status is LoadStatus.REJECTED
    # 2**31 · 2**31 · 8 bytes, worked out by hand: 2**65 = 36893488147419103232
    assert "(36893488147419103232 bytes) but holds 8 bytes" in loaded.reason
