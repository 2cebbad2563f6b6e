"""Persistence of the learned tables: one ``<algorithm>.npz`` file per controller.

Each file holds the controller's tables (plain numeric arrays), ν̄ and a JSON metadata entry
(schema version, algorithm, episode/step counts, table shapes and dtypes). The format needs
no pickle: arrays are ``.npy`` members of a zip (``np.savez``) and are read back with
``allow_pickle=False``; the zip's CRC-32 of every member catches truncation and bit rot.

A save is atomic: a temporary file in the same directory is written and fsynced, renamed over
the old file, and the directory is fsynced, so a crash at any point leaves either the old or
the new file, never a mix. Save failures (disk full, read-only, permissions) come back as a
:class:`SaveResult` with the reason; the previous file stays as it was — except when only the
final directory fsync fails: the new file has then replaced the old one, but the rename may
not survive a power cut, and the reason says so.

A load validates everything (schema version, algorithm name, expected shapes and dtypes,
finite values). A file that fails is moved aside to ``<name>.corrupt-<UTC time>`` and the
reason is returned, so the daemon logs it and starts that controller fresh; it is never
silently overwritten. If it cannot be moved aside, saves of that algorithm are refused until
the operator deals with the file.

All methods do blocking file I/O (fsync can take tens of ms on an SD card): from the event
loop call them through ``asyncio.to_thread``.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
import tempfile
import tokenize
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
META_KEY = "meta"
MAX_FILE_BYTES = 64 * 1024 * 1024
_ZIP_STARTS = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header, or an empty archive
_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
_NUMERIC_KINDS = frozenset("biuf")
# numpy's stub types every keyword as its ``allow_pickle: bool``; the members are arrays.
_savez: Callable[..., None] = np.savez


class LoadStatus(IntEnum):
    """How a load went."""

    LOADED = 1  # valid file, tables returned
    MISSING = 2  # no file yet: start fresh
    REJECTED = 3  # invalid file, moved aside to ``moved_to``: start fresh
    UNREADABLE = 4  # file cannot be read or moved aside: start fresh, saves are refused


@dataclass(frozen=True, slots=True)
class TableSpec:
    """The shape and dtype a table must have to be accepted at load."""

    shape: tuple[int, ...]
    dtype: str = "float64"


@dataclass(frozen=True)
class LearnedTables:
    """One controller's learned state: its tables, ν̄ and how far it has come."""

    algorithm: str
    tables: Mapping[str, npt.NDArray[Any]]
    nu_bar: float = 0.0
    episodes: int = 0
    steps: int = 0
    extra: Mapping[str, str | int | float | bool] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class LoadResult:
    status: LoadStatus
    path: Path
    tables: LearnedTables | None = None
    reason: str = ""
    moved_to: Path | None = None


@dataclass(frozen=True, slots=True)
class SaveResult:
    ok: bool
    path: Path
    error: str = ""
    size_bytes: int = 0


class InvalidTablesError(ValueError):
    """A saved file does not hold what it should; the message says what is wrong."""


def _check_name(kind: str, name: str) -> None:
    if not _NAME.fullmatch(name) or name == META_KEY:
        raise ValueError(
            f"{kind} name must match [a-z][a-z0-9_]* (not {META_KEY!r}), found {name!r}"
        )


def _check_array(label: str, array: npt.NDArray[Any]) -> None:
    if array.dtype.kind not in _NUMERIC_KINDS:
        raise InvalidTablesError(f"{label} has non-numeric dtype {array.dtype}")
    if array.dtype.kind == "f" and not bool(np.isfinite(array).all()):
        raise InvalidTablesError(f"{label} holds NaN or infinite values")


