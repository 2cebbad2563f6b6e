"""Generate the contract from the pydantic models: JSON Schema files and the docs' field tables.

:data:`RECORDS` names every record of the contract — the four telemetry records and the
control API's bodies — with where it travels and how often. From it come

* ``alice/contract/v<N>/<Record>.json``: the record's JSON Schema (draft 2020-12). A record
  the robot *sends* is described as sent: every field is ``required`` (the robot always
  writes every field, ``null`` where a value is not known), so the schema also says which
  fields may be null. A request body the robot *receives* is described as accepted (fields
  with defaults are optional). Each document carries ``x-alice``: the schema number, the
  Zenoh key or HTTP routes, the rate.
* ``index.json``: the records with the same facts, and where the documents are served.
* the field tables in docs/OPERATIONS.md, between ``<!-- contract:begin <Record> -->`` and
  ``<!-- contract:end <Record> -->``: field, type, unit (from the name's suffix), whether it
  may be null, meaning.

``python -m alice.contract --check`` exits 1 when the checked-in files or the tables differ
from what the models give; ``--write`` regenerates them. This module imports the models of
both the telemetry and the API packages, so nothing else in ``alice`` imports it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel
from pydantic.json_schema import GenerateJsonSchema
from pydantic_core import core_schema

from alice.api.models import (
    Ack,
    ControllerChoice,
    ControllerState,
    FrameOverlay,
    ParamsPatch,
    Problem,
    TemplateAccepted,
)
from alice.contract import CONTRACT_DIR, INDEX, version_dir
from alice.control import Health, Params, Region, Status
from alice.telemetry.schema import (
    HEALTH_COMPONENTS,
    SCHEMA_VERSION,
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    StateRecord,
)

DRAFT = "https://json-schema.org/draft/2020-12/schema"
DOCS = CONTRACT_DIR.parents[1] / "docs" / "OPERATIONS.md"
ROBOT_KEY = "alice/{robot_id}"


@dataclass(frozen=True)
class Record:
    """One record of the contract: its model and where and how often it travels."""

    model: type[BaseModel]
    sent: bool  # True: the robot writes it; False: a request body the robot reads
    rate: str
    zenoh: str | None = None  # key expression, ``{robot_id}`` for the robot's id
    zenoh_part: Literal["payload", "attachment"] = "payload"
    http: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return self.model.__name__


_STATE_RATE = (
    "once per located camera frame (the controller steps once per frame, not per 20 ms "
    "servo cycle): ~29 Hz with the default 30 fps simulated camera; none while no template "
    "is set or when the frame is older than [loop] max_target_age_ms"
)
RECORDS: tuple[Record, ...] = (
    Record(StateRecord, True, _STATE_RATE, zenoh=f"{ROBOT_KEY}/state"),
    Record(
        FrameInfo,
        True,
        "[telemetry] frame_rate_hz (default 10 Hz); the JPEG payload is 8–9 KiB at the "
        "default 640×480, quality 80, in simulation",
        zenoh=f"{ROBOT_KEY}/frame",
        zenoh_part="attachment",
    ),
    Record(EpisodeRecord, True, "one per finished episode", zenoh=f"{ROBOT_KEY}/episode"),
    Record(
        HealthRecord,
        True,
        "every [loop] health_period_s (default 1 s)",
        zenoh=f"{ROBOT_KEY}/health",
    ),
    Record(Status, True, "", http=("GET /status → 200",)),
    Record(Health, True, "", http=("GET /health → 200 (ok) or 503 (not ok)",)),
    Record(
        ControllerState,
        True,
        "",
        http=("GET /controller → 200", "PUT /controller → 200"),
    ),
    Record(ControllerChoice, False, "", http=("PUT /controller (body)",)),
    Record(Params, True, "", http=("GET /params → 200", "PATCH /params → 200")),
    Record(ParamsPatch, False, "", http=("PATCH /params (body)",)),
    Record(
        Region,
        True,
        "",
        http=("POST /template/lock (optional body)", "POST /template/lock → 202"),
    ),
    Record(TemplateAccepted, True, "", http=("POST /template → 202",)),
    Record(
        Ack,
        True,
        "",
        http=(
            "POST /episode/end → 202",
            "POST /servos/centre → 202",
            "POST /servos/park → 202",
        ),
    ),
    Record(FrameOverlay, True, "", http=("GET /frame/overlay → 200",)),
    Record(Problem, True, "", http=("401, 409, 413 and 503 answers",)),
)


class _AsSent(GenerateJsonSchema):
    """Serialization-mode schemas list every field as required: the robot writes them all."""

    def field_is_required(
        self,
        field: core_schema.ModelField | core_schema.DataclassField | core_schema.TypedDictField,
        total: bool,
    ) -> bool:
        return self.mode == "serialization" or super().field_is_required(field, total)


def _x_alice(record: Record) -> dict[str, Any]:
    out: dict[str, Any] = {"schema": SCHEMA_VERSION, "sent_by_robot": record.sent}
    if record.zenoh is not None:
        out["zenoh"] = {"key": record.zenoh, "part": record.zenoh_part}
    if record.http:
        out["http"] = list(record.http)
    out["rate"] = record.rate
    return out


def json_schema(record: Record) -> dict[str, Any]:
    """The JSON Schema document of one record."""
    mode: Literal["validation", "serialization"] = "serialization" if record.sent else "validation"
    body = record.model.model_json_schema(by_alias=True, mode=mode, schema_generator=_AsSent)
    return {
        "$schema": DRAFT,
        "$id": f"urn:alice:schema:{SCHEMA_VERSION}:{record.name}",
        **body,
        "x-alice": _x_alice(record),
    }


def index_document() -> dict[str, Any]:
    """What ``GET /schemas`` answers and ``index.json`` holds."""
    return {
        "schema": SCHEMA_VERSION,
        "documents": {
            "http": "/schemas/{record}",
            "zenoh": ROBOT_KEY + "/schema/{record}",
            "repository": f"alice/contract/v{SCHEMA_VERSION}/{{record}}.json",
        },
        "records": {
            r.name: {"title": _first_line(r.model.__doc__), **_x_alice(r)} for r in RECORDS
        },
    }


def _first_line(doc: str | None) -> str:
    """A docstring's first paragraph on one line, reST literals as Markdown ones."""
    text = (doc or "").strip().split("\n\n", 1)[0]
    return " ".join(text.split()).replace("``", "`")


