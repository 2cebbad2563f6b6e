"""Run every coverage-guided fuzzer for a bounded number of inputs: ``make fuzz``.

Python harnesses (atheris): the wire decoder alone, the decoder with both receivers, the
config loader, the saved-table loader, the telemetry decoders and the template check. C harness
(libFuzzer, ``clang -fsanitize=fuzzer,address,undefined``): the reference decoder in
``firmware_proto/c``, when clang is installed (``apt-get install -y clang``).

Each harness starts from a seed corpus written here (real saved files, the shipped example
config, real records and images) and keeps its corpus under ``--out``, so a later run goes
on from where this one stopped. Crashes land in ``--out/crashes``. Prints one line per
harness (inputs run, seconds, crashes) and writes ``--out/summary.md``; exits 1 on a crash.
"""

from __future__ import annotations

import argparse
import binascii
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DONE = re.compile(r"Done (\d+) runs in (\d+) second")


@dataclass(frozen=True)
class Harness:
    name: str
    command: list[str]
    kind: str  # "decoder" or "loader": which run budget applies


@dataclass(frozen=True)
class Outcome:
    name: str
    runs: int
    seconds: float
    crashed: bool
    note: str


def write_seeds(corpus: Path) -> None:
    """Seed inputs that already reach deep: valid files of each format."""
    import cv2
    import numpy as np

    from alice.service.store import LearnedTables, NpzTableStore
    from alice.telemetry.schema import StateRecord

    for name in ("decoder", "wire", "c_decoder", "config", "store", "telemetry", "template"):
        (corpus / name).mkdir(parents=True, exist_ok=True)
    (corpus / "config" / "alice.toml").write_bytes((ROOT / "deploy" / "alice.toml").read_bytes())
    with tempfile.TemporaryDirectory() as tmp:
        tables = {"q": np.linspace(0, 1, 108).reshape(9, 12), "visits": np.arange(9)}
        saved = NpzTableStore(tmp).save(LearnedTables("q_learning", tables, 0.25, 3, 15))
        (corpus / "store" / "valid.npz").write_bytes(saved.path.read_bytes())
    record = StateRecord(t_s=1.0, controller="sarsa", state=4, reward=0.9).to_json_bytes()
    (corpus / "telemetry" / "state").write_bytes(b"\x00\x01\x00" + record)
    image = np.random.default_rng(1).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    for ext in (".png", ".jpg"):
        (corpus / "template" / f"t{ext}").write_bytes(cv2.imencode(ext, image)[1].tobytes())
    body = bytes((1, 7, 1, 1))  # HELLO, seq 7, version 1: a valid frame in line noise
    hello = b"\xa5" + body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")
    (corpus / "wire" / "hello").write_bytes(b"\x00" + hello)
    (corpus / "decoder" / "hello").write_bytes(b"\x01" + hello)
    (corpus / "c_decoder" / "hello").write_bytes(b"\x01" + hello)


def build_c_harness(out: Path) -> Path | str:
    """The libFuzzer binary, or why it could not be built."""
    clang = shutil.which("clang")
    if clang is None:
        return "clang not found (apt-get install -y clang): C decoder not fuzzed"
    exe = out / "decoder_fuzz"
    c_dir = ROOT / "firmware_proto" / "c"
    command = [clang, "-std=c99", "-g", "-O1", "-Wall", "-Wextra", "-Werror"]
    command += ["-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=undefined"]
    command += ["-I", str(c_dir), "-o", str(exe)]
    command += [str(ROOT / "fuzz" / "c" / "decoder_fuzz.c"), str(c_dir / "alice_proto.c")]
    built = subprocess.run(command, capture_output=True, text=True, check=False)
    if built.returncode != 0:
        return f"clang could not build the C harness: {built.stderr.strip()[:300]}"
    return exe


def harnesses(out: Path, only: list[str] | None) -> tuple[list[Harness], list[str]]:
    python = [sys.executable]
    found = [
        Harness("decoder", [*python, str(ROOT / "fuzz" / "fuzz_decoder.py")], "decoder"),
        Harness("wire", [*python, str(ROOT / "fuzz" / "fuzz_wire.py")], "decoder"),
        Harness("config", [*python, str(ROOT / "fuzz" / "fuzz_config.py")], "loader"),
        Harness("store", [*python, str(ROOT / "fuzz" / "fuzz_store.py")], "loader"),
        Harness("telemetry", [*python, str(ROOT / "fuzz" / "fuzz_telemetry.py")], "loader"),
        Harness("template", [*python, str(ROOT / "fuzz" / "fuzz_template.py")], "loader"),
    ]
    if only is not None and "c_decoder" not in only:
        return found, []
    c_harness = build_c_harness(out)
    if isinstance(c_harness, str):
        return found, [c_harness]
    return [Harness("c_decoder", [str(c_harness)], "decoder"), *found], []


def run_one(harness: Harness, runs: int, seconds: int, out: Path) -> Outcome:
    corpus, crashes = out / "corpus" / harness.name, out / "crashes"
    crashes.mkdir(parents=True, exist_ok=True)
    args = [f"-runs={runs}", f"-artifact_prefix={crashes}/{harness.name}-", "-timeout=20"]
    args += ["-rss_limit_mb=3072", "-print_final_stats=1", "-max_len=8192"]
    if seconds > 0:
        args.append(f"-max_total_time={seconds}")
    log_path = out / f"{harness.name}.log"
    start_s = time.monotonic()
    with log_path.open("w") as log:
        result = subprocess.run(
            [*harness.command, *args, str(corpus)],
            stdout=log,
            stderr=subprocess.STDOUT,
            check=False,
        )
    elapsed_s = time.monotonic() - start_s
    text = log_path.read_text(errors="replace")
    done = DONE.search(text)
    executed = re.findall(r"stat::number_of_executed_units:\s*(\d+)", text)
    runs_done = int(done.group(1)) if done else int(executed[-1]) if executed else 0
    crashed = result.returncode != 0 or "Test unit written to" in text
    note = f"see {log_path}" if crashed else ""
    return Outcome(harness.name, runs_done, elapsed_s, crashed, note)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fuzz/run.py", description=__doc__.split("\n")[0])
    parser.add_argument("--decoder-runs", type=int, default=1_000_000, metavar="N")
    parser.add_argument("--loader-runs", type=int, default=100_000, metavar="N")
    parser.add_argument("--seconds", type=int, default=0, help="cap per harness (0 = none)")
    parser.add_argument("--only", nargs="*", default=None, metavar="NAME")
    parser.add_argument("--out", type=Path, default=ROOT / "build" / "fuzz")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    write_seeds(args.out / "corpus")
    found, notes = harnesses(args.out, args.only)
    outcomes = []
    for harness in found:
        if args.only and harness.name not in args.only:
            continue
        runs = args.decoder_runs if harness.kind == "decoder" else args.loader_runs
        outcome = run_one(harness, runs, args.seconds, args.out)
        outcomes.append(outcome)
        state = "CRASH" if outcome.crashed else "ok"
        print(f"{outcome.name:10} {outcome.runs:>10} inputs {outcome.seconds:7.0f} s  {state}")
    lines = ["| harness | inputs | seconds | result |", "|---|---|---|---|"]
    lines += [
        f"| {o.name} | {o.runs} | {o.seconds:.0f} | {'crash: ' + o.note if o.crashed else 'ok'} |"
        for o in outcomes
    ]
    (args.out / "summary.md").write_text("\n".join([*lines, *notes]) + "\n")
    for note in notes:
        print(note)
    return 1 if any(o.crashed for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
