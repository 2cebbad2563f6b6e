"""The telemetry contract: keys, the wire form of records, and fit with the API's snapshots."""

from __future__ import annotations

import json

import pytest

from alice.control import ComponentHealth, Health, Status
from alice.telemetry.schema import (
    SCHEMA_VERSION,
    HealthRecord,
    RecordKind,
    StateRecord,
    check_schema,
    is_robot_id,
    key_for,
    parse_key,
)


def test_keys_round_trip_and_reject_others() -> None:
    for kind in RecordKind:
        key = key_for("alice2", kind)
        assert key.startswith("alice/alice2/")
        assert parse_key(key) == ("alice2", kind)
    assert key_for("*", RecordKind.ALIVE) == "alice/*/alive"
    for other in ("alice/r1", "alice/r1/state/extra", "bob/r1/state", "alice/r1/status"):
        assert parse_key(other) is None


def test_robot_ids_are_single_key_chunks() -> None:
    assert is_robot_id("alice2") and is_robot_id("line-7.north_2")
    for bad in ("", "a/b", "*", "**", "$x", "a b", "-lead", "x" * 65):
        assert not is_robot_id(bad)


def test_wire_form_spells_schema_and_reads_back() -> None:
    rec = StateRecord(t_s=1.5, controller="sarsa", state=4)
    wire = json.loads(rec.to_json_bytes())
    assert wire["schema"] == SCHEMA_VERSION == 1 and "schema_version" not in wire
    assert StateRecord.model_validate(wire) == rec
    assert wire["timing"] == {
        "cycle_lateness_ms": None,
        "locate_ms": None,
        "decide_ms": None,
        "frame_age_ms": None,
        "frame_to_command_ms": None,
    }


def test_check_schema() -> None:
    assert check_schema({"schema": 1}) == 1
    with pytest.raises(ValueError, match="newer"):
        check_schema({"schema": 2})
    for bad in ({}, {"schema": "1"}, {"schema": True}):
        with pytest.raises(ValueError, match='no integer "schema"'):
            check_schema(bad)


def test_an_api_status_snapshot_is_a_state_record() -> None:
    status = Status(
        controller="rf_q_learning",
        episode=4,
        episode_steps=120,
        steps_total=20120,
        state=2,
        action=5,
        reward=0.81,
        offset_x_px=7.0,
        offset_y_px=-3.0,
        target_lost=False,
        nu_bar=0.04,
        alpha_eff=0.096,
        pan_steps=30,
        tilt_steps=-12,
    )
    rec = StateRecord.model_validate({**status.model_dump(), "t_s": 9.0})
    assert (rec.controller, rec.episode, rec.episode_steps) == ("rf_q_learning", 4, 120)
    assert (rec.state, rec.action, rec.reward) == (2, 5, 0.81)
    assert (rec.offset_x_px, rec.offset_y_px, rec.pan_steps, rec.tilt_steps) == (7, -3, 30, -12)
    assert (rec.nu_bar, rec.alpha_eff) == (0.04, 0.096)


def test_an_api_health_snapshot_is_a_health_record() -> None:
    health = Health(
        ok=False,
        components={
            "camera": ComponentHealth(ok=True, age_s=0.03),
            "link": ComponentHealth(ok=False, detail="no reply for 200 ms"),
        },
    )
    rec = HealthRecord.model_validate({**health.model_dump(), "t_s": 3.0, "uptime_s": 60.0})
    assert not rec.ok and rec.components["camera"].age_s == 0.03
    assert rec.components["link"].detail == "no reply for 200 ms"
