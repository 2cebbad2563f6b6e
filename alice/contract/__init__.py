"""The published contract: the JSON Schema of every record, as checked into the repository.

``alice/contract/v<N>/<Record>.json`` holds one JSON Schema (draft 2020-12) per record — the
telemetry records published on Zenoh and the control API's bodies — for schema number ``N``
(the ``"schema"`` field of the telemetry records), plus ``index.json`` listing them with where
each one is published and how often. The documents are generated from the pydantic models by
:mod:`alice.contract.build` (``python -m alice.contract --write``; ``--check`` fails when they,
or the field tables in docs/OPERATIONS.md, differ from the models).

This module only reads the files (standard library, imports nothing of alice), so the control
API and the telemetry publisher can both serve them without importing each other.
"""

from __future__ import annotations

import json
import re
from functools import cache
from pathlib import Path
from typing import Any

CONTRACT_DIR = Path(__file__).resolve().parent
INDEX = "index"
_VERSION_DIR = re.compile(r"^v([1-9][0-9]*)$")
RECORD_NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9]{0,63}$"  # a record's name: a class name
_NAME = re.compile(RECORD_NAME_PATTERN)


def versions(root: Path = CONTRACT_DIR) -> list[int]:
    """The schema numbers with a checked-in directory, oldest first."""
    found = [int(m.group(1)) for p in root.iterdir() if (m := _VERSION_DIR.match(p.name))]
    return sorted(found)


def version_dir(version: int, root: Path = CONTRACT_DIR) -> Path:
    return root / f"v{version}"


def current_version(root: Path = CONTRACT_DIR) -> int:
    """The newest schema number checked in (the one the robot publishes)."""
    found = versions(root)
    if not found:
        raise FileNotFoundError(f"no v<N> schema directory in {root}")
    return found[-1]


@cache
def documents(version: int | None = None) -> dict[str, bytes]:
    """Record name → its JSON Schema as stored (UTF-8 JSON), ``index`` included."""
    folder = version_dir(current_version() if version is None else version)
    return {p.stem: p.read_bytes() for p in sorted(folder.glob("*.json")) if _NAME.match(p.stem)}


def document(name: str, version: int | None = None) -> bytes | None:
    """One stored document (``index`` or a record name), or ``None`` if there is none."""
    return documents(version).get(name) if _NAME.match(name) else None


def index(version: int | None = None) -> dict[str, Any]:
    """The parsed ``index.json``: ``{"schema": N, "records": {name: {...}}}``."""
    raw = document(INDEX, version)
    if raw is None:
        raise FileNotFoundError(f"no {INDEX}.json for schema {version or current_version()}")
    data: dict[str, Any] = json.loads(raw)
    return data