def dumps(document: dict[str, Any]) -> str:
    """The stored form: sorted keys would scramble field order, so insertion order, indent 2."""
    return json.dumps(document, indent=2, ensure_ascii=False) + "\n"


def expected_files() -> dict[str, str]:
    """File name → content of the current version's directory."""
    files = {f"{r.name}.json": dumps(json_schema(r)) for r in RECORDS}
    files[f"{INDEX}.json"] = dumps(index_document())
    return files


# ---------------------------------------------------------------------- field tables
_UNITS = (
    ("_ms", "ms"),
    ("_s", "s"),
    ("_us", "µs"),
    ("_px", "px"),
    ("_hz", "Hz"),
    ("_steps", "steps"),
    ("_bytes", "bytes"),
)
_TYPES = {"integer": "int", "number": "float", "string": "string", "boolean": "bool"}


@dataclass(frozen=True)
class Row:
    field: str
    type: str
    unit: str
    nullable: bool
    required: bool
    meaning: str


def _unit(name: str) -> str:
    return next((unit for suffix, unit in _UNITS if name.endswith(suffix)), "")


def _resolve(node: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    ref = node.get("$ref")
    if isinstance(ref, str) and ref.startswith("#/$defs/"):
        return {
            **defs[ref.removeprefix("#/$defs/")],
            **{k: v for k, v in node.items() if k != "$ref"},
        }
    return node


def _split_null(node: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    options = node.get("anyOf")
    if isinstance(options, list) and {"type": "null"} in options:
        rest = [o for o in options if o != {"type": "null"}]
        core = rest[0] if len(rest) == 1 else {"anyOf": rest}
        return {**core, **{k: v for k, v in node.items() if k not in ("anyOf", "default")}}, True
    return node, False


def _type_text(node: dict[str, Any], defs: dict[str, Any]) -> str:
    if "enum" in node:
        return " \\| ".join(f"`{v}`" for v in node["enum"])
    if "const" in node:
        return f"`{node['const']}`"
    if "anyOf" in node:
        return " or ".join(_type_text(_resolve(o, defs), defs) for o in node["anyOf"])
    kind = node.get("type")
    if kind == "array":
        return f"list of {_type_text(_resolve(node.get('items', {}), defs), defs)}"
    if kind == "object" or "properties" in node:
        extra = node.get("additionalProperties")
        if isinstance(extra, dict):
            return f"object: name → {_type_text(_resolve(extra, defs), defs)}"
        return "object"
    text = _TYPES.get(str(kind), str(kind))
    low, high = node.get("minimum", node.get("exclusiveMinimum")), node.get("maximum")
    if low is not None and high is not None:
        text += f" {low}–{high}"
    elif low is not None:
        text += f" ≥ {low}" if "minimum" in node else f" > {low}"
    elif high is not None:
        text += f" ≤ {high}"
    return text


def rows(schema: dict[str, Any]) -> Iterator[Row]:
    """The table rows of a document: nested objects flattened to dotted paths."""
    defs = schema.get("$defs", {})
    yield from _rows(schema, defs, "")


def _rows(node: dict[str, Any], defs: dict[str, Any], prefix: str) -> Iterator[Row]:
    required = set(node.get("required", ()))
    for name, raw in node.get("properties", {}).items():
        prop, nullable = _split_null(_resolve(raw, defs))
        prop = _resolve(prop, defs)
        path = prefix + name
        meaning = str(raw.get("description") or prop.get("description") or "")
        if "properties" in prop and not raw.get("description"):
            meaning = _first_line(prop.get("description"))
        yield Row(path, _type_text(prop, defs), _unit(name), nullable, name in required, meaning)
        if "properties" in prop:
            yield from _rows(prop, defs, path + ".")
        extra = prop.get("additionalProperties")
        if isinstance(extra, dict) and "properties" in _resolve(extra, defs):
            yield from _rows(_resolve(extra, defs), defs, path + ".<name>.")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table(record: Record) -> str:
    """The Markdown block that goes between a record's markers in OPERATIONS.md."""
    schema = json_schema(record)
    where = []
    if record.zenoh is not None:
        part = "" if record.zenoh_part == "payload" else f" ({record.zenoh_part})"
        where.append(f"Zenoh `{record.zenoh.replace('{robot_id}', '<id>')}`{part}")
    where.extend(f"`{route}`" for route in record.http)
    rate = f" Rate: {record.rate}." if record.rate else ""
    head = [
        f"**`{record.name}`** — {_first_line(record.model.__doc__)}",
        "",
        f"{'Sent' if record.sent else 'Accepted'}: {'; '.join(where)}.{rate} "
        f"JSON Schema: `GET /schemas/{record.name}`.",
        "",
    ]
    if record.sent:
        lines = ["| field | type | unit | null | meaning |", "|---|---|---|---|---|"]
        flag = lambda row: "null" if row.nullable else ""  # noqa: E731
    else:
        lines = ["| field | type | unit | required | meaning |", "|---|---|---|---|---|"]
        flag = lambda row: "yes" if row.required else ""  # noqa: E731
    for row in rows(schema):
        cells = (f"`{row.field}`", row.type, row.unit, flag(row), _cell(row.meaning))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(head + lines) + "\n"


_REGION = re.compile(
    r"(<!-- contract:begin (?P<name>\w+) -->\n)(?P<body>.*?)(<!-- contract:end (?P=name) -->)",
    re.DOTALL,
)


def components_table() -> str:
    """The health record's component names (``HEALTH_COMPONENTS``) as a Markdown table."""
    lines = ["| component | what its entry says |", "|---|---|"]
    lines += [f"| `{name}` | {_cell(text)} |" for name, text in HEALTH_COMPONENTS.items()]
    return "\n".join(lines) + "\n"


def render_docs(text: str) -> tuple[str, list[str]]:
    """``text`` with every generated region filled in, and the problems (missing regions)."""
    tables = {r.name: table(r) for r in RECORDS}
    tables["HealthComponents"] = components_table()
    seen: list[str] = []

    def fill(match: re.Match[str]) -> str:
        name = match.group("name")
        seen.append(name)
        body = tables.get(name, match.group("body"))
        return match.group(1) + body + match.group(4)

    out = _REGION.sub(fill, text)
    problems = [f"no <!-- contract:begin {n} --> … end region" for n in tables if n not in seen]
    problems += [f"region {n} names no record of the contract" for n in seen if n not in tables]
    problems += [
        f"region {n} appears {seen.count(n)} times" for n in set(seen) if seen.count(n) > 1
    ]
    return out, problems


# ---------------------------------------------------------------------- check / write
def differences(root: Path = CONTRACT_DIR, docs: Path = DOCS) -> list[str]:
    """What differs between the checked-in contract and the models; empty when in step."""
    problems: list[str] = []
    folder = version_dir(SCHEMA_VERSION, root)
    expected = expected_files()
    present = {p.name for p in folder.glob("*.json")} if folder.is_dir() else set()
    for name, content in expected.items():
        path = folder / name
        if name not in present:
            problems.append(f"{path}: missing")
        elif path.read_text(encoding="utf-8") != content:
            problems.append(f"{path}: differs from the model")
    problems += [
        f"{folder / name}: no such record in the contract" for name in present - set(expected)
    ]
    text = docs.read_text(encoding="utf-8")
    rendered, doc_problems = render_docs(text)
    problems += [f"{docs}: {p}" for p in doc_problems]
    if rendered != text:
        changed = [m.group("name") for m in _REGION.finditer(text) if m.group(0) not in rendered]
        problems.append(f"{docs}: field tables differ from the models ({', '.join(changed)})")
    return problems


def write(root: Path = CONTRACT_DIR, docs: Path = DOCS) -> tuple[list[str], list[str]]:
    """Regenerate the files and the tables: (paths changed, problems left to fix by hand)."""
    changed: list[str] = []
    folder = version_dir(SCHEMA_VERSION, root)
    folder.mkdir(parents=True, exist_ok=True)
    expected = expected_files()
    for name, content in expected.items():
        path = folder / name
        if not path.is_file() or path.read_text(encoding="utf-8") != content:
            path.write_text(content, encoding="utf-8")
            changed.append(str(path))
    for path in folder.glob("*.json"):
        if path.name not in expected:
            path.unlink()
            changed.append(f"{path} (removed)")
    text = docs.read_text(encoding="utf-8")
    rendered, problems = render_docs(text)
    if rendered != text:
        docs.write_text(rendered, encoding="utf-8")
        changed.append(str(docs))
    return changed, [f"{docs}: {p}" for p in problems]
