"""Persistence of learned tables with real files: round trip, corrupt files, read-only and
full disks, and a process killed in the middle of a save."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

import alice.service.store as store_module
from alice.service.store import (
    LearnedTables,
    LoadStatus,
    NpzTableStore,
    TableSpec,
)

FIXED_NOW = datetime(2026, 12, 14, 6, 30, 0, tzinfo=UTC)
SPECS = {"q": TableSpec((9, 12)), "visits": TableSpec((9,), "int64")}


def fixed_now() -> datetime:
    return FIXED_NOW


def tables(value: float, algorithm: str = "q_learning") -> LearnedTables:
    q = np.full((9, 12), value)
    q[4, 0] = -value  # an asymmetric entry, so a transposed or shuffled load would show
    visits = np.arange(9, dtype=np.int64) * 7
    return LearnedTables(algorithm, {"q": q, "visits": visits}, nu_bar=0.25, episodes=3, steps=15)


def test_round_trip_keeps_every_value(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path)
    saved = tables(0.5)
    result = store.save(saved)
    assert result.ok and result.path == tmp_path / "q_learning.npz"
    assert result.size_bytes == result.path.stat().st_size
    loaded = store.load("q_learning", SPECS)
    assert loaded.status is LoadStatus.LOADED and loaded.tables is not None
    assert loaded.tables.nu_bar == 0.25
    assert (loaded.tables.episodes, loaded.tables.steps) == (3, 15)
    np.testing.assert_array_equal(loaded.tables.tables["q"], saved.tables["q"])
    np.testing.assert_array_equal(loaded.tables.tables["visits"], np.arange(9) * 7)
    assert loaded.tables.tables["visits"].dtype == np.int64
    assert not list(tmp_path.glob(".*.tmp"))  # no temporaries left behind


def test_file_is_readable_without_pickle_and_self_describing(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path, now_utc=fixed_now)
    store.save(tables(1.0))
    # Read it independently of the store: plain numpy, pickle disabled.
    with np.load(tmp_path / "q_learning.npz", allow_pickle=False) as npz:
        meta = json.loads(str(npz["meta"][()]))
        assert npz["q"].shape == (9, 12)
    assert meta["schema_version"] == 1
    assert meta["algorithm"] == "q_learning"
    assert meta["saved_utc"] == "2026-12-14T06:30:00+00:00"
    assert meta["tables"] == {
        "q": {"shape": [9, 12], "dtype": "float64"},
        "visits": {"shape": [9], "dtype": "int64"},
    }


def test_saving_again_replaces_the_file(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path)
    store.save(tables(1.0))
    store.save(tables(2.0))
    loaded = store.load("q_learning", SPECS)
    assert loaded.tables is not None and loaded.tables.tables["q"][0, 0] == 2.0


def test_missing_file_means_start_fresh(tmp_path: Path) -> None:
    result = NpzTableStore(tmp_path / "not-yet").load("sarsa")
    assert result.status is LoadStatus.MISSING and result.tables is None


def _write_bad(path: Path, kind: str) -> None:
    good = NpzTableStore(path.parent)
    if kind == "garbage":
        path.write_bytes(b"\x00\xffnot a zip at all" * 10)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        good.save(tables(1.0))
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "bitflip":
        good.save(tables(1.0))
        data = bytearray(path.read_bytes())
        data[200] ^= 0xFF  # inside the first member's data: the zip CRC must catch it
        path.write_bytes(bytes(data))
    elif kind == "pickle":
        np.savez(path, meta=np.array("{}"), q=np.array([{"a": 1}], dtype=object))
    elif kind == "nan":
        q = np.zeros((9, 12))
        q[2, 3] = np.nan
        meta = {"schema_version": 1, "algorithm": "q_learning", "nu_bar": 0.0, "episodes": 0}
        meta |= {"steps": 0, "tables": {"q": {}, "visits": {}}}
        np.savez(path, meta=np.array(json.dumps(meta)), q=q, visits=np.zeros(9, np.int64))
    elif kind == "wrong_algorithm":
        good.save(tables(1.0, algorithm="sarsa"))
        (path.parent / "sarsa.npz").rename(path)
    elif kind == "empty_member":
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("meta.npy", b"")
    elif kind == "wrong_schema":
        good.save(tables(1.0))
        with np.load(path, allow_pickle=False) as npz:
            members = {name: npz[name] for name in npz.files}
        meta = json.loads(str(members["meta"][()])) | {"schema_version": 2}
        members["meta"] = np.array(json.dumps(meta))
        np.savez(path, **members)
    else:
        raise AssertionError(kind)


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        ("garbage", "not a readable table archive"),
        ("empty", "not a readable table archive"),
        ("truncated", "not a readable table archive"),
        ("bitflip", "not a readable table archive"),
        ("pickle", "not a readable table archive"),
        ("nan", "NaN or infinite"),
        ("wrong_algorithm", "holds algorithm 'sarsa'"),
        ("empty_member", "'meta' entry is not a text scalar"),
        ("wrong_schema", "schema version 2, expected 1"),
    ],
)
def test_invalid_file_is_moved_aside_and_reported(tmp_path: Path, kind: str, reason: str) -> None:
    path = tmp_path / "q_learning.npz"
    _write_bad(path, kind)
    bad_bytes = path.read_bytes()
    store = NpzTableStore(tmp_path, now_utc=fixed_now)
    result = store.load("q_learning", SPECS)
    assert result.status is LoadStatus.REJECTED, result.reason
    assert reason in result.reason and str(path) in result.reason
    assert result.moved_to == tmp_path / "q_learning.npz.corrupt-20261214T063000Z"
    assert result.moved_to.read_bytes() == bad_bytes  # kept byte for byte for a post-mortem
    assert not path.exists()
    # The next save writes a fresh file and leaves the moved-aside one alone.
    assert store.save(tables(3.0)).ok
    assert result.moved_to.read_bytes() == bad_bytes


def test_shape_from_another_configuration_is_rejected(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path)
    store.save(tables(1.0))
    result = store.load("q_learning", {"q": TableSpec((9, 11)), "visits": TableSpec((9,), "int64")})
    assert result.status is LoadStatus.REJECTED
    assert "table 'q' is float64[9, 12], expected float64[9, 11]" in result.reason


def test_second_corrupt_file_at_the_same_second_gets_its_own_name(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path, now_utc=fixed_now)
    for _ in range(2):
        (tmp_path / "sarsa.npz").write_bytes(b"junk")
        assert store.load("sarsa").status is LoadStatus.REJECTED
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["sarsa.npz.corrupt-20261214T063000Z", "sarsa.npz.corrupt-20261214T063000Z-2"]


def test_tables_that_could_not_be_loaded_again_are_not_written(tmp_path: Path) -> None:
    store = NpzTableStore(tmp_path)
    assert store.save(tables(1.0)).ok
    before = (tmp_path / "q_learning.npz").read_bytes()
    diverged = LearnedTables("q_learning", {"q": np.array([1.0, np.inf])})
    result = store.save(diverged)
    assert not result.ok and "NaN or infinite" in result.error and "kept" in result.error
    out_of_range = store.save(LearnedTables("q_learning", {"q": np.zeros(2)}, nu_bar=1.5))
    assert not out_of_range.ok and "nu_bar" in out_of_range.error
    text = store.save(LearnedTables("q_learning", {"q": np.array(["a"])}))
    assert not text.ok and "non-numeric" in text.error
    assert (tmp_path / "q_learning.npz").read_bytes() == before
    with pytest.raises(ValueError, match="name must match"):
        store.save(LearnedTables("../etc", {"q": np.zeros(2)}))
    with pytest.raises(ValueError, match="name must match"):
        store.save(LearnedTables("sarsa", {"Q table": np.zeros(2)}))


# --- failures of the disk, in child processes so limits and privileges stay contained -------

CHILD_PRELUDE = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from alice.service.store import LearnedTables, NpzTableStore
    store = NpzTableStore(sys.argv[1])
    """
)


