"""The published contract: checked-in JSON Schemas and doc tables in step with the models."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from pydantic import create_model

from alice.contract import CONTRACT_DIR, build, current_version, document, documents, index
from alice.contract.build import RECORDS, Record, differences, json_schema, write
from alice.control import Status
from alice.telemetry.schema import (
    SCHEMA_VERSION,
    ComponentStatus,
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    StateRecord,
    TargetBox,
)


@pytest.fixture
def copy(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the contract directory and of OPERATIONS.md to break."""
    root = tmp_path / "contract"
    shutil.copytree(CONTRACT_DIR, root, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    docs = tmp_path / "OPERATIONS.md"
    shutil.copy(build.DOCS, docs)
    return root, docs


def run_check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "alice.contract", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_the_repository_is_in_step_with_the_models() -> None:
    done = run_check("--check")
    assert done.returncode == 0, done.stdout + done.stderr
    assert current_version() == SCHEMA_VERSION


def test_a_stale_schema_file_fails_the_check_and_write_repairs_it(copy: tuple[Path, Path]) -> None:
    root, docs = copy
    path = root / f"v{SCHEMA_VERSION}" / "StateRecord.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    data["properties"]["t_s"]["type"] = "string"
    path.write_text(json.dumps(data), encoding="utf-8")
    (root / f"v{SCHEMA_VERSION}" / "Gone.json").write_text("{}", encoding="utf-8")
    done = run_check("--check", "--root", str(root), "--docs", str(docs))
    assert done.returncode == 1
    assert "StateRecord.json: differs from the model" in done.stderr
    assert "Gone.json: no such record" in done.stderr
    assert run_check("--write", "--root", str(root), "--docs", str(docs)).returncode == 0
    assert differences(root, docs) == []
    assert not (root / f"v{SCHEMA_VERSION}" / "Gone.json").exists()


def test_an_edited_or_missing_doc_table_fails_the_check(copy: tuple[Path, Path]) -> None:
    root, docs = copy
    text = docs.read_text(encoding="utf-8")
    row = "| `t_s` | float | s |  | robot monotonic time of the step |"
    assert row in text
    docs.write_text(text.replace(row, "| `t_s` | int | s |  | time |", 1), encoding="utf-8")
    assert any("field tables differ" in p and "StateRecord" in p for p in differences(root, docs))
    assert write(root, docs) == ([str(docs)], [])
    assert differences(root, docs) == []
    start, end = "<!-- contract:begin Ack -->", "<!-- contract:end Ack -->"
    text = docs.read_text(encoding="utf-8")
    cut = text[: text.index(start)] + text[text.index(end) + len(end) :]
    docs.write_text(cut, encoding="utf-8")
    assert any("no <!-- contract:begin Ack -->" in p for p in differences(root, docs))


def test_a_changed_model_fails_the_check(
    copy: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A field added to a model is a difference in its schema file and in its doc table."""
    root, docs = copy
    grown = create_model("StateRecord", __base__=StateRecord, servo_temp_c=(float | None, None))
    records = tuple(
        Record(grown, r.sent, r.rate, r.zenoh) if r.name == "StateRecord" else r for r in RECORDS
    )
    monkeypatch.setattr(build, "RECORDS", records)
    problems = differences(root, docs)
    assert any("StateRecord.json: differs" in p for p in problems)
    assert any("field tables differ" in p and "StateRecord" in p for p in problems)
    changed, left = write(root, docs)
    assert (
        str(docs) in changed and left == [] and "servo_temp_c" in docs.read_text(encoding="utf-8")
    )
    assert differences(root, docs) == []


def validator(name: str) -> jsonschema.Draft202012Validator:
    schema = json.loads(document(name) or b"null")
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def wire(record: Any) -> Any:
    return json.loads(record.to_json_bytes())


def test_records_as_sent_fit_their_schemas_and_wrong_ones_do_not() -> None:
    state = wire(StateRecord(t_s=1.0, controller="sarsa"))
    validator("StateRecord").validate(state)  # nulls where the table says null
    for broken in (
        {**state, "t_s": None},
        {**state, "state": 9},
        {k: v for k, v in state.items() if k != "reward"},  # every field is always sent
        {**state, "timing": {**state["timing"], "locate_ms": "1"}},
    ):
        assert not validator("StateRecord").is_valid(broken), broken
    frame = FrameInfo(
        seq=3, t_s=1.0, width_px=640, height_px=480, jpeg_quality=80, encode_ms=2.0
    ).model_copy(update={"target": TargetBox(x_px=1, y_px=2, width_px=3, height_px=4)})
    validator("FrameInfo").validate(wire(frame))
    episode = EpisodeRecord(
        t_s=2.0,
        controller="sarsa",
        episode=0,
        length_steps=80,
        mean_reward=0.5,
        nu_bar=0.01,
        alpha_eff=0.1,
    )
    validator("EpisodeRecord").validate(wire(episode))
    camera = ComponentStatus(ok=True, counters={"frames": 30, "fps": 29.5})
    health = wire(HealthRecord(t_s=3.0, ok=True, components={"camera": camera}))
    assert health["components"]["camera"]["counters"] == {"frames": 30, "fps": 29.5}
    assert isinstance(health["components"]["camera"]["counters"]["frames"], int)
    validator("HealthRecord").validate(health)
    health["components"]["camera"]["counters"]["frames"] = "30"
    assert not validator("HealthRecord").is_valid(health)


def test_http_bodies_fit_and_request_bodies_keep_their_optional_fields() -> None:
    status = Status(controller="sarsa", episode=0, episode_steps=0, steps_total=0)
    validator("Status").validate(json.loads(status.model_dump_json()))
    assert not validator("Status").is_valid({**status.model_dump(), "controller": "pid"})
    validator("ParamsPatch").validate({"alpha": 0.2})  # a patch may name any subset
    assert not validator("ControllerChoice").is_valid({})
    validator("ControllerChoice").validate({"name": "rf_sarsa"})


def test_the_loader_lists_what_the_index_lists() -> None:
    names = set(index()["records"])
    assert names == {r.name for r in RECORDS}
    assert set(documents()) == names | {"index"}
    assert index()["schema"] == SCHEMA_VERSION
    for name in ("../index", "index.json", "", "State Record"):
        assert document(name) is None
    for record in RECORDS:
        doc = json_schema(record)
        assert doc["x-alice"]["schema"] == SCHEMA_VERSION
        assert doc["$id"].endswith(f":{SCHEMA_VERSION}:{record.name}")
