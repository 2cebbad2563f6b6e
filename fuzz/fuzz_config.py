"""Coverage-guided fuzzing of the config loader (atheris): ``load_settings`` on hostile
TOML files and ``ALICE_*`` variables must return settings or raise an ``AliceError`` that
names its source; any other exception is a crash. Accepted settings hold no NaN/inf.

Run by ``make fuzz`` (``fuzz/run.py``, which seeds the corpus with ``deploy/alice.toml``).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports():
    import tomllib  # noqa: F401  (instrumented: the parser is part of the loader)

    from alice.errors import AliceError
    from alice.service.settings import AliceSettings, load_settings

from pydantic import BaseModel

WORK = Path(tempfile.mkdtemp(prefix="alice-fuzz-config-", dir="/dev/shm"))
CONFIG = WORK / "alice.toml"


def env_keys(model: type[BaseModel], prefix: str = "ALICE_") -> list[str]:
    keys = []
    for name, info in model.model_fields.items():
        sub = info.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            keys += env_keys(sub, f"{prefix}{name.upper()}__")
        else:
            keys.append(prefix + name.upper())
    return keys


KEYS = env_keys(AliceSettings)


def check_finite(model: BaseModel) -> None:
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, BaseModel):
            check_finite(value)
        for item in value if isinstance(value, tuple | list) else (value,):
            assert not (isinstance(item, float) and not math.isfinite(item)), (name, value)


def test_one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    environ = {}
    for _ in range(fdp.ConsumeIntInRange(0, 3)):
        value = fdp.ConsumeUnicodeNoSurrogates(fdp.ConsumeIntInRange(0, 40)).replace("\0", "")
        environ[KEYS[fdp.ConsumeIntInRange(0, len(KEYS) - 1)]] = value
    CONFIG.write_bytes(fdp.ConsumeBytes(fdp.remaining_bytes()))
    try:
        settings = load_settings(CONFIG, environ)
    except AliceError as exc:
        assert str(exc).strip(), "an AliceError must say what is wrong"
        return
    check_finite(settings)


if __name__ == "__main__":
    os.environ.pop("ALICE_API_TOKEN", None)
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()
