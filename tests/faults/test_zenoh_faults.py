"""Fault row: the Zenoh router or a peer goes away; a subscriber is slow.

Expected: control is unaffected (control steps and servo cycles go on; their pace against a
baseline is measured by ``benchmarks/bench_faults.py``, not asserted on a shared machine)
and telemetry resumes when the router is back; nothing saved is lost.

Real Zenoh on loopback: the router and the slow subscriber are separate processes, killed
with SIGKILL; the daemon is the real ``alice run`` (``tests/faults/conftest.py``).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from alice.service.store import LoadStatus, NpzTableStore
from alice.telemetry.zenoh_config import ZenohMode, ZenohSettings, open_session
from tests.faults.conftest import AliceService, ServiceFactory, free_port, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

ROBOT = "faults"
WINDOW_S = 2.0

ROUTER = textwrap.dedent(
    """
    import sys, time, zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:%s"]' % sys.argv[1])
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg):
        print("ready", flush=True)
        while True:
            time.sleep(1)
    """
)

SLOW_SUBSCRIBER = textwrap.dedent(
    """
    import sys, time, zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%s"]' % sys.argv[1])
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    received = open(sys.argv[3], "a", buffering=1)  # one line per sample it got
    def slow(sample):
        received.write(str(sample.key_expr) + "\\n")
        time.sleep(0.2)  # a subscriber that takes 200 ms per sample (state comes at 50 Hz)
    with zenoh.open(cfg) as s:
        s.declare_subscriber("alice/%s/**" % sys.argv[2], slow)
        print("ready", flush=True)
        while True:
            time.sleep(1)
    """
)


def start_script(tmp_path: Path, name: str, source: str, *args: str) -> subprocess.Popen[str]:
    script = tmp_path / f"{name}.py"
    script.write_text(source, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()  # blocks until the session is open
    assert line.strip() == "ready", f"{name} did not start"
    return proc


def slow_received(path: Path) -> list[str]:
    """The keys of the samples the slow subscriber has taken so far (complete lines)."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    return [line[:-1] for line in text.splitlines(keepends=True) if line.endswith("\n")]


def kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait()


@dataclass
class StateCounter:
    """A plain subscriber's state samples (arrival times)."""

    times: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.times.append(time.monotonic())

    def since(self, t_s: float) -> int:
        with self.lock:
            return sum(1 for t in self.times if t >= t_s)


def subscriber(settings: ZenohSettings, counter: StateCounter) -> Any:
    session = open_session(settings)
    session.declare_subscriber(f"alice/{ROBOT}/state", counter)
    return session


@dataclass(frozen=True)
class Pace:
    """What the control loop did over a window (counters from /metrics)."""

    seconds: float
    steps: float
    cycles: float
    missed_windows: float

    def __str__(self) -> str:
        return (
            f"{self.steps / self.seconds:.1f} steps/s, {self.cycles / self.seconds:.1f} "
            f"cycles/s, {self.missed_windows:.0f} missed windows in {self.seconds:.1f} s"
        )


def pace(service: AliceService, seconds: float) -> Pace:
    before, t0 = service.metrics(), time.monotonic()
    time.sleep(seconds)
    after, t1 = service.metrics(), time.monotonic()

    def delta(name: str) -> float:
        return after[name] - before[name]

    return Pace(
        t1 - t0,
        delta("alice_steps_total"),
        delta("alice_servo_cycles_total"),
        delta("alice_servo_missed_windows_total"),
    )


def assert_unaffected(what: str, baseline: Pace, during: Pace) -> None:
    """Control went on through the fault: steps and servo cycles kept being counted. (How
    fast, against the baseline, is a speed on a shared machine: benchmarks/bench_faults.py
    measures it; the figures are printed here for the log.)"""
    print(f"zenoh {what}: baseline {baseline}; during {during}")
    assert during.steps > 0 and during.cycles > 0, (what, baseline, during)


def telemetry_config(**zenoh_table: Any) -> dict[str, Any]:
    return {
        "telemetry": {
            "enabled": True,
            "robot_id": ROBOT,
            "frame_rate_hz": 10,
            "zenoh": zenoh_table,
        }
    }


def assert_tables_intact(service: AliceService) -> None:
    steps_at_stop = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(service.config["store"]["directory"]).load("rf_q_learning")
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps_at_stop


def test_router_gone_and_back(alice_service: ServiceFactory, tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = start_script(tmp_path, "router", ROUTER, str(port))
    watcher = ZenohSettings(mode=ZenohMode.CLIENT, listen=[], connect=[endpoint])
    sessions: list[Any] = []
    try:
        service = alice_service(
            overrides=telemetry_config(mode="client", listen=[], connect=[endpoint])
        )
        counter = StateCounter()
        sessions.append(subscriber(watcher, counter))
        t0 = time.monotonic()
        wait_until(lambda: counter.since(t0) > 20, 20, "state records through the router")
        baseline = pace(service, WINDOW_S)

        kill(router)
        gone_s = time.monotonic()
        during = pace(service, WINDOW_S)
        assert_unaffected("router gone", baseline, during)

        router = start_script(tmp_path, "router-again", ROUTER, str(port))
        back_s = time.monotonic()
        fresh = StateCounter()
        sessions.append(subscriber(watcher, fresh))
        wait_until(lambda: fresh.since(back_s) > 20, 40, "state records after the router is back")
        resumed_s = time.monotonic() - back_s
        print(f"zenoh router: gone {back_s - gone_s:.1f} s; telemetry back after {resumed_s:.2f} s")
        assert_tables_intact(service)
    finally:
        for session in sessions:
            session.close()
        kill(router)


def test_slow_subscriber_and_peer_gone(alice_service: ServiceFactory, tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    service = alice_service(overrides=telemetry_config(listen=[endpoint]))
    baseline = pace(service, WINDOW_S)
    received = tmp_path / "slow-subscriber-received.txt"
    slow = start_script(
        tmp_path, "slow-subscriber", SLOW_SUBSCRIBER, str(port), ROBOT, str(received)
    )
    try:
        during = pace(service, WINDOW_S)
        assert_unaffected("slow subscriber", baseline, during)
        # the slow subscriber was really there and receiving (at its own pace) meanwhile
        got = wait_until(
            lambda: [k for k in slow_received(received) if k == f"alice/{ROBOT}/state"],
            20,
            "the slow subscriber to receive state records",
        )
        print(f"slow subscriber: {len(got)} state records received")
        kill(slow)  # the peer vanishes without closing its session
        after = pace(service, WINDOW_S)
        assert_unaffected("peer gone", baseline, after)
    finally:
        kill(slow)
    counter = StateCounter()
    session = subscriber(ZenohSettings(listen=[], connect=[endpoint]), counter)
    try:
        t0 = time.monotonic()
        wait_until(lambda: counter.since(t0) > 20, 20, "state records for a new peer")
    finally:
        session.close()
    assert_tables_intact(service)