def _metadata(learned: LearnedTables, saved_utc: str) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "algorithm": learned.algorithm,
        "nu_bar": float(learned.nu_bar),
        "episodes": int(learned.episodes),
        "steps": int(learned.steps),
        "saved_utc": saved_utc,
        "extra": dict(learned.extra),
        "tables": {
            name: {"shape": list(a.shape), "dtype": str(a.dtype)}
            for name, a in learned.tables.items()
        },
    }


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _parse_meta(raw: npt.NDArray[Any], algorithm: str) -> dict[str, Any]:
    if raw.dtype.kind != "U" or raw.shape != ():
        raise InvalidTablesError(f"{META_KEY!r} entry is not a text scalar")
    try:
        meta = json.loads(str(raw[()]))
    except json.JSONDecodeError as exc:
        raise InvalidTablesError(f"metadata is not valid JSON ({exc})") from None
    except RecursionError:
        raise InvalidTablesError("metadata is JSON nested too deeply to be ours") from None
    if not isinstance(meta, dict):
        raise InvalidTablesError("metadata is not a JSON object")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise InvalidTablesError(
            f"schema version {meta.get('schema_version')!r}, expected {SCHEMA_VERSION}"
        )
    if meta.get("algorithm") != algorithm:
        raise InvalidTablesError(f"holds algorithm {meta.get('algorithm')!r}, not {algorithm!r}")
    nu_bar = meta.get("nu_bar")
    if not isinstance(nu_bar, int | float) or not 0.0 <= float(nu_bar) <= 1.0:
        raise InvalidTablesError(f"nu_bar must be a number in [0, 1], found {nu_bar!r}")
    for key in ("episodes", "steps"):
        value = meta.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InvalidTablesError(f"{key} must be a non-negative integer, found {value!r}")
    extra = meta.get("extra", {})
    if not isinstance(meta.get("tables"), dict) or not isinstance(extra, dict):
        raise InvalidTablesError("metadata lacks the 'tables' / 'extra' objects")
    if not all(isinstance(v, str | int | float | bool) for v in extra.values()):
        raise InvalidTablesError("metadata 'extra' holds values that are not text or numbers")
    return meta


def _check_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> None:
    """Refuse what ``np.load`` would trip over, before it decompresses or allocates anything:
    encryption, exotic compression, and a ``.npy`` header whose shape needs more bytes than
    the member holds (a tiny file declaring a terabyte array). ``ValueError`` says which."""
    name = info.filename
    if info.flag_bits & 0x1:
        raise ValueError(f"member {name!r} is encrypted")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise ValueError(f"member {name!r} uses compression method {info.compress_type}")
    if not name.endswith(".npy"):
        raise ValueError(f"member {name!r} is not a .npy array")
    with archive.open(info) as member:
        magic = member.read(len(np.lib.format.MAGIC_PREFIX) + 2)
        if not magic.startswith(np.lib.format.MAGIC_PREFIX):
            return  # np.load hands such a member over as raw bytes: non-numeric, refused later
        version = (magic[-2], magic[-1])
        if version not in ((1, 0), (2, 0)):
            raise ValueError(f"member {name!r} is .npy version {version}, not 1.0/2.0")
        try:
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(member)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(member)
        except (tokenize.TokenError, SyntaxError, RecursionError) as exc:
            # numpy retries a header that does not parse through ``tokenize``, whose
            # errors are not ValueErrors (found by fuzz/fuzz_store.py)
            raise ValueError(f"member {name!r} has a malformed .npy header ({exc})") from None
        data_bytes = info.file_size - member.tell()
    if dtype.hasobject:
        raise ValueError(f"member {name!r} holds Python objects")
    declared_bytes = math.prod(shape) * dtype.itemsize
    if declared_bytes != data_bytes:
        raise ValueError(
            f"member {name!r} declares {dtype}{list(shape)} ({declared_bytes} bytes) "
            f"but holds {data_bytes} bytes"
        )


def _check_expected(
    tables: Mapping[str, npt.NDArray[Any]], expected: Mapping[str, TableSpec]
) -> None:
    if set(tables) != set(expected):
        raise InvalidTablesError(
            f"holds tables {sorted(tables)}, expected {sorted(expected)} "
            "(was it saved by a different configuration?)"
        )
    for name, spec in expected.items():
        array = tables[name]
        if array.shape != spec.shape or str(array.dtype) != spec.dtype:
            raise InvalidTablesError(
                f"table {name!r} is {array.dtype}{list(array.shape)}, expected "
                f"{spec.dtype}{list(spec.shape)} (was it saved by a different configuration?)"
            )


