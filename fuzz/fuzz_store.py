"""Coverage-guided fuzzing of the saved-table loader (atheris, zipfile and numpy's reader
instrumented too). For any file, ``NpzTableStore.load`` must not raise; LOADED only with
tables of exactly the expected shapes and dtypes, finite; otherwise REJECTED with a reason
and the file moved aside byte for byte, never overwritten.

Run by ``make fuzz`` (``fuzz/run.py``, which seeds the corpus with real saved files).
"""

from __future__ import annotations

import logging
import shutil
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    import zipfile  # noqa: F401  (instrumented: the archive reader is part of the loader)

    from alice.service.store import LoadStatus, NpzTableStore, TableSpec

import numpy as np

SPECS = {"q": TableSpec((9, 12)), "visits": TableSpec((9,), "int64")}
WORK = Path(tempfile.mkdtemp(prefix="alice-fuzz-store-", dir="/dev/shm"))
PATH = WORK / "q_learning.npz"


def test_one_input(data: bytes) -> None:
    PATH.write_bytes(data)
    result = NpzTableStore(WORK).load("q_learning", SPECS)
    if result.status is LoadStatus.LOADED:
        assert result.tables is not None and PATH.read_bytes() == data
        for name, spec in SPECS.items():
            table = result.tables.tables[name]
            assert table.shape == spec.shape and str(table.dtype) == spec.dtype
            assert np.isfinite(table).all()
        assert 0.0 <= result.tables.nu_bar <= 1.0
    else:
        assert result.status is LoadStatus.REJECTED, result
        assert result.reason and result.moved_to is not None and not PATH.exists()
        assert result.moved_to.read_bytes() == data
        result.moved_to.unlink()


if __name__ == "__main__":
    logging.disable(logging.CRITICAL)  # every rejection logs an error: keep the output short
    try:
        atheris.Setup(sys.argv, test_one_input)
        atheris.Fuzz()
    finally:
        shutil.rmtree(WORK, ignore_errors=True)
