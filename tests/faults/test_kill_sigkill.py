"""Fault row: the process is killed with SIGKILL at random moments (≥ 50 times).

Expected: the saved tables always load; at most the running episode is lost. Episodes are
short (T_min 3, T_max 8 steps: one ends every 0.1–0.3 s), so the daemon saves every
fraction of a second and the kills land before, between and during saves. The same
virtual PIC process serves every run. After each kill:

- every ``.npz`` in the store loads with ``LoadStatus.LOADED`` (none is ever rejected or
  moved aside), and the steps and episodes it records never go backwards;
- what is lost is at most one episode: the steps the service had taken (read from the API
  just before the kill, on top of what was saved when the run started) exceed the saved
  steps by no more than T_max plus a slack for the coverage update and the fsync;
- the next run loads the file (its log says so) and goes on from it;
- at least one of the mid-save kills really interrupted a save (its temporary file is left
  behind: it landed between mkstemp and rename), so the claim above covers that moment too.

Of every five kills two land at a random moment of the run, two the instant a save's
temporary file appears (in the middle of the save: the test polls for it without sleeping,
and a save's write and two fsyncs take milliseconds), one during the start-up (while the
tables load). Not every mid-save kill lands in time; twenty attempts make at least one
certain in practice, and the test fails if none did.

``ALICE_FAULT_KILLS`` sets the number of kills (default 50).
"""

from __future__ import annotations

import os
import random
import time
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from alice.service.store import LearnedTables, LoadStatus, NpzTableStore
from tests.faults.conftest import AliceService, PicProcess, ServiceFactory, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

KILLS = int(os.environ.get("ALICE_FAULT_KILLS", "50"))
CONTROLLER = "rf_q_learning"
T_MIN_STEPS, T_MAX_STEPS = 3, 8
SLACK_STEPS = 20  # 0.4–0.8 s of steps: coverage round trip + save thread + fsync
RUN_STEPS = T_MAX_STEPS + SLACK_STEPS + 4  # a run takes more: losing it all would show
# when each kill lands: a random moment of the run, the instant a save's temporary file
# appears (between mkstemp and rename), or a random moment of the start-up
MOMENTS = (
    "random",
    "mid-save",
    "random",
    "mid-save",
    "start-up",
)
# a save follows every episode end (every 0.1-0.3 s); a loaded machine may hold one back
SAVE_TIMEOUT_S = 15.0


def took_steps(service: AliceService, steps: int) -> bool:
    return bool(service.status()["steps_total"] >= steps)


def wait_for_a_save(directory: Path, timeout_s: float) -> None:
    """Return the instant a save's temporary file exists; AssertionError after ``timeout_s``.

    Polls without sleeping: a save (write, fsync, rename, directory fsync) lasts a few ms on
    this disk, and the kill that follows must land inside it."""
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        if any(name.endswith(".tmp") for name in os.listdir(directory)):
            return
    raise AssertionError(f"no save started within {timeout_s:g} s (no temporary file appeared)")


def interrupted(directory: Path) -> bool:
    """Whether the kill left a save's temporary file behind (it landed mid-save)."""
    return any(p.name.startswith(f".{CONTROLLER}") for p in directory.iterdir())


def saved(store: NpzTableStore) -> LearnedTables | None:
    """The saved tables of CONTROLLER (None before the first save); any rejection fails."""
    result = store.load(CONTROLLER)
    if result.status is LoadStatus.MISSING:
        return None
    assert result.status is LoadStatus.LOADED, f"{result.status.name}: {result.reason}"
    assert result.tables is not None
    return result.tables


def test_sigkill_at_random_moments_never_loses_saved_tables(
    alice_service: ServiceFactory, pic: PicProcess, tmp_path: Path
) -> None:
    rng = random.Random(20081)
    overrides = {
        "learning": {"t_min": T_MIN_STEPS, "t_max": T_MAX_STEPS},
        "loop": {"controller": CONTROLLER},
        # fork, not the default plain worker process: one interpreter start less per run
        # (the coverage worker has nothing to do with saving; the other rows use the default)
        "coverage": {"start_method": "fork"},
    }
    store_dir = tmp_path / "state"
    store_dir.mkdir()
    store = NpzTableStore(store_dir)
    before = saved(store)
    interrupted_saves = mid_save_kills = 0
    worst_lost_steps = 0
    for kill in range(KILLS):
        moment = MOMENTS[kill % len(MOMENTS)]
        service = alice_service(overrides, wait_ready=moment != "start-up")
        status: dict[str, Any] | None = None
        if moment == "start-up":
            time.sleep(rng.uniform(0.3, 2.5))
        else:
            logs = service.logs(10**9)
            if before is not None:
                assert "loaded rf_q_learning tables" in logs, "the saved tables were not loaded"
            assert "tables not loaded" not in logs, logs
            wait_until(partial(took_steps, service, RUN_STEPS), 30, "control steps")
            time.sleep(rng.uniform(0.0, 0.4))
            status = service.status()
            if moment == "mid-save":
                mid_save_kills += 1
                wait_for_a_save(store_dir, SAVE_TIMEOUT_S)
        service.kill()

        interrupted_saves += interrupted(store_dir)
        after = saved(store)
        assert not list(store_dir.glob("*.corrupt-*")), f"kill {kill}: a file was moved aside"
        base_steps = 0 if before is None else before.steps
        base_episodes = 0 if before is None else before.episodes
        if after is None:
            assert before is None, f"kill {kill}: the saved file disappeared"
            lost_steps = 0 if status is None else status["steps_total"]
            assert lost_steps <= T_MAX_STEPS + SLACK_STEPS, f"kill {kill}: nothing saved"
            continue
        assert after.steps >= base_steps and after.episodes >= base_episodes, f"kill {kill}"
        if status is not None:
            taken_steps = base_steps + status["steps_total"]
            lost_steps = taken_steps - after.steps
            worst_lost_steps = max(worst_lost_steps, lost_steps)
            assert lost_steps <= T_MAX_STEPS + SLACK_STEPS, (
                f"kill {kill}: {lost_steps} steps lost (saved {after.steps}, taken {taken_steps})"
            )
            assert after.episodes >= base_episodes + status["episode"] - 1, f"kill {kill}"
        before = after
    summary = (
        f"{KILLS} kills: {before.episodes if before else 0} episodes and "
        f"{before.steps if before else 0} steps saved in the end, {interrupted_saves} of "
        f"{mid_save_kills} mid-save kills interrupted a save, at most {worst_lost_steps} steps "
        f"lost (bound {T_MAX_STEPS + SLACK_STEPS})"
    )
    print(summary)
    assert before is not None and before.episodes >= KILLS // 2, "too few episodes to mean much"
    # what this test promises: kills really landed between mkstemp and rename, and the store
    # loaded after every one of them (checked above, kill by kill)
    assert interrupted_saves >= 1, f"no kill landed during a save: {summary}"