def read_tables(
    path: Path, algorithm: str, expected: Mapping[str, TableSpec] | None = None
) -> LearnedTables:
    """Read and validate one file; raise :class:`InvalidTablesError` if it is not valid.

    ``OSError`` (cannot open, permissions, I/O error) propagates unchanged. The file is read
    once and parsed in memory, so an ``OSError`` is about the file, never about its content
    (a corrupt zip directory makes ``zipfile`` seek before the start: EINVAL on a real file).
    """
    size_bytes = path.stat().st_size
    if size_bytes > MAX_FILE_BYTES:
        raise InvalidTablesError(f"file is {size_bytes} bytes, more than {MAX_FILE_BYTES}")
    with path.open("rb") as file:
        data = file.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise InvalidTablesError(f"file is more than {MAX_FILE_BYTES} bytes")
    try:
        if data[:4] not in _ZIP_STARTS:  # np.load picks its reader by these bytes
            raise ValueError("it does not start as a zip archive")
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            unpacked_bytes = sum(info.file_size for info in archive.infolist())
            if unpacked_bytes > MAX_FILE_BYTES:
                raise InvalidTablesError(f"unpacks to {unpacked_bytes} bytes, more than the limit")
            for info in archive.infolist():
                _check_member(archive, info)
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            members = {name: np.asarray(npz[name]) for name in npz.files}
    except (
        zipfile.BadZipFile,
        ValueError,
        EOFError,
        KeyError,
        NotImplementedError,
        zlib.error,
    ) as exc:
        if isinstance(exc, InvalidTablesError):
            raise
        raise InvalidTablesError(f"not a readable table archive ({exc})") from None
    if META_KEY not in members:
        raise InvalidTablesError(f"has no {META_KEY!r} entry")
    meta = _parse_meta(members.pop(META_KEY), algorithm)
    declared = meta["tables"]
    if set(declared) != set(members):
        raise InvalidTablesError(f"metadata lists {sorted(declared)}, file has {sorted(members)}")
    for name, array in members.items():
        _check_array(f"table {name!r}", array)
    if expected is not None:
        _check_expected(members, expected)
    return LearnedTables(
        algorithm=algorithm,
        tables=members,
        nu_bar=float(meta["nu_bar"]),
        episodes=meta["episodes"],
        steps=meta["steps"],
        extra=meta.get("extra", {}),
    )


def _utc_now() -> datetime:
    return datetime.now(UTC)