def run_child(code: str, directory: Path, drop_root: bool = False) -> dict[str, object]:
    """Run ``code`` (which prints one JSON line) in a fresh interpreter."""
    argv = [sys.executable, "-c", CHILD_PRELUDE + textwrap.dedent(code), str(directory)]
    if drop_root and os.geteuid() == 0:
        # root ignores directory permissions; without these capabilities it does not.
        setpriv = shutil.which("setpriv")
        assert setpriv, "running as root needs util-linux setpriv to drop CAP_DAC_OVERRIDE"
        argv = [setpriv, "--bounding-set=-dac_override,-dac_read_search,-fowner", *argv]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


@pytest.fixture
def readonly_dir() -> Iterator[Path]:
    # Not under tmp_path: a de-privileged child must be able to reach it.
    base = Path(tempfile.mkdtemp(prefix="alice-store-ro-"))
    base.chmod(0o755)
    state = base / "state"
    state.mkdir()
    yield state
    state.chmod(0o755)
    shutil.rmtree(base)


def test_read_only_directory_save_fails_and_old_file_stays(readonly_dir: Path) -> None:
    NpzTableStore(readonly_dir).save(tables(1.0))
    before = (readonly_dir / "q_learning.npz").read_bytes()
    readonly_dir.chmod(0o555)
    out = run_child(
        """
        loaded = store.load("q_learning")
        result = store.save(LearnedTables("q_learning", {"q": np.ones((9, 12)) * 9.0}))
        print(json.dumps({"load": loaded.status.name, "ok": result.ok, "error": result.error}))
        """,
        readonly_dir,
        drop_root=True,
    )
    assert out["load"] == "LOADED" and out["ok"] is False
    assert "Permission denied" in str(out["error"]) and "unchanged" in str(out["error"])
    assert (readonly_dir / "q_learning.npz").read_bytes() == before


