"""The PIC model against the behaviour scenarios of firmware_proto/vectors/pic_scenarios.json
(the same file the C reference's test runs through firmware_proto/c/alice_pic.c): every
byte the PIC sends, step by step, must be the scenario's."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from alice.sim.virtual_pic_model import PicModel

VECTOR_DIR = Path(__file__).resolve().parents[2] / "firmware_proto" / "vectors"
SCENARIOS = VECTOR_DIR / "pic_scenarios.json"


def _scenarios() -> list[Any]:
    doc = json.loads(SCENARIOS.read_text(encoding="utf-8"))
    return [pytest.param(s, id=s["name"]) for s in doc["scenarios"]]


def run_scenario(scenario: dict[str, Any], *, byte_by_byte: bool) -> list[str]:
    """The hex the model sends at each step."""
    model: PicModel | None = None
    sent = []
    for step in scenario["steps"]:
        now_s = step["t_us"] / 1e6
        if "boot_measured_us" in step:
            if model is None:
                model = PicModel(now_s)
                model.servo_positions_us = [float(p) for p in step["boot_measured_us"]]
            out = model.boot(now_s, step["boot_measured_us"])
        else:
            assert model is not None, "a scenario starts with a boot"
            out = model.advance(now_s)
            rx = bytes.fromhex(step["rx"])
            chunks = [rx[i : i + 1] for i in range(len(rx))] if byte_by_byte else [rx]
            for chunk in chunks:
                out += model.receive(chunk, now_s)
        sent.append(b"".join(out).hex())
    return sent


@pytest.mark.parametrize("scenario", _scenarios())
@pytest.mark.parametrize("byte_by_byte", [False, True], ids=["whole", "bytewise"])
def test_model_sends_exactly_the_scenario_bytes(
    scenario: dict[str, Any], byte_by_byte: bool
) -> None:
    sent = run_scenario(scenario, byte_by_byte=byte_by_byte)
    for step, got in zip(scenario["steps"], sent, strict=True):
        assert got == step["tx"], f"at t_us={step['t_us']} ({step['note']})"


def test_every_scenario_starts_with_a_boot_and_says_what_it_shows() -> None:
    scenarios = [p.values[0] for p in _scenarios()]
    assert len(scenarios) >= 8
    for s in scenarios:
        assert "boot_measured_us" in s["steps"][0] and s["description"]
        assert all(step["note"] for step in s["steps"])