class NpzTableStore:
    """Saves and loads each controller's tables as ``<directory>/<algorithm>.npz``."""

    def __init__(self, directory: str | Path, now_utc: Callable[[], datetime] = _utc_now) -> None:
        self._directory = Path(directory)
        self._now_utc = now_utc
        self._blocked: dict[str, str] = {}

    @property
    def directory(self) -> Path:
        return self._directory

    def path_for(self, algorithm: str) -> Path:
        _check_name("algorithm", algorithm)
        return self._directory / f"{algorithm}.npz"

    def save(self, learned: LearnedTables) -> SaveResult:
        """Write ``learned`` atomically; a failure comes back as ``ok=False`` with the reason.

        Tables that could not be loaded again (NaN or infinite values, non-numeric dtypes,
        ν̄ outside [0, 1]) are not written: the previous file is worth more. Bad algorithm or
        table names raise ``ValueError`` (a bug upstream, not a run-time condition).
        """
        path = self.path_for(learned.algorithm)
        for name in learned.tables:
            _check_name("table", name)
        try:
            for name, array in learned.tables.items():
                _check_array(f"table {name!r}", np.asarray(array))
            if not 0.0 <= learned.nu_bar <= 1.0:
                raise InvalidTablesError(f"nu_bar must be in [0, 1], found {learned.nu_bar}")
        except InvalidTablesError as exc:
            return SaveResult(
                False, path, f"not saving {learned.algorithm}: {exc}; the previous file is kept"
            )
        if learned.algorithm in self._blocked:
            return SaveResult(False, path, self._blocked[learned.algorithm])
        meta = _metadata(learned, self._now_utc().isoformat(timespec="seconds"))
        arrays = {name: np.ascontiguousarray(a) for name, a in learned.tables.items()}
        tmp_name: str | None = None
        try:
            self._directory.mkdir(parents=True, exist_ok=True)
            fd, tmp_name = tempfile.mkstemp(
                dir=self._directory, prefix=f".{path.name}.", suffix=".tmp"
            )
            with os.fdopen(fd, "wb") as tmp:
                _savez(tmp, **{META_KEY: np.array(json.dumps(meta))}, **arrays)
                tmp.flush()
                os.fsync(tmp.fileno())
                size_bytes = tmp.tell()
            os.replace(tmp_name, path)
            tmp_name = None
        except OSError as exc:
            reason = exc.strerror or str(exc)
            return SaveResult(
                False,
                path,
                f"cannot save {learned.algorithm} tables to {path}: {reason}; the previous "
                "file (if any) is unchanged — free disk space or fix the directory's permissions",
            )
        finally:
            if tmp_name is not None:
                self._remove_quietly(Path(tmp_name))
        try:
            _fsync_dir(self._directory)
        except OSError as exc:
            reason = exc.strerror or str(exc)
            return SaveResult(
                False,
                path,
                f"saved {learned.algorithm} tables to {path}, replacing the previous file, but "
                f"the directory {self._directory} could not be synced ({reason}): a power cut "
                "now may bring the previous file back — check the disk (dmesg) and the "
                "filesystem",
                size_bytes=size_bytes,
            )
        return SaveResult(True, path, size_bytes=size_bytes)

    def load(self, algorithm: str, expected: Mapping[str, TableSpec] | None = None) -> LoadResult:
        """Load and validate ``algorithm``'s tables; never raises for a bad file."""
        path = self.path_for(algorithm)
        self._remove_stale_temporaries(path)
        if not path.exists():
            return LoadResult(LoadStatus.MISSING, path, reason="no saved tables yet")
        try:
            learned = read_tables(path, algorithm, expected)
        except InvalidTablesError as exc:
            return self._reject(algorithm, path, str(exc))
        except OSError as exc:
            reason = f"cannot read {path}: {exc.strerror or exc}"
            self._blocked[algorithm] = f"{reason}; refusing to overwrite it — fix or remove it"
            log.error("%s; starting %s fresh and not saving it", reason, algorithm)
            return LoadResult(LoadStatus.UNREADABLE, path, reason=reason)
        self._blocked.pop(algorithm, None)
        return LoadResult(LoadStatus.LOADED, path, tables=learned)

    def _reject(self, algorithm: str, path: Path, problem: str) -> LoadResult:
        stamp = self._now_utc().strftime("%Y%m%dT%H%M%SZ")
        moved_to = path.with_name(f"{path.name}.corrupt-{stamp}")
        suffix = 1
        while moved_to.exists():
            suffix += 1
            moved_to = path.with_name(f"{path.name}.corrupt-{stamp}-{suffix}")
        reason = f"{path} is not valid: {problem}"
        try:
            os.rename(path, moved_to)
        except OSError as exc:
            self._blocked[algorithm] = (
                f"{reason}, and it cannot be moved aside ({exc.strerror or exc}); "
                "refusing to overwrite it — move or delete it by hand"
            )
            log.error("%s", self._blocked[algorithm])
            return LoadResult(LoadStatus.UNREADABLE, path, reason=self._blocked[algorithm])
        log.error("%s; moved it to %s and starting %s fresh", reason, moved_to.name, algorithm)
        return LoadResult(LoadStatus.REJECTED, path, reason=reason, moved_to=moved_to)

    def _remove_stale_temporaries(self, path: Path) -> None:
        if not self._directory.is_dir():
            return
        for stale in self._directory.glob(f".{path.name}.*.tmp"):
            log.warning("removing %s left by an interrupted save", stale.name)
            self._remove_quietly(stale)

    @staticmethod
    def _remove_quietly(path: Path) -> None:
        try:
            path.unlink()
        except OSError as exc:
            log.warning("cannot remove temporary file %s: %s", path, exc)