def test_corrupt_file_that_cannot_be_moved_aside_blocks_saves(readonly_dir: Path) -> None:
    (readonly_dir / "sarsa.npz").write_bytes(b"junk")
    readonly_dir.chmod(0o555)
    out = run_child(
        """
        loaded = store.load("sarsa")
        result = store.save(LearnedTables("sarsa", {"q": np.zeros(3)}))
        print(json.dumps({"load": loaded.status.name, "reason": loaded.reason,
                          "ok": result.ok, "error": result.error}))
        """,
        readonly_dir,
        drop_root=True,
    )
    assert out["load"] == "UNREADABLE" and "cannot be moved aside" in str(out["reason"])
    assert out["ok"] is False and "refusing to overwrite" in str(out["error"])
    assert (readonly_dir / "sarsa.npz").read_bytes() == b"junk"


def test_full_disk_save_fails_and_old_file_stays(tmp_path: Path) -> None:
    NpzTableStore(tmp_path).save(tables(1.0))
    before = (tmp_path / "q_learning.npz").read_bytes()
    # RLIMIT_FSIZE makes every write past 4 KiB fail (EFBIG), standing in for ENOSPC.
    out = run_child(
        """
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        result = store.save(LearnedTables("q_learning", {"q": np.ones((200, 200))}))
        print(json.dumps({"ok": result.ok, "error": result.error}))
        """,
        tmp_path,
    )
    assert out["ok"] is False and "unchanged" in str(out["error"])
    assert (tmp_path / "q_learning.npz").read_bytes() == before
    assert not list(tmp_path.glob(".*.tmp"))  # the partial temporary was removed


def test_kill_between_write_and_rename_keeps_the_old_file(tmp_path: Path) -> None:
    NpzTableStore(tmp_path).save(tables(1.0))
    code = """
        import os, signal
        def die(*args):
            os.kill(os.getpid(), signal.SIGKILL)
        os.replace = die  # the temporary is written and fsynced; die before the rename
        store.save(LearnedTables("q_learning", {"q": np.full((9, 12), 7.0),
                                                "visits": np.zeros(9, np.int64)}))
        print("{}")
    """
    argv = [sys.executable, "-c", CHILD_PRELUDE + textwrap.dedent(code), str(tmp_path)]
    done = subprocess.run(argv, capture_output=True, timeout=60, check=False)
    assert done.returncode == -signal.SIGKILL
    stale = list(tmp_path.glob(".q_learning.npz.*.tmp"))
    assert len(stale) == 1 and stale[0].stat().st_size > 0
    loaded = NpzTableStore(tmp_path).load("q_learning", SPECS)
    assert loaded.status is LoadStatus.LOADED and loaded.tables is not None
    assert loaded.tables.tables["q"][0, 0] == 1.0  # the old content, not the killed save's
    assert not list(tmp_path.glob(".*.tmp"))  # the interrupted save's leftover is cleaned


def test_kill_at_a_random_moment_of_repeated_saves_leaves_a_whole_file(tmp_path: Path) -> None:
    code = """
        import itertools, sys
        for i in itertools.count(1):
            q = np.full((30, 30), float(i))
            store.save(LearnedTables("sarsa", {"q": q}, episodes=i))
            if i == 3:
                print("{}", flush=True)
    """
    argv = [sys.executable, "-c", CHILD_PRELUDE + textwrap.dedent(code), str(tmp_path)]
    child = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    child.stdout.readline()  # at least three saves are done; it keeps saving
    child.kill()
    child.wait(timeout=30)
    loaded = NpzTableStore(tmp_path).load("sarsa", {"q": TableSpec((30, 30))})
    assert loaded.status is LoadStatus.LOADED and loaded.tables is not None
    q = loaded.tables.tables["q"]
    # Whichever save won, the file is one complete save: every entry equals its episode.
    assert loaded.tables.episodes >= 3
    assert np.all(q == float(loaded.tables.episodes))


def test_a_failed_directory_fsync_says_the_file_was_replaced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The rename already happened when the directory fsync fails: the message must not claim
    the previous file is unchanged (it is not), and the new tables are what a load finds."""
    store = NpzTableStore(tmp_path)
    assert store.save(tables(1.0)).ok

    def eio(directory: Path) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(directory))

    monkeypatch.setattr(store_module, "_fsync_dir", eio)
    result = store.save(tables(2.0))
    assert not result.ok
    assert "unchanged" not in result.error
    assert "replacing the previous file" in result.error
    assert os.strerror(errno.EIO) in result.error and "power cut" in result.error
    loaded = NpzTableStore(tmp_path).load("q_learning", SPECS)
    assert loaded.tables is not None and loaded.tables.tables["q"][0, 0] == 2.0
