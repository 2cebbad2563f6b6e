"""The C reference implementation (firmware_proto/c) must pass every golden vector and every
PIC behaviour scenario: this runs its ``make test`` (built with ``cc``) so the C test is part
of ``make test`` and CI."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

C_DIR = Path(__file__).resolve().parents[2] / "firmware_proto" / "c"
VECTOR_DIR = C_DIR.parent / "vectors"


def test_c_reference_passes_every_golden_vector(tmp_path: Path) -> None:
    assert shutil.which("cc"), "a C compiler (cc) is required to test firmware_proto/c"
    result = subprocess.run(
        ["make", "-C", str(C_DIR), "test", f"BUILD={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    expected = sum(p.read_text(encoding="utf-8").count('"hex"') for p in VECTOR_DIR.glob("*.json"))
    doc = json.loads((VECTOR_DIR / "pic_scenarios.json").read_text(encoding="utf-8"))
    scenarios = len(doc["scenarios"])
    assert scenarios > 0
    assert f"{expected} vectors, {scenarios} scenarios, 0 failures" in output, output
